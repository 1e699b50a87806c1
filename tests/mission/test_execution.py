"""The executor's steady-state compensation, and its feed-forward into the next motion."""

from __future__ import annotations

import numpy as np

from locoharv.mission.execution import follow_arms_with_correction, follow_with_correction
from locoharv.robot.arms import arm_joints
from locoharv.robot.interface import ExecutionReport
from locoharv.robot.trajectory import JointTrajectory, time_parameterize

SAG = np.array([0.0, -0.03, -0.01, 0.0])  # a proportional servo settles this short [rad]


class SaggingArm:
    """The left arm: it settles at its last setpoint plus a constant sag."""

    def __init__(self) -> None:
        self.q = np.array([0.0, 0.3, 0.3, 0.0])
        self.commanded: list[np.ndarray] = []  # every setpoint streamed

    def follow(self, arm: str, trajectory: JointTrajectory, rate_hz: float) -> ExecutionReport:
        samples = trajectory.sample(rate_hz)
        self.commanded += [np.asarray(p) for p in samples.positions]
        self.q = np.asarray(samples.positions[-1]) + SAG
        return ExecutionReport(True, len(samples.positions), trajectory.duration, 0.0)

    def joint_positions(self, arm: str) -> np.ndarray:
        return self.q.copy()


def _move(start: np.ndarray, goal: np.ndarray) -> JointTrajectory:
    n = len(start)
    return time_parameterize(
        np.stack([start, goal]),
        np.full(n, 2.0),
        np.full(n, 10.0),
        joint_names=arm_joints("left_arm"),
    )


def test_the_sag_is_corrected_and_fed_into_the_next_motion() -> None:
    robot = SaggingArm()
    sag: dict[str, np.ndarray] = {}
    goal1 = np.array([0.2, 0.5, 0.2, 0.0])
    report = follow_with_correction(robot, "left_arm", _move(robot.q, goal1), sag=sag)  # type: ignore[arg-type]
    assert report.completed
    np.testing.assert_allclose(robot.q, goal1, atol=0.004)
    np.testing.assert_allclose(sag["left_arm"], -SAG, atol=0.004)
    # The next motion starts from where the last command left off: no drop by the sag.
    robot.commanded.clear()
    goal2 = np.array([0.3, 0.6, 0.1, 0.0])
    follow_with_correction(robot, "left_arm", _move(goal1, goal2), sag=sag)  # type: ignore[arg-type]
    np.testing.assert_allclose(robot.commanded[0], goal1 + sag["left_arm"], atol=0.004)
    # It arrives without a correction move: the last setpoint is goal + sag.
    np.testing.assert_allclose(robot.q, goal2, atol=0.004)


def test_without_the_memory_each_motion_starts_uncompensated() -> None:
    robot = SaggingArm()
    goal1 = np.array([0.2, 0.5, 0.2, 0.0])
    follow_with_correction(robot, "left_arm", _move(robot.q, goal1))  # type: ignore[arg-type]
    robot.commanded.clear()
    follow_with_correction(robot, "left_arm", _move(goal1, goal1 + 0.1))  # type: ignore[arg-type]
    np.testing.assert_allclose(robot.commanded[0], goal1, atol=1e-9)


class SaggingArms(SaggingArm):
    """Both small arms, each settling at its last setpoint plus its sag; counts the streams."""

    def __init__(self) -> None:
        super().__init__()
        self.qs = {"left_arm": self.q.copy(), "right_arm": np.zeros(3)}
        self.sags = {"left_arm": SAG, "right_arm": np.array([0.0, -0.02, 0.01])}
        self.streams: list[tuple[str, ...]] = []

    def follow(self, arm: str, trajectory: JointTrajectory, rate_hz: float) -> ExecutionReport:
        return self.follow_arms({arm: trajectory}, rate_hz)[arm]

    def follow_arms(
        self, trajectories: dict[str, JointTrajectory], rate_hz: float
    ) -> dict[str, ExecutionReport]:
        self.streams.append(tuple(trajectories))
        reports = {}
        for arm, trajectory in trajectories.items():
            samples = trajectory.sample(rate_hz)
            self.qs[arm] = np.asarray(samples.positions[-1]) + self.sags[arm]
            reports[arm] = ExecutionReport(True, len(samples.positions), trajectory.duration, 0.0)
        return reports

    def joint_positions(self, arm: str) -> np.ndarray:
        return self.qs[arm].copy()


def _move_arm(arm: str, start: np.ndarray, goal: np.ndarray) -> JointTrajectory:
    n = len(start)
    return time_parameterize(
        np.stack([start, goal]), np.full(n, 2.0), np.full(n, 10.0), joint_names=arm_joints(arm)
    )


def test_a_free_move_learns_the_sag_without_a_correction_move() -> None:
    robot = SaggingArms()
    sag: dict[str, np.ndarray] = {}
    goal = np.array([0.2, 0.5, 0.2, 0.0])
    start = robot.qs["left_arm"]
    report = follow_with_correction(
        robot,  # type: ignore[arg-type]
        "left_arm",
        _move_arm("left_arm", start, goal),
        sag=sag,
        precise=False,
    )
    assert robot.streams == [("left_arm",)]  # the motion alone: no correction streamed
    assert report.completed
    np.testing.assert_allclose(robot.qs["left_arm"], goal + SAG, atol=1e-9)  # still sagging
    np.testing.assert_allclose(sag["left_arm"], -SAG, atol=1e-9)  # ... and learnt
    # A precise move next arrives exactly, its path shifted by the learnt sag from the start.
    goal2 = goal + np.array([0.1, 0.05, 0.0, 0.0])
    follow_with_correction(
        robot,  # type: ignore[arg-type]
        "left_arm",
        _move_arm("left_arm", goal, goal2),
        sag=sag,
    )
    assert robot.streams == [("left_arm",)] * 2
    np.testing.assert_allclose(robot.qs["left_arm"], goal2, atol=1e-9)


def test_a_precise_move_is_corrected() -> None:
    robot = SaggingArms()
    goal = np.array([0.2, 0.5, 0.2, 0.0])
    follow_with_correction(
        robot,  # type: ignore[arg-type]
        "left_arm",
        _move_arm("left_arm", robot.qs["left_arm"], goal),
        sag={},
        precise=True,
    )
    assert len(robot.streams) >= 2  # the motion, then a correction move
    np.testing.assert_allclose(robot.qs["left_arm"], goal, atol=0.004)


def test_arms_moving_together_share_one_stream_and_each_learns_its_sag() -> None:
    robot = SaggingArms()
    sag: dict[str, np.ndarray] = {}
    goals = {"left_arm": np.array([0.2, 0.5, 0.2, 0.0]), "right_arm": np.array([0.1, 0.2, -0.3])}
    moves = {arm: _move_arm(arm, robot.qs[arm], goals[arm]) for arm in goals}
    reports = follow_arms_with_correction(robot, moves, sag=sag, precise=False)  # type: ignore[arg-type]
    assert robot.streams == [("left_arm", "right_arm")]
    assert set(reports) == set(goals)
    for arm in goals:
        np.testing.assert_allclose(sag[arm], -robot.sags[arm], atol=1e-9)
