"""The mission's state machine on scripted faults, with an in-memory robot, planner and locator
(no simulator): prompts and re-runs, aborts, a target lost mid-sequence, retries, the log."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import FailureKind, NbvInfeasibleError, PathPlanningError, SequenceStepError
from locoharv.mission import (
    TRANSITIONS,
    FruitEstimate,
    IllegalTransitionError,
    Mission,
    MissionConfig,
    MissionState,
    Outcome,
    Prompt,
    Reaction,
    ScriptedOperator,
    TargetHint,
    workspace_message,
)
from locoharv.mission.world import measured_scene
from locoharv.planning.paths import arm_limits
from locoharv.planning.planner import ViewPlan
from locoharv.planning.scene import FruitBodies, PlanningScene
from locoharv.planning.sequence import (
    HARVEST_PHASE,
    PINCH_PHASE,
    FruitTarget,
    HarvestPlan,
    PlannedStep,
    SequenceConfig,
    Step,
)
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc
from locoharv.robot.arms import arm_chain, arm_joints
from locoharv.robot.interface import ExecutionReport, Robot
from locoharv.robot.spec import LOCOHARV3, HarvesterSpec
from locoharv.robot.trajectory import JointTrajectory, time_parameterize

IDEAL_M = np.array(dac.IDEAL_FRUIT_IN_MOUNT_M)
# The view the fake planner always returns: the arm stretched forward, the hand level.
Q_VIEW = np.array([0.0, -0.9, 1.6, 0.0, -0.7, 0.0])
FOLDED = {"left_arm": np.array(dac.LEFT_ARM.folded), "right_arm": np.array(dac.RIGHT_ARM.folded)}


def _pose(x: float, y: float, yaw: float, z: float = sc.STANDING_HEIGHT_M) -> NDArray[np.float64]:
    X = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    X[:2, :2] = [[c, -s], [s, c]]
    X[:3, 3] = (x, y, z)
    return X


def ideal_fruit_W(X_WB: NDArray[np.float64]) -> NDArray[np.float64]:
    """Where the fruit must be for the view Q_VIEW to put it at the ideal pose."""
    X_WM = X_WB @ arm_chain("spot_arm").fk(Q_VIEW)
    return X_WM[:3, :3] @ IDEAL_M + X_WM[:3, 3]


class FakeRobot:
    """An in-memory LocoHarv-3: joints jump to their goals, the base integrates its command."""

    def __init__(self, blocked_arm: str | None = None) -> None:
        self.t = 0.0
        self.q = {
            "spot_arm": np.array(sc.ARM_READY_Q),
            "left_arm": FOLDED["left_arm"].copy(),
            "right_arm": FOLDED["right_arm"].copy(),
        }
        self.ee = {"pincher": 0.0, "cage": 0.0, "roll": dac.CAGE_FOLDED_ROLL_RAD}
        self.x, self.y, self.yaw = 0.0, 0.0, 0.0
        self.cmd = (0.0, 0.0, 0.0)
        self.blocked_arm = blocked_arm
        self.short_rad: dict[str, float] = {}  # arms that stop this short on their 2nd joint
        self.fruit_in_cage = False  # the world decides, the cage measures it
        # Pinches that close on the stem; a False closes the jaws on nothing.
        self.pinches: list[bool] = []
        self.stem_in_jaws = False
        self.commands: list[tuple[str, float]] = []
        self.stops = 0

    def time(self) -> float:
        return self.t

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        return self.q[arm].copy()

    def end_effector_position(self, name: str) -> float:
        if name == "cage" and self.fruit_in_cage:
            return min(self.ee["cage"], 0.5)  # the fingers stop on the fruit
        if name == "pincher" and self.stem_in_jaws:
            return min(self.ee["pincher"], 0.974)  # the jaws stop on the stem
        return self.ee[name]

    def follow(
        self, arm: str, trajectory: JointTrajectory, rate_hz: float = 10.0
    ) -> ExecutionReport:
        goal = np.asarray(trajectory.positions[-1], dtype=float)
        if arm == self.blocked_arm:
            self.q[arm] = self.q[arm] + 0.3 * (goal - self.q[arm])
        else:
            self.q[arm] = goal.copy()
            if arm in self.short_rad:
                self.q[arm][1] -= self.short_rad[arm]
        self.t += trajectory.duration
        done = arm != self.blocked_arm
        return ExecutionReport(done, 1, trajectory.duration, 0.0, "" if done else "blocked")

    def follow_arms(
        self, trajectories: dict[str, JointTrajectory], rate_hz: float = 10.0
    ) -> dict[str, ExecutionReport]:
        t0 = self.t
        reports = {}
        for arm, trajectory in trajectories.items():
            self.t = t0
            reports[arm] = self.follow(arm, trajectory, rate_hz)
        self.t = t0 + max(t.duration for t in trajectories.values())
        return reports

    def command_end_effector(self, name: str, value: float, duration_s: float) -> None:
        if name == "pincher" and value > self.ee["pincher"]:
            self.stem_in_jaws = self.pinches.pop(0) if self.pinches else True
        self.ee[name] = value
        self.commands.append((name, value))
        self.t += duration_s

    def command_base(self, vx: float, vy: float, wz: float) -> None:
        self.cmd = (vx, vy, wz)

    def wait(self, duration_s: float) -> None:
        vx, vy, wz = self.cmd
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        self.x += (c * vx - s * vy) * duration_s
        self.y += (s * vx + c * vy) * duration_s
        self.yaw += wz * duration_s
        self.t += duration_s

    def camera_frame(self) -> Any:
        raise NotImplementedError

    def lidar_scan(self) -> Any:
        raise NotImplementedError

    def body_pose(self) -> NDArray[np.float64]:
        return _pose(self.x, self.y, self.yaw)

    def stop(self) -> None:
        self.cmd = (0.0, 0.0, 0.0)
        self.stops += 1


@dataclass
class FakeView:
    """The NbvSolution fields the mission reads."""

    q: NDArray[np.float64]
    position_error_m: float = 0.0
    orientation_error_rad: float = 0.0
    exact: bool = True


class BodiesWorld:
    """The robot as measured, with fixed target bodies (or none, as on hardware); records the
    targets it was asked about."""

    def __init__(self, robot: Any, bodies: FruitBodies | None) -> None:
        self.robot = robot
        self.bodies = bodies
        self.asked: list[FruitEstimate | None] = []

    def planning_scene(self, target: FruitEstimate | None) -> PlanningScene:
        self.asked.append(target)
        scene = measured_scene(self.robot)
        return scene.with_fruit(self.bodies) if self.bodies is not None else scene


def _trajectory(arm: str, q_a: ArrayLike, q_b: ArrayLike) -> JointTrajectory:
    vel, acc = arm_limits(arm)
    return time_parameterize(np.stack([q_a, q_b]), vel, acc, joint_names=arm_joints(arm))


@dataclass
class FakePlanner:
    """Plans instantly; ``view_faults`` / ``harvest_faults`` are raised by the next calls."""

    view_faults: list[Exception | None] = field(default_factory=list)
    harvest_faults: list[Exception | None] = field(default_factory=list)
    scenes: list[PlanningScene] = field(default_factory=list)
    views: int = 0
    harvests: list[tuple[str, ...]] = field(default_factory=list)
    targets: list[FruitTarget] = field(default_factory=list)
    motion_faults: list[Exception | None] = field(default_factory=list)
    motions: list[tuple[str, float, bool]] = field(default_factory=list)

    @property
    def sequence_config(self) -> SequenceConfig:
        return SequenceConfig()

    @property
    def spec(self) -> HarvesterSpec:
        return LOCOHARV3

    def plan_view(
        self,
        scene: PlanningScene,
        fruit_B: ArrayLike,
        fruit_axis_B: ArrayLike | None = None,
        fruit_length_m: float | None = None,
    ) -> ViewPlan:
        self.views += 1
        self.scenes.append(scene)
        fault = self.view_faults.pop(0) if self.view_faults else None
        if fault is not None:
            raise fault
        traj = _trajectory("spot_arm", scene.arm("spot_arm"), Q_VIEW)
        view = scene.with_arm("spot_arm", Q_VIEW)
        return ViewPlan(FakeView(Q_VIEW.copy()), traj, 0.0, view)  # type: ignore[arg-type]

    def plan_motion(
        self, scene: PlanningScene, arm: str, q_goal: ArrayLike, **options: Any
    ) -> JointTrajectory:
        speed_fraction = float(options.get("speed_fraction", 1.0))
        hold_fruit = bool(options.get("hold_fruit", False))
        self.scenes.append(scene)
        self.motions.append((arm, speed_fraction, hold_fruit))
        fault = self.motion_faults.pop(0) if self.motion_faults else None
        if fault is not None:
            raise fault
        vel, acc = arm_limits(arm)
        return time_parameterize(
            np.stack([scene.arm(arm), np.asarray(q_goal, dtype=float)]),
            speed_fraction * vel,
            speed_fraction * acc,
            joint_names=arm_joints(arm),
        )

    def plan_harvest(
        self, scene: PlanningScene, fruit: FruitTarget, sequence: Sequence[Step] = ()
    ) -> HarvestPlan:
        self.scenes.append(scene)
        q_small = {arm: scene.arm(arm) for arm in ("left_arm", "right_arm")}
        names = tuple(s.name for s in sequence)
        self.harvests.append(names)
        self.targets.append(fruit)
        if not names[0].startswith("reset"):
            fault = self.harvest_faults.pop(0) if self.harvest_faults else None
            if fault is not None:
                raise fault
        q = {arm: np.asarray(v, dtype=float) for arm, v in q_small.items()}
        steps, t = [], 0.0
        for step in sequence:
            if step.arm is not None:
                design = dac.LEFT_ARM if step.arm == "left_arm" else dac.RIGHT_ARM
                goal = np.array(design.folded if step.target == "folded" else design.extended)
                traj = _trajectory(step.arm, q[step.arm], goal)
                steps.append(PlannedStep(step, t, traj.duration, trajectory=traj))
                q[step.arm] = goal
                t += traj.duration
            else:
                value = step.value if step.value is not None else 1.0
                steps.append(PlannedStep(step, t, 0.8, end_effector_value=value))
                t += 0.8
        return HarvestPlan(tuple(steps), fruit, 0.0, final_q=q)


class FakeWorld:
    """One or more fruit at fixed world positions; the locator sees them all (unless told not
    to), and a fruit the cage closed on and rotated is carried by the cage."""

    def __init__(self, robot: FakeRobot, fruits: list[NDArray[np.float64]]) -> None:
        self.robot = robot
        self.fruits = [np.asarray(f, dtype=float) for f in fruits]
        self.calls = 0
        self.blind_calls: set[int] = set()  # 1-based locate() calls that see nothing
        self.detaches = True
        self.drops = False  # a detached fruit falls out of the cage (gone from view)
        self.held: int | None = None

    def cage_W(self) -> NDArray[np.float64]:
        r = self.robot
        X = r.body_pose() @ arm_chain("spot_arm").fk(r.q["spot_arm"])
        return (X @ arm_chain("right_arm").fk(r.q["right_arm"]))[:3, 3]

    def locate(self, robot: Robot) -> list[FruitEstimate]:
        self.calls += 1
        r = self.robot
        # The harvest: the cage closed and rolled (the "rotate" command) around the fruit.
        if (
            self.held is None
            and self.detaches
            and ("roll", 1.0) in r.commands
            and r.ee["cage"] == 1.0
        ):
            self.held = 0
        r.fruit_in_cage = self.held is not None and r.ee["cage"] > 0.5 and not self.drops
        if self.calls in self.blind_calls:
            return []
        out = []
        for i, p in enumerate(self.fruits):
            if i == self.held and self.drops:
                continue
            centre = self.cage_W() if i == self.held and r.fruit_in_cage else p
            out.append(FruitEstimate(centre, np.array([0.0, 0.0, 1.0]), 0.1, 0.9, "fake", r.t))
        return out


class NeverCalledOperator:
    def __init__(self) -> None:
        self.prompts: list[Prompt] = []

    def choose(
        self, robot: Robot, estimates: Sequence[FruitEstimate], standoff_m: float
    ) -> TargetHint | None:
        return None

    def drive_to_standoff(self, robot: Robot, target_hint: TargetHint | None) -> None:
        pass

    def on_prompt(self, robot: Robot, prompt: Prompt) -> Reaction:
        self.prompts.append(prompt)
        return Reaction.give_up()


def _mission(
    robot: FakeRobot,
    world: FakeWorld,
    planner: FakePlanner | None = None,
    operator: Any = None,
    **config: Any,
) -> tuple[Mission, FakePlanner]:
    planner = planner or FakePlanner()
    mission = Mission(
        robot,
        planner,
        world,
        operator or NeverCalledOperator(),
        MissionConfig(**config),
        BodiesWorld(robot, FruitBodies("fruit0", ("fruit0_peduncle0",))),
    )
    return mission, planner


def _states(log: list[dict[str, Any]]) -> list[str]:
    return [e["state"] for e in log if e["event"] == "enter"]


def _assert_log_consistent(log: list[dict[str, Any]]) -> None:
    """Every transition is logged, follows the table, and time never runs backwards."""
    state = MissionState.APPROACH.value
    for entry in log:
        assert set(entry) >= {"time", "state", "event", "message"}
        if entry["event"] == "enter":
            assert entry["previous"] == state
            assert MissionState(entry["state"]) in TRANSITIONS[MissionState(state)]
            state = entry["state"]
        assert entry["state"] == state
    times = [e["time"] for e in log]
    assert times == sorted(times)


def _assert_reset(robot: FakeRobot) -> None:
    for arm in ("left_arm", "right_arm"):
        np.testing.assert_allclose(robot.q[arm], FOLDED[arm])
    np.testing.assert_allclose(robot.q["spot_arm"], sc.ARM_READY_Q)


def test_happy_path_visits_the_states_of_fig7_in_order() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    mission, planner = _mission(robot, world)
    result = mission.run()
    assert result.outcomes == [Outcome.SUCCESS]
    assert _states(result.log) == [
        "survey", "nbv", "perceive", "workspace_check", "harvest", "verify", "reset", "done",
    ]  # fmt: skip
    _assert_log_consistent(result.log)
    # The pinch phase and the re-planned harvest phase, in that order.
    assert planner.harvests == [
        tuple(s.name for s in PINCH_PHASE),
        tuple(s.name for s in HARVEST_PHASE),
    ]
    # Each step's log line names the step (the twin's truth looks for the twist by it).
    steps = [e["step"] for e in result.log if e["event"] == "step"]
    assert steps[-len(HARVEST_PHASE) :] == [s.name for s in HARVEST_PHASE]
    record = result.attempts[0]
    assert record.cycle_time_s is not None and record.cycle_time_s > 0
    assert record.held_time is not None and record.held_time <= record.end_time
    # The planner was given the measured arms in every scene: the harvest's with the Spot arm
    # at the view, each with the target's bodies.
    np.testing.assert_allclose(planner.scenes[1].arm("spot_arm"), Q_VIEW)
    assert all(s.fruit.fruit == "fruit0" for s in planner.scenes)
    # The target reached the planner in M at the ideal pose.
    np.testing.assert_allclose(planner.targets[0].center_M, IDEAL_M, atol=1e-9)
    # The Spot arm is back at rest; the fruit stays in the folded cage.
    np.testing.assert_allclose(robot.q["spot_arm"], sc.ARM_READY_Q)
    assert robot.ee["cage"] == 1.0


def test_out_of_workspace_prompts_and_the_retry_after_reposition_succeeds() -> None:
    robot = FakeRobot()
    # 0.31 m to the left of where the view puts the ideal target.
    fruit = ideal_fruit_W(robot.body_pose()) + np.array([0.0, 0.31, 0.0])
    world = FakeWorld(robot, [fruit])
    operator = ScriptedOperator(localization=robot.body_pose)
    mission, planner = _mission(robot, world, operator=operator, nbv_replans=1)
    result = mission.run()
    assert result.outcomes == [Outcome.SUCCESS]
    states = _states(result.log)
    # View, check, re-planned view, check, prompt and wait, view after the reposition, harvest.
    assert states[:8] == [
        "survey", "nbv", "perceive", "workspace_check", "nbv", "perceive", "workspace_check",
        "wait",
    ]  # fmt: skip
    assert states[8:] == [
        "nbv", "perceive", "workspace_check", "harvest", "verify", "reset", "done",
    ]  # fmt: skip
    prompts = [e for e in result.log if e["event"] == "prompt"]
    assert len(prompts) == 1
    assert prompts[0]["message"] == (
        "target 0.31 m left of the dual-arm workspace: reposition the robot"
    )
    reaction = next(e for e in result.log if e["event"] == "reaction")
    assert reaction["message"].startswith("repositioned by (0.00 m, 0.31 m")
    # The operator drove there from its localisation; one attempt, one prompt.
    assert abs(robot.y - 0.31) < 0.03
    assert len(result.attempts) == 1 and result.attempts[0].prompts == 1
    # The Spot arm was back at rest while the robot walked (the view was planned again).
    assert planner.views == 3
    _assert_log_consistent(result.log)


def test_target_near_the_ideal_but_out_of_the_arms_reach_is_not_harvested() -> None:
    """2.8 cm beyond the ideal target (inside the 5 cm tolerance) the right arm's cage cannot
    reach the fruit: the view is re-planned, then the operator is prompted with the reason."""
    robot = FakeRobot()
    X_WM = robot.body_pose() @ arm_chain("spot_arm").fk(Q_VIEW)
    fruit = ideal_fruit_W(robot.body_pose()) + X_WM[:3, :3] @ np.array([0.028, 0.0, 0.0])
    world = FakeWorld(robot, [fruit])
    operator = NeverCalledOperator()
    mission, planner = _mission(robot, world, operator=operator)
    result = mission.run()
    assert result.outcomes == [Outcome.OUT_OF_WORKSPACE]
    assert _states(result.log)[:8] == [
        "survey", "nbv", "perceive", "workspace_check", "nbv", "perceive", "workspace_check",
        "wait",
    ]  # fmt: skip
    replan = [e["message"] for e in result.log if e["state"] == "nbv" and e["event"] == "enter"]
    assert "out of the arms' reach (right_arm cannot reach its" in replan[1]
    message = operator.prompts[0].message
    assert message.startswith("target 0.03 m in front of the dual-arm workspace: reposition")
    assert "right_arm cannot reach its" in message
    assert tuple(s.name for s in PINCH_PHASE) not in planner.harvests
    # Without the reach check the 2.8 cm is within tolerance: the harvest is planned.
    robot = FakeRobot()
    world = FakeWorld(robot, [fruit])
    mission, planner = _mission(robot, world, check_reach=False)
    mission.run()
    assert tuple(s.name for s in PINCH_PHASE) in planner.harvests


def test_operator_giving_up_ends_with_out_of_workspace() -> None:
    robot = FakeRobot()
    fruit = ideal_fruit_W(robot.body_pose()) + np.array([0.0, -0.2, 0.0])
    world = FakeWorld(robot, [fruit])
    operator = NeverCalledOperator()
    mission, _ = _mission(robot, world, operator=operator, attempts_per_fruit=3)
    result = mission.run()
    assert result.outcomes == [Outcome.OUT_OF_WORKSPACE]
    assert len(result.attempts) == 1  # giving up is not retried
    assert operator.prompts[0].message == (
        "target 0.20 m right of the dual-arm workspace: reposition the robot"
    )
    np.testing.assert_allclose(operator.prompts[0].suggested[:2], (0.0, -0.2), atol=1e-9)
    _assert_reset(robot)
    _assert_log_consistent(result.log)


def test_nbv_out_of_reach_prompts_the_operator() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    planner = FakePlanner(view_faults=[NbvInfeasibleError(0.4, 0.1, "out of reach")])
    operator = NeverCalledOperator()
    mission, _ = _mission(robot, world, planner=planner, operator=operator)
    result = mission.run()
    assert operator.prompts and operator.prompts[0].kind == "reach"
    assert "out of the Spot arm's reach" in operator.prompts[0].message
    assert result.outcomes == [Outcome.OUT_OF_WORKSPACE]
    assert _states(result.log)[:3] == ["survey", "nbv", "wait"]


def test_planning_failure_aborts_and_resets() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    cause = PathPlanningError("left_arm", "no path found in 2.0 s", FailureKind.TIMEOUT)
    fault = SequenceStepError(
        "left_to_peduncle", f"no collision-free path: {cause}", cause.kind, stage="path"
    )
    mission, _ = _mission(robot, world, planner=FakePlanner(harvest_faults=[fault]))
    result = mission.run()
    assert result.outcomes == [Outcome.PLANNING_FAILURE]
    assert "left_to_peduncle" in result.attempts[0].reason
    assert _states(result.log)[-3:] == ["harvest", "reset", "done"]
    _assert_reset(robot)
    _assert_log_consistent(result.log)


def test_ik_failure_is_unreachable_and_view_path_failure_is_planning_failure() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    ik = SequenceStepError("right_encircle", "right_arm cannot reach its cage target")
    mission, _ = _mission(robot, world, planner=FakePlanner(harvest_faults=[ik]))
    assert mission.run().outcomes == [Outcome.UNREACHABLE]

    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    planner = FakePlanner(view_faults=[PathPlanningError("spot_arm", "goal in collision")])
    mission, _ = _mission(robot, world, planner=planner)
    result = mission.run()
    assert result.outcomes == [Outcome.PLANNING_FAILURE]
    assert _states(result.log)[:3] == ["survey", "nbv", "reset"]


def test_target_lost_mid_sequence_aborts_safely() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    # locate() calls: 1 survey, 2 perceive after the view, 3 re-localisation after the pinch.
    world.blind_calls = {3}
    mission, planner = _mission(robot, world)
    result = mission.run()
    assert result.outcomes == [Outcome.TARGET_LOST]
    assert "after the pinch" in result.attempts[0].reason
    # The harvest phase was never planned; the reset released the stem and folded both arms.
    assert planner.harvests[0] == tuple(s.name for s in PINCH_PHASE)
    assert all(not names[0].startswith("ready_roll") for names in planner.harvests[1:])
    assert ("pincher", 0.0) in robot.commands[robot.commands.index(("pincher", 1.0)) :]
    assert robot.ee["pincher"] == 0.0 and robot.ee["cage"] == 0.0
    assert robot.ee["roll"] == dac.CAGE_FOLDED_ROLL_RAD
    _assert_reset(robot)
    assert robot.stops >= 1
    assert _states(result.log)[-3:] == ["harvest", "reset", "done"]
    _assert_log_consistent(result.log)


def test_retries_count_and_the_last_attempt_decides() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    ik = SequenceStepError("right_encircle", "cannot reach")
    planner = FakePlanner(harvest_faults=[ik, ik])
    mission, _ = _mission(robot, world, planner=planner, attempts_per_fruit=3)
    result = mission.run()
    assert [a.outcome for a in result.attempts] == [
        Outcome.UNREACHABLE,
        Outcome.UNREACHABLE,
        Outcome.SUCCESS,
    ]
    assert [a.attempt for a in result.attempts] == [1, 2, 3]
    assert result.outcomes == [Outcome.SUCCESS]
    assert _states(result.log).count("reset") == 3
    retries = [e for e in result.log if e["event"] == "enter" and e["state"] == "nbv"]
    assert [e["previous"] for e in retries] == ["survey", "reset", "reset"]
    _assert_log_consistent(result.log)


def test_a_fruit_that_slipped_is_not_tried_again() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    world.drops = True
    mission, _ = _mission(robot, world, attempts_per_fruit=3)
    result = mission.run()
    assert result.outcomes == [Outcome.SLIP]
    assert len(result.attempts) == 1
    assert "gone from its stem" in result.attempts[0].reason
    _assert_log_consistent(result.log)


def test_attempts_run_out() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    ik = SequenceStepError("right_encircle", "cannot reach")
    mission, _ = _mission(robot, world, FakePlanner(harvest_faults=[ik] * 5), attempts_per_fruit=2)
    result = mission.run()
    assert len(result.attempts) == 2
    assert result.outcomes == [Outcome.UNREACHABLE]


def test_blocked_arm_is_a_collision_abort() -> None:
    robot = FakeRobot(blocked_arm="left_arm")
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    mission, _ = _mission(robot, world)
    result = mission.run()
    assert result.outcomes == [Outcome.COLLISION_ABORT]
    assert "unfold_left" in result.attempts[0].reason


@pytest.mark.parametrize("schedule", ["overlap", "sequential"])
def test_a_tool_stopped_centimetres_short_of_its_target_is_a_collision_abort(
    schedule: str,
) -> None:
    """0.1 rad short on right_j2 is within the joint tolerance (0.15 rad) but leaves the cage
    about 3 cm from its target: the cage would close on nothing. Short of other targets (the
    extended pose; on the sequential schedule the start below the fruit, which the overlap
    schedule passes through without stopping) the sequence goes on."""
    robot = FakeRobot()
    robot.short_rad["right_arm"] = 0.1
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    mission, _ = _mission(robot, world, schedule=schedule)
    result = mission.run()
    assert result.outcomes == [Outcome.COLLISION_ABORT]
    reason = result.attempts[0].reason
    assert reason.startswith("right_encircle: right_arm's tool stopped") and "mm short" in reason
    steps = [e["message"] for e in result.log if e["event"] == "step"]
    assert "pinch phase: unfold_right done" in steps
    if schedule == "sequential":
        assert "harvest phase: right_pre_encircle done" in steps


def test_fruit_that_stays_on_its_stem_is_a_detach_failure() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    world.detaches = False
    mission, _ = _mission(robot, world)
    result = mission.run()
    assert result.outcomes == [Outcome.DETACH_FAILURE]
    check = next(e for e in result.log if e["event"] == "grasp_check")
    assert check["on_tree"] and check["closure"] == 1.0


def test_a_fruit_in_the_cage_is_held_though_a_neighbour_hangs_where_it_hung() -> None:
    """In a cluster a neighbour hangs within centimetres of the target: after the harvest it is
    seen where the target hung. The cage's closure says the fruit is held; no retry."""

    class CagedRobot(FakeRobot):
        def end_effector_position(self, name: str) -> float:
            # The fingers stop on the fruit from the twist on, not from the next locate().
            if name == "cage" and ("roll", 1.0) in self.commands and self.ee["cage"] == 1.0:
                return 0.5
            return super().end_effector_position(name)

    robot = CagedRobot()
    target = ideal_fruit_W(robot.body_pose())
    world = FakeWorld(robot, [target, target + np.array([0.0, 0.03, 0.0])])
    mission, _ = _mission(robot, world, attempts_per_fruit=3)
    result = mission.run()
    assert result.outcomes[0] is Outcome.SUCCESS
    assert [a.attempt for a in result.attempts if a.target == 0] == [1]
    check = next(e for e in result.log if e["event"] == "grasp_check")
    assert check["on_tree"] and check["closure"] == 0.5


def _run_with_pinches(pinches: list[bool]) -> tuple[FakeRobot, Any, Any]:
    """A mission whose pinches close on the stem (True) or on nothing (False), in turn."""
    robot = FakeRobot()
    robot.pinches = pinches
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    mission, planner = _mission(robot, world)
    return robot, planner, mission.run()


def test_a_missed_pinch_is_tried_again_from_the_pregrasp() -> None:
    _, planner, result = _run_with_pinches([False, True])
    assert result.outcomes == [Outcome.SUCCESS]
    missed = [e for e in result.log if e["event"] == "pinch_missed"]
    assert len(missed) == 1 and "closure 1.00" in missed[0]["message"]
    # Back off to the pre-grasp with the jaws open, then the whole pinch phase again.
    assert planner.harvests == [
        tuple(s.name for s in PINCH_PHASE),
        ("open_pincher", "pinch_back_off"),
        tuple(s.name for s in PINCH_PHASE),
        tuple(s.name for s in HARVEST_PHASE),
    ]


def test_a_pinch_that_keeps_missing_ends_as_a_detach_failure() -> None:
    robot, planner, result = _run_with_pinches([False, False])
    assert result.outcomes == [Outcome.DETACH_FAILURE]
    assert "never pinched" in result.attempts[0].reason
    assert tuple(s.name for s in HARVEST_PHASE) not in planner.harvests  # the cage never came
    _assert_reset(robot)


@pytest.mark.parametrize("retries, outcome", [(2, Outcome.SUCCESS), (0, Outcome.UNREACHABLE)])
def test_a_fruit_swung_out_of_reach_after_the_pinch_is_located_again(
    retries: int, outcome: Outcome
) -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    ik = SequenceStepError("right_encircle", "right_arm cannot reach its cage target")
    planner = FakePlanner(harvest_faults=[None, ik])  # the pinch plans; the harvest once not
    mission, _ = _mission(robot, world, planner=planner, relocate_retries=retries)
    result = mission.run()
    assert result.outcomes == [outcome]
    relocated = [e for e in result.log if e["event"] == "relocated"]
    again = [e for e in result.log if e["event"] == "relocate_unreachable"]
    assert len(relocated) == (2 if retries else 1) and len(again) == (1 if retries else 0)
    if retries:
        assert "looking again" in again[0]["message"]
        assert relocated[1]["time"] > again[0]["time"]  # waited for the fruit to swing back
        assert planner.harvests.count(tuple(s.name for s in HARVEST_PHASE)) == 2
    else:
        _assert_reset(robot)
    _assert_log_consistent(result.log)


def test_nothing_visible_is_a_perception_failure() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [])
    mission, _ = _mission(robot, world)
    result = mission.run()
    assert result.outcomes == [Outcome.PERCEPTION_FAILURE]
    assert _states(result.log) == ["survey", "done"]


class ChoosingOperator(NeverCalledOperator):
    """Chooses like the scripted operator and records what it saw and where it drove."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[list[FruitEstimate]] = []
        self.driven: list[TargetHint | None] = []

    def choose(
        self, robot: Robot, estimates: Sequence[FruitEstimate], standoff_m: float
    ) -> TargetHint | None:
        self.seen.append(list(estimates))
        return ScriptedOperator(robot.body_pose).choose(robot, estimates, standoff_m)

    def drive_to_standoff(self, robot: Robot, target_hint: TargetHint | None) -> None:
        self.driven.append(target_hint)


def test_with_no_target_given_the_operator_looks_chooses_and_drives_to_what_it_saw() -> None:
    robot = FakeRobot()
    near = ideal_fruit_W(robot.body_pose())
    far = near + np.array([0.6, 0.2, 0.0])
    world = FakeWorld(robot, [near, far])  # the fake world's cage takes the first
    operator = ChoosingOperator()
    mission, planner = _mission(robot, world, operator=operator, look_at_B_m=(3.0, 0.0, 0.7))
    result = mission.run()
    assert result.outcomes == [Outcome.SUCCESS]
    # It looked (the camera aimed by a planned move, then back), saw both, chose the nearer.
    assert len(operator.seen) == 1 and len(operator.seen[0]) == 2
    hint = operator.driven[0]
    assert hint is not None
    np.testing.assert_allclose(hint.position_W, near)
    assert hint.standoff_m == MissionConfig().standoff_fruit_B_m[0]
    assert [m[0] for m in planner.motions[:2]] == ["spot_arm", "spot_arm"]
    looks = [e for e in result.log if e["event"] == "look"]
    assert looks and "2 fruit in view" in looks[-1]["message"]
    # The survey aimed at the chosen fruit, and it is the first target.
    np.testing.assert_allclose(result.targets[0].center_W, near)
    _assert_log_consistent(result.log)


def test_an_operator_who_sees_no_fruit_from_near_either_ends_the_mission() -> None:
    robot = FakeRobot()
    operator = ChoosingOperator()
    world = FakeWorld(robot, [])
    mission, _ = _mission(robot, world, operator=operator, look_at_B_m=(3, 0, 0.7))
    result = mission.run()
    assert result.outcomes == [Outcome.PERCEPTION_FAILURE]
    assert _states(result.log) == ["done"]
    # Three directions from the start, the walk towards the row, three again; no fruit walk.
    assert world.calls == 6
    assert len(operator.driven) == 1 and operator.driven[0] is not None
    assert operator.driven[0].label == "the row"


def test_a_look_that_shows_nothing_pans_then_walks_closer_and_looks_again() -> None:
    robot = FakeRobot()
    near = ideal_fruit_W(robot.body_pose())
    world = FakeWorld(robot, [near])
    world.blind_calls = {1, 2, 3}  # ahead, left and right from the start show nothing
    operator = ChoosingOperator()
    mission, _ = _mission(robot, world, operator=operator, look_at_B_m=(3.0, 0.0, 0.7))
    result = mission.run()
    looks = [e["message"] for e in result.log if e["event"] == "look"]
    assert looks[0] == "no fruit in view; walking 1.2 m closer"
    # Walked towards the row (1.8 m short of the look point), then to the fruit it saw.
    row, fruit = operator.driven
    assert row is not None and row.standoff_m == pytest.approx(1.8)
    assert fruit is not None
    np.testing.assert_allclose(fruit.position_W, near)
    assert world.calls >= 4 and len(operator.seen) == 1 and len(operator.seen[0]) == 1
    assert result.outcomes == [Outcome.SUCCESS]


def test_the_survey_puts_the_fruit_the_operator_chose_first() -> None:
    robot = FakeRobot()
    near = ideal_fruit_W(robot.body_pose())
    chosen = near + np.array([0.3, 0.1, 0.0])
    world = FakeWorld(robot, [near, chosen])
    mission, _ = _mission(robot, world)
    result = mission.run(TargetHint(chosen + 0.02, 1.15, "chosen"))
    np.testing.assert_allclose(result.targets[0].center_W, chosen)


def test_lost_at_perceive_is_target_lost() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    world.blind_calls = {2}
    mission, _ = _mission(robot, world)
    result = mission.run()
    assert result.outcomes == [Outcome.TARGET_LOST]
    assert _states(result.log)[:4] == ["survey", "nbv", "perceive", "reset"]


@pytest.mark.parametrize(
    ("order", "expected_first"),
    [("nearest", 1), ("lowest", 0)],
)
def test_several_fruits_are_ordered_and_harvested_in_turn(order: str, expected_first: int) -> None:
    robot = FakeRobot()
    near = ideal_fruit_W(robot.body_pose())
    far_low = near + np.array([0.5, 0.0, -0.2])
    world = FakeWorld(robot, [far_low, near])
    known = BodiesWorld(robot, None)  # hardware: no fruit in the model
    config = MissionConfig(max_fruits=2, order=order)
    mission = Mission(robot, FakePlanner(), world, NeverCalledOperator(), config, known)
    result = mission.run()
    assert len(known.asked) >= 2  # every plan asked for the world as a scene
    first = world.fruits[expected_first]
    np.testing.assert_allclose(result.targets[0].center_W, first)
    assert len(result.outcomes) == 2
    assert "next" in _states(result.log)
    _assert_log_consistent(result.log)


def test_timeout_ends_the_attempt() -> None:
    robot = FakeRobot()
    world = FakeWorld(robot, [ideal_fruit_W(robot.body_pose())])
    mission, _ = _mission(robot, world, attempt_timeout_s=1.0)
    result = mission.run()
    assert result.outcomes == [Outcome.TIMEOUT]
    _assert_reset(robot)


def test_illegal_transition_raises() -> None:
    robot = FakeRobot()
    mission, _ = _mission(robot, FakeWorld(robot, []))
    with pytest.raises(IllegalTransitionError, match="approach -> harvest"):
        mission._goto(MissionState.HARVEST)


def test_every_state_is_reachable_and_done_is_final() -> None:
    reachable = {MissionState.APPROACH}
    frontier = [MissionState.APPROACH]
    while frontier:
        for nxt in TRANSITIONS[frontier.pop()]:
            if nxt not in reachable:
                reachable.add(nxt)
                frontier.append(nxt)
    assert reachable == set(MissionState)
    assert TRANSITIONS[MissionState.DONE] == frozenset()


@pytest.mark.parametrize(
    ("offset", "text"),
    [
        ((0.0, 0.31, 0.0), "0.31 m left of"),
        ((0.0, -0.12, 0.05), "0.12 m right of"),
        ((0.2, 0.0, 0.0), "0.20 m in front of"),
        ((-0.2, 0.0, 0.1), "0.20 m short of"),
        ((0.0, 0.0, -0.15), "0.15 m below"),
    ],
)
def test_workspace_message_names_the_largest_offset(
    offset: tuple[float, float, float], text: str
) -> None:
    assert (
        workspace_message(offset) == f"target {text} the dual-arm workspace: reposition the robot"
    )


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="available: nearest, lowest, confidence"):
        MissionConfig(order="random")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="attempts_per_fruit"):
        MissionConfig(attempts_per_fruit=0)
