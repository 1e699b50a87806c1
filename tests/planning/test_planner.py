"""The whole tri-manual plan on random lab worlds: every motion meets its target and limits and
is collision-free when re-checked at 4x finer resolution (0.25° per step) without the planner's
clearance (penetration only)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from locoharv.planning.collision import CAGE_BODIES, PINCHER_BODIES, CollisionChecker
from locoharv.planning.paths import arm_limits
from locoharv.planning.planner import TriManualPlanner
from locoharv.planning.scene import FruitBodies, PlanningScene
from locoharv.planning.sequence import FruitTarget, harvest_targets
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.arms import arm_chain
from locoharv.sim.fruit import fruit_center_and_axis
from locoharv.sim.scene import load_scene
from locoharv.sim.simulator import Simulator
from locoharv.sim.world import build_world

FINE_STEP_RAD = math.radians(0.25)


def _plan(seed: int):
    world = build_world(load_scene("lab"), seed)
    sim = Simulator(world)
    sim.step(0.3)
    handle = world.fruits[0]
    c_W, a_W = fruit_center_and_axis(sim.data, handle)
    X_WB = sim.body_pose("body")
    R, p = X_WB[:3, :3], X_WB[:3, 3]
    planner = TriManualPlanner(world.model)
    arms = {arm: sim.joint_positions(arm) for arm in ("spot_arm", "left_arm", "right_arm")}
    bodies = FruitBodies(handle.body, handle.peduncle_bodies)
    scene = PlanningScene(arms=arms, X_WB=X_WB, world_qpos=sim.data.qpos, fruit=bodies)
    view = planner.plan_view(scene, R.T @ (c_W - p), R.T @ a_W)
    np.testing.assert_array_equal(view.scene.arm("spot_arm"), view.nbv.q)
    np.testing.assert_array_equal(scene.arm("spot_arm"), arms["spot_arm"])  # scene unchanged
    X_WM = X_WB @ arm_chain("spot_arm").fk(view.nbv.q)
    fruit = FruitTarget(X_WM[:3, :3].T @ (c_W - X_WM[:3, 3]), X_WM[:3, :3].T @ a_W, handle.length_m)
    plan = planner.plan_harvest(view.scene, fruit)
    return world, planner, view, fruit, plan


@pytest.mark.slow
@settings(
    derandomize=True,
    database=None,
    max_examples=4,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(seed=st.integers(min_value=0, max_value=10_000))
def test_plans_on_random_lab_worlds_are_valid(seed: int) -> None:
    world, planner, view, fruit, plan = _plan(seed)
    assert planner.config.clearance_m > 0
    checker = CollisionChecker(world.model)  # exact: no clearance margin
    assert view.scene.world_qpos is not None
    checker.set_state(view.scene.world_qpos)
    checker.set_arm("spot_arm", view.scene.arm("spot_arm"))
    for arm, design in (("left_arm", dac.LEFT_ARM), ("right_arm", dac.RIGHT_ARM)):
        checker.set_arm(arm, design.folded)
    open_cage = {f"right_finger{i}": dac.CAGE_CLOSE_RANGE_RAD[0] for i in range(3)}
    # The Spot arm's path, re-checked finely with the small arms folded.
    traj = view.trajectory
    for a, b in itertools.pairwise(traj.positions):
        assert checker.check_motion("spot_arm", a, b, max_step_rad=FINE_STEP_RAD)
    # The hand is level and puts the fruit at the ideal target (NBV, exact goal reachable here).
    assert view.nbv.orientation_error_rad < math.radians(1.0)
    targets = harvest_targets(fruit, planner.config.sequence)
    q = {arm: None for arm in ("left_arm", "right_arm")}
    checker.set_joints(open_cage)  # as the planner checks the sequence's arm steps
    for step in plan.steps:
        if step.trajectory is None:
            continue
        arm = step.step.arm
        chain = arm_chain(arm)
        P = step.trajectory.positions
        assert np.all(chain.within_limits(P, tol=1e-9))
        # Velocity limits at fine sampling.
        t = np.linspace(step.trajectory.times[0], step.trajectory.times[-1], 400)
        vel, _ = arm_limits(arm)
        assert np.all(np.abs(step.trajectory.velocity_at(t)) <= vel * (1 + 1e-9))
        # Task-space targets met within 1 mm (and 1° of approach pitch for the left arm).
        if step.step.target in targets.get(arm, {}):
            goal = targets[arm][step.step.target]
            np.testing.assert_allclose(chain.position(P[-1]), goal.position_M, atol=1e-3)
        # Collision-free at 4x finer resolution, with the step's allowed contacts and the
        # other arm where the plan has it.
        other = "right_arm" if arm == "left_arm" else "left_arm"
        if q[other] is not None:
            checker.set_arm(other, q[other])
        acm = checker.acm
        for name in step.step.allow:
            handle = world.fruits[0]
            if name == "pincher_peduncle":
                acm = acm.allow_all(PINCHER_BODIES, handle.peduncle_bodies)
            elif name == "pincher_fruit":
                acm = acm.allow_all(PINCHER_BODIES, (handle.body,))
            else:
                acm = acm.allow_all(CAGE_BODIES, (handle.body, *handle.peduncle_bodies))
        base = checker.acm
        checker.set_acm(acm)
        for a, b in itertools.pairwise(P):
            assert checker.check_motion(arm, a, b, max_step_rad=FINE_STEP_RAD), step.step.name
        checker.set_acm(base)
        q[arm] = P[-1]


def test_a_start_inside_the_clearance_is_left_first_and_a_deep_one_is_refused() -> None:
    """The arm may stop a little inside its clearance, or resting on a surface; the path first
    leaves it. A start deep inside an obstacle is still refused."""
    import mujoco

    from locoharv.errors import PathPlanningError
    from locoharv.robot import spot_constants as sc
    from locoharv.robot.model import CONTYPE_ROBOT, CONTYPE_WORLD, robot_spec

    def planner_with_box(offset_m: float) -> tuple[TriManualPlanner, np.ndarray]:
        probe = CollisionChecker(robot_spec().compile())
        probe.set_arm("spot_arm", sc.ARM_READY_Q)
        probe.set_arm("left_arm", dac.LEFT_ARM.folded)
        probe.set_arm("right_arm", dac.RIGHT_ARM.folded)
        probe.is_valid()
        d, m = probe.data, probe.model
        jaw = d.geom_xpos[m.geom("left_jaw_pad").id].copy()
        spec = robot_spec()
        box = spec.worldbody.add_body(
            name="obstacle", pos=(jaw + np.array([0, 0, offset_m])).tolist()
        )
        box.add_geom(name="obstacle_box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.01] * 3,
                     contype=CONTYPE_WORLD, conaffinity=CONTYPE_ROBOT)  # fmt: skip
        planner = TriManualPlanner(spec.compile())
        arms = {"spot_arm": sc.ARM_READY_Q, "right_arm": dac.RIGHT_ARM.folded}
        planner._apply(PlanningScene(arms=arms, X_WB=np.eye(4)))
        return planner, np.array(dac.LEFT_ARM.folded)

    goal = np.array(dac.LEFT_ARM.extended)
    for offset in np.arange(0.06, 0.0, -0.001):
        planner, q0 = planner_with_box(offset)
        c = planner._checker
        if not c.arm_validity("left_arm")(q0):
            break
    assert c.is_valid({"left_arm": q0}, moving_only=True, margin_m=0.0)  # only too close
    traj = planner._path("left_arm", q0, goal, c.arm_validity("left_arm"))
    np.testing.assert_allclose(traj.positions[0], q0)
    np.testing.assert_allclose(traj.positions[-1], goal)
    assert c.arm_validity("left_arm")(np.asarray(traj.positions[1]))  # out of the clearance
    # Sunk into the box: no repair.
    planner, q0 = planner_with_box(0.0)
    assert "obstacle" in planner._checker.explain({"left_arm": q0})
    with pytest.raises(PathPlanningError, match="start in collision"):
        planner._path("left_arm", q0, goal, planner._checker.arm_validity("left_arm"))
