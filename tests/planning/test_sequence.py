"""The harvest sequence: targets derived from the fruit, every step planned or a named failure."""

from __future__ import annotations

import numpy as np
import pytest

from locoharv.errors import LocoHarvError, SequenceStepError
from locoharv.planning.sequence import (
    HARVEST_SEQUENCE,
    FruitTarget,
    SequenceConfig,
    harvest_targets,
    plan_harvest,
    reach_problem,
)
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.arms import arm_chain, arm_joints
from locoharv.robot.trajectory import time_parameterize


def _straight(arm, q_a, q_b, is_valid, q_by_arm):
    path = np.linspace(q_a, q_b, 20)
    if not all(is_valid(q) for q in path):
        raise LocoHarvError(f"{arm}: straight path in collision")
    n = len(q_a)
    return time_parameterize(
        path,
        np.full(n, dac.SERVO.max_speed),
        np.full(n, dac.SERVO_MAX_ACCEL_RAD_S2),
        joint_names=arm_joints(arm),
    )


def _always_valid(arm, allow, q_by_arm):
    return lambda q: True


FOLDED = {"left_arm": dac.LEFT_ARM.folded, "right_arm": dac.RIGHT_ARM.folded}


def test_left_target_is_the_cage_target_translated_along_the_fruit_axis() -> None:
    fruit = FruitTarget.hanging(dac.IDEAL_FRUIT_IN_MOUNT_M, 0.10)
    cfg = SequenceConfig()
    t = harvest_targets(fruit, cfg)
    d = t["left_arm"]["grasp"].position_M - t["right_arm"]["cage"].position_M
    np.testing.assert_allclose(d[:2], 0.0, atol=1e-12)  # T is a translation along the axis
    assert d[2] == pytest.approx(
        0.10 * (0.5 - cfg.cage_grip_above_centre_fraction)
        + dac.CAGE_FINGERTIP_ABOVE_TOOL_M
        + cfg.grasp_above_fruit_m
    )
    assert t["left_arm"]["grasp"].pitch == 0.0  # horizontal approach to the vertical stem
    # The cage starts below the fruit, clear of it.
    assert t["right_arm"]["pre_encircle"].position_M[2] < fruit.center_M[2] - 0.05


@pytest.mark.parametrize("length", [0.08, 0.12])
def test_whole_sequence_plans_at_the_ideal_fruit_pose(length) -> None:
    fruit = FruitTarget.hanging(dac.IDEAL_FRUIT_IN_MOUNT_M, length)
    plan = plan_harvest(fruit, FOLDED, _always_valid, _straight)
    assert [p.step.name for p in plan.steps] == [s.name for s in HARVEST_SEQUENCE]
    # Steps follow each other on one clock and arm trajectories start where the last one ended.
    t = 0.0
    last = {arm: np.array(q) for arm, q in FOLDED.items()}
    for p in plan.steps:
        assert p.start_time_s == pytest.approx(t)
        t += p.duration_s
        if p.trajectory is not None:
            arm = p.step.arm
            np.testing.assert_allclose(p.trajectory.positions[0], last[arm], atol=1e-9)
            last[arm] = p.trajectory.positions[-1]
    # Both arms end folded with the fruit, the right arm in its carry fold.
    np.testing.assert_allclose(last["left_arm"], dac.LEFT_ARM.folded)
    np.testing.assert_allclose(last["right_arm"], dac.RIGHT_ARM_CARRY_Q)
    # The pinch and encircle configurations meet their targets.
    targets = harvest_targets(fruit, SequenceConfig())
    traj = plan.trajectories()
    grasp_q = traj["left_to_peduncle"].positions[-1]
    cage_q = traj["right_encircle"].positions[-1]
    np.testing.assert_allclose(
        arm_chain("left_arm").position(grasp_q), targets["left_arm"]["grasp"].position_M, atol=1e-4
    )
    np.testing.assert_allclose(
        arm_chain("right_arm").position(cage_q), targets["right_arm"]["cage"].position_M, atol=1e-4
    )


def test_the_right_arm_carries_the_fruit_at_the_carry_speed() -> None:
    """With the fruit in the cage the right arm's retract and fold run at the carry speed: the
    same path, twice the time at half speed; every other step at the servos' speed."""
    fruit = FruitTarget.hanging(dac.IDEAL_FRUIT_IN_MOUNT_M, 0.1)
    full = plan_harvest(
        fruit, FOLDED, _always_valid, _straight, SequenceConfig(carry_speed_fraction=1.0)
    )
    half = plan_harvest(fruit, FOLDED, _always_valid, _straight, SequenceConfig())
    assert SequenceConfig().carry_speed_fraction == 0.5
    carried = {s.name for s in HARVEST_SEQUENCE if s.carrying}
    assert carried == {"right_retract", "fold_right"}
    for a, b in zip(full.steps, half.steps, strict=True):
        if a.trajectory is None or b.trajectory is None:
            continue
        ratio = b.duration_s / a.duration_s
        assert ratio == pytest.approx(2.0 if a.step.name in carried else 1.0)
        np.testing.assert_allclose(b.trajectory.positions, a.trajectory.positions)
        peak = np.abs(b.trajectory.velocities).max() / max(
            np.abs(a.trajectory.velocities).max(), 1e-9
        )
        assert peak == pytest.approx(0.5 if a.step.name in carried else 1.0)
    with pytest.raises(ValueError, match="carry_speed_fraction"):
        SequenceConfig(carry_speed_fraction=0.0)


@pytest.mark.parametrize("length", [0.08, 0.12])
def test_reach_check_agrees_with_the_planner(length) -> None:
    """The workspace check's IK-only verdict matches planning the whole sequence (without
    obstacles): inside the arms' common workspace both succeed, outside both name the arm."""
    offsets = {
        "ideal": (0.0, 0.0, 0.0),
        "2 cm beyond": (0.025, 0.0, 0.0),  # the right arm's cage is out of reach
        "5 cm short": (-0.05, 0.02, 0.0),  # the left arm's pre-grasp is beyond its limits
        "3 cm below": (0.0, 0.0, -0.03),
    }
    verdicts = {}
    for name, offset in offsets.items():
        fruit = FruitTarget.hanging(np.array(dac.IDEAL_FRUIT_IN_MOUNT_M) + offset, length)
        problem = reach_problem(fruit)
        try:
            plan_harvest(fruit, FOLDED, _always_valid, _straight)
            planned = True
        except SequenceStepError:
            planned = False
        assert (problem is None) == planned, (name, problem)
        verdicts[name] = problem
    assert verdicts["ideal"] is None and verdicts["3 cm below"] is None
    assert verdicts["2 cm beyond"] is not None and verdicts["2 cm beyond"].startswith("right_arm")
    assert verdicts["5 cm short"] is not None and verdicts["5 cm short"].startswith("left_arm")


def test_unreachable_fruit_names_the_failing_step() -> None:
    fruit = FruitTarget.hanging([1.5, 0.0, 0.0], 0.10)
    with pytest.raises(SequenceStepError, match=r"left_pregrasp.*cannot reach"):
        plan_harvest(fruit, FOLDED, _always_valid, _straight)


def test_a_collision_rejection_is_reported_for_its_step() -> None:
    fruit = FruitTarget.hanging(dac.IDEAL_FRUIT_IN_MOUNT_M, 0.10)

    def validity(arm, allow, q_by_arm):
        # A checker with an obstacle right under the fruit, ignored once the cage may touch
        # the fruit: the pre-encircle pose must fail, and say so.
        if arm == "left_arm" or "cage_fruit" in allow:
            return lambda q: True

        def under_fruit_is_blocked(q):
            d = arm_chain("right_arm").position(q) - fruit.center_M
            return not (np.hypot(d[0], d[1]) < 0.03 and -0.15 < d[2] < -0.06)

        return under_fruit_is_blocked

    with pytest.raises(SequenceStepError, match="right_pre_encircle"):
        plan_harvest(fruit, FOLDED, validity, _straight)


def test_a_blocked_start_below_the_fruit_is_retried_higher() -> None:
    fruit = FruitTarget.hanging(dac.IDEAL_FRUIT_IN_MOUNT_M, 0.10)
    cfg = SequenceConfig()
    default = harvest_targets(fruit, cfg)["right_arm"]["pre_encircle"].position_M

    def validity(arm, allow, q_by_arm):
        if arm == "left_arm" or "cage_fruit" in allow:
            return lambda q: True
        # Only the default start below the fruit is blocked.
        return lambda q: float(np.linalg.norm(arm_chain(arm).position(q) - default)) > 0.002

    plan = plan_harvest(fruit, FOLDED, validity, _straight, cfg)
    step = next(p for p in plan.steps if p.step.name == "right_pre_encircle")
    reached = arm_chain("right_arm").position(step.trajectory.positions[-1])
    assert reached[2] == pytest.approx(default[2] + 0.005, abs=1e-3)


def test_a_pincher_blocked_high_on_the_stem_grasps_lower() -> None:
    fruit = FruitTarget.hanging(dac.IDEAL_FRUIT_IN_MOUNT_M, 0.10)
    cfg = SequenceConfig()
    top = fruit.center_M[2] + 0.05

    def validity(arm, allow, q_by_arm):
        if arm == "right_arm":
            return lambda q: True
        # A branch 24 mm above the fruit's top: the pincher may not come higher than that.
        return lambda q: arm_chain(arm).position(q)[2] < top + 0.024

    plan = plan_harvest(fruit, FOLDED, validity, _straight, cfg)
    step = next(p for p in plan.steps if p.step.name == "left_to_peduncle")
    reached = arm_chain("left_arm").position(step.trajectory.positions[-1])
    assert reached[2] == pytest.approx(top + 0.022, abs=1e-3)  # 30 → 26 → 22 mm
    # Nothing lower than the minimum is tried.
    with pytest.raises(SequenceStepError, match="left_"):
        plan_harvest(fruit, FOLDED, lambda a, al, q: lambda q: a == "right_arm", _straight)
