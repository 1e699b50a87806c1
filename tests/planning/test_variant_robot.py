"""Planning through a ``HarvesterSpec``: the default is today's LocoHarv-3, and a variant robot
(10 % longer small arms, the mount 3 cm further out on the wrist) plans with no code changed,
its view and every arm target exact through its own chains and off through LocoHarv-3's."""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from locoharv.planning.dual_arm_ik import build_ik, solve_ik
from locoharv.planning.nbv import build_nbv, hand_goal, solve_nbv
from locoharv.planning.planner import TriManualPlanner
from locoharv.planning.scene import PlanningScene
from locoharv.planning.sequence import FruitTarget, HarvestPlan, SequenceConfig, harvest_targets
from locoharv.robot import spot_constants as sc
from locoharv.robot.model import robot_spec
from locoharv.robot.spec import LOCOHARV3, HarvesterSpec

SCALE = 1.1
MOUNT_SHIFT_M = 0.03
_mount = LOCOHARV3.mount_in_wrist_m
VARIANT = replace(
    LOCOHARV3,
    left_arm=LOCOHARV3.left_arm.scaled(SCALE),
    right_arm=LOCOHARV3.right_arm.scaled(SCALE),
    mount_in_wrist_m=(_mount[0] + MOUNT_SHIFT_M, _mount[1], _mount[2]),
    # Longer arms meet the fruit further out: the ideal pose scales with them.
    ideal_fruit_in_mount_m=(SCALE * LOCOHARV3.ideal_fruit_in_mount_m[0], 0.0, 0.0),
)
FRUIT_B = np.array([1.0, 0.0, 0.55])  # a fruit hanging 1 m ahead of the body [m]
UP = np.array([0.0, 0.0, 1.0])
# The arm steps that end on a task-space target, by the target's name.
TASK_STEPS = {
    "left_pregrasp": "pregrasp",
    "left_to_peduncle": "grasp",
    "left_retract": "retract",
    "right_pre_encircle": "pre_encircle",
    "right_encircle": "cage",
    "right_retract": "retract",
}


def _plan(
    spec: HarvesterSpec, pass_spec: bool = True
) -> tuple[np.ndarray, FruitTarget, HarvestPlan]:
    """NBV and the harvest for ``FRUIT_B`` on ``spec``'s twin alone, as examples/plan_harvest.py
    (``pass_spec=False``: the planner's default spec)."""
    model = robot_spec(harvester=spec).compile()
    planner = TriManualPlanner(model, spec=spec) if pass_spec else TriManualPlanner(model)
    arms = {"spot_arm": sc.ARM_READY_Q, "left_arm": spec.left_arm.folded,
            "right_arm": spec.right_arm.folded}  # fmt: skip
    view = planner.plan_view(PlanningScene(arms=arms, X_WB=np.eye(4)), FRUIT_B, UP)
    X_BM = planner.spec.chain("spot_arm").fk(view.nbv.q)
    R, p = X_BM[:3, :3], X_BM[:3, 3]
    fruit = FruitTarget(R.T @ (FRUIT_B - p), R.T @ UP, 0.10)
    return view.nbv.q, fruit, planner.plan_harvest(view.scene, fruit)


@pytest.fixture(scope="module")
def default_plan() -> tuple[np.ndarray, FruitTarget, HarvestPlan]:
    return _plan(LOCOHARV3, pass_spec=False)


@pytest.fixture(scope="module")
def variant_plan() -> tuple[np.ndarray, FruitTarget, HarvestPlan]:
    return _plan(VARIANT)


def _ends(plan: HarvestPlan) -> dict[str, np.ndarray]:
    return {s.step.name: s.trajectory.positions[-1] for s in plan.steps if s.trajectory}


def test_the_default_spec_plans_todays_harvest(default_plan) -> None:
    """Passing ``LOCOHARV3`` is the default, and both give the plan recorded before the spec
    existed (``examples/plan_harvest.py``'s fruit)."""
    q_view, fruit, plan = default_plan
    q_explicit, _, plan_explicit = _plan(LOCOHARV3)
    np.testing.assert_array_equal(q_explicit, q_view)
    assert _ends(plan_explicit).keys() == _ends(plan).keys()
    for name, q in _ends(plan).items():
        np.testing.assert_array_equal(_ends(plan_explicit)[name], q)
    before = {
        "view": [0.0, -2.1652939478110067, 2.148961822024517, 0.0, 0.016332125786489904, 0.0],
        "left_to_peduncle": [-0.2606023917473411, -0.6917685099713601, 1.0431730258969933,
                             -0.35140451592563327],
        "right_encircle": [0.2606023917473411, 0.2300172180049126, -0.6060363483987395],
    }  # fmt: skip
    np.testing.assert_allclose(q_view, before["view"], atol=1e-9, rtol=0)
    for name in ("left_to_peduncle", "right_encircle"):
        np.testing.assert_allclose(_ends(plan)[name], before[name], atol=1e-9, rtol=0)
    # The steps' sum as recorded; the sequence now overlaps the arms' unfold and fold.
    serial = sum(s.duration_s for s in plan.steps)
    assert serial == pytest.approx(10.293995945306925, abs=1e-9)
    paired = ["unfold_right", "right_retract", "fold_right"]
    assert [s.step.name for s in plan.steps if s.with_previous] == paired
    assert plan.duration_s < serial - 1.0
    np.testing.assert_allclose(fruit.center_M, LOCOHARV3.ideal_fruit_in_mount_m, atol=1e-9)


def test_a_variant_view_puts_the_fruit_at_its_ideal_pose_in_its_mount(variant_plan) -> None:
    q_view, fruit, _ = variant_plan
    np.testing.assert_allclose(fruit.center_M, VARIANT.ideal_fruit_in_mount_m, atol=1e-6)
    # Through LocoHarv-3's Spot arm chain the same joints put the mount 3 cm further back, so
    # the fruit is 3 cm further ahead of it.
    X_BM = LOCOHARV3.chain("spot_arm").fk(q_view)
    seen = X_BM[:3, :3].T @ (FRUIT_B - X_BM[:3, 3])
    expected = np.add(VARIANT.ideal_fruit_in_mount_m, (MOUNT_SHIFT_M, 0.0, 0.0))
    np.testing.assert_allclose(seen, expected, atol=1e-6)


def test_a_variant_harvest_reaches_every_target_through_its_own_chains(
    variant_plan, default_plan
) -> None:
    _, fruit, plan = variant_plan
    targets = harvest_targets(fruit, SequenceConfig(), VARIANT)
    ends = _ends(plan)
    assert TASK_STEPS.keys() <= ends.keys()
    default_ends = _ends(default_plan[2])
    for step, target_name in TASK_STEPS.items():
        arm = "left_arm" if step.startswith("left") else "right_arm"
        target = targets[arm][target_name].position_M
        q = ends[step]
        assert np.linalg.norm(VARIANT.chain(arm).position(q) - target) < 1e-6, step
        # The same joints on LocoHarv-3's shorter arm fall centimetres short of it...
        assert np.linalg.norm(LOCOHARV3.chain(arm).position(q) - target) > 0.02, step
        # ... so the variant's IK found other joints than today's robot for its fruit.
        assert not np.allclose(q, default_ends[step], atol=1e-3), step


def test_the_variant_twin_agrees_with_the_variant_chains() -> None:
    """The model built from the spec and the planner's chains are the same robot: the tool
    sites in the mount frame equal the chains' FK, the hand site the Spot chain's."""
    model = robot_spec(harvester=VARIANT).compile()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(20):
        for arm in ("spot_arm", "left_arm", "right_arm"):
            chain = VARIANT.chain(arm)
            q = rng.uniform(chain.lower, chain.upper)
            for name, value in zip(chain.joint_names, q):
                data.qpos[model.joint(name).qposadr[0]] = value
        mujoco.mj_kinematics(model, data)
        body, hand = data.body("body"), data.site("hand")
        R_WH = hand.xmat.reshape(3, 3)
        q_spot = [data.qpos[model.joint(n).qposadr[0]] for n in VARIANT.arm_joints("spot_arm")]
        X_BH = VARIANT.chain("spot_arm").fk(q_spot)
        R_WB = body.xmat.reshape(3, 3)
        np.testing.assert_allclose(R_WB.T @ (hand.xpos - body.xpos), X_BH[:3, 3], atol=1e-9)
        for arm, site in (("left_arm", "left_ee"), ("right_arm", "right_ee")):
            q = [data.qpos[model.joint(n).qposadr[0]] for n in VARIANT.arm_joints(arm)]
            p_M = R_WH.T @ (data.site(site).xpos - hand.xpos)
            np.testing.assert_allclose(p_M, VARIANT.chain(arm).position(q), atol=1e-9)


def test_nbv_and_ik_take_the_spec() -> None:
    """The problems are built from the spec: NBV's goal, camera and Spot arm; IK's seed."""
    X_WB = np.eye(4)
    X_WB[2, 3] = sc.STANDING_HEIGHT_M
    problem = build_nbv(FRUIT_B, X_WB, sc.ARM_READY_Q, spec=VARIANT)
    np.testing.assert_array_equal(
        problem.X_BH_goal, hand_goal(FRUIT_B, np.eye(3), problem.yaw_preferred_rad, spec=VARIANT)
    )
    goal_M = problem.X_BH_goal[:3, :3].T @ (FRUIT_B - problem.X_BH_goal[:3, 3])
    np.testing.assert_allclose(goal_M, VARIANT.ideal_fruit_in_mount_m, atol=1e-12)
    solution = solve_nbv(problem)
    np.testing.assert_allclose(
        VARIANT.chain("spot_arm").fk(solution.q), problem.X_BH_goal, atol=1e-9
    )
    # A camera mounted 5 cm lower in M is where the problem puts it.
    low = replace(VARIANT.camera, depth_position_in_hand_m=(-0.07, 0.0, 0.025))
    moved = build_nbv(FRUIT_B, X_WB, sc.ARM_READY_Q, spec=replace(VARIANT, camera=low))
    np.testing.assert_allclose(moved.X_HC[:3, 3] - problem.X_HC[:3, 3], [0.0, 0.0, -0.05])
    # The IK's chain is the spec's, its numerical seed the spec's extended pose.
    for arm in ("left_arm", "right_arm"):
        chain, design = VARIANT.chain(arm), VARIANT.small_arm(arm)
        target = chain.position(design.extended)
        ik = build_ik(chain, target, design.folded, spec=VARIANT)
        assert ik.spec is VARIANT
        np.testing.assert_array_equal(ik.rest_q, design.extended)
        solution = solve_ik(ik, method="numerical")
        assert solution.success
        assert np.linalg.norm(chain.position(solution.q) - target) < 1e-4
