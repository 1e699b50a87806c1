"""The small arms' settle after a streamed motion (``HardwareRobot._follow_servos``): it ends
when the joints reach the goal or come to rest short of it (a loaded servo's sag), not only at
the timeout; a joint still creeping towards the goal is waited for."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from locoharv.drivers.hardware import (
    SETTLE_READ_PERIOD_S,
    SETTLE_TIMEOUT_S,
    SETTLE_TOLERANCE_RAD,
    SETTLED_STEP_RAD,
    HardwareRobot,
)
from locoharv.drivers.lx16a_protocol import DEG_PER_TICK
from locoharv.robot.arms import arm_joints
from locoharv.robot.trajectory import time_parameterize


class _Spot:
    def robot_state(self) -> float:
        return time.monotonic()

    def body_pose(self, state: float) -> np.ndarray:
        return np.eye(4)

    def arm_joint_positions(self, state: float) -> np.ndarray:
        return np.zeros(6)

    def stop(self) -> None:
        pass


class _Servos:
    """A left arm whose joint 0 reads ``sag`` below its last setpoint, ``creep`` [rad/s] of
    it closing after the stream ends; readings quantised to whole ticks as an LX-16A's."""

    def __init__(self, sag: float, creep: float = 0.0) -> None:
        self.sag, self.creep = sag, creep
        self.goal = np.zeros(4)
        self.last_command = time.monotonic()

    def command_arm(self, arm: str, q: Any, move_time_s: float) -> None:
        self.goal = np.asarray(q, dtype=float).copy()
        self.last_command = time.monotonic()

    def read_arm(self, arm: str) -> np.ndarray:
        left = max(0.0, self.sag - self.creep * (time.monotonic() - self.last_command))
        q = self.goal.copy()
        q[0] -= left
        tick = math.radians(DEG_PER_TICK)
        return np.round(q / tick) * tick

    def command_end_effector(self, *args: Any) -> None:
        pass

    def stop(self) -> None:
        pass


def _follow(servos: _Servos) -> tuple[Any, float]:
    robot = HardwareRobot(_Spot(), servos, lidar=None)  # type: ignore[arg-type]
    try:
        q1 = np.array([0.3, 0.0, 0.0, 0.0])
        trajectory = time_parameterize(
            [np.zeros(4), q1], [6.0] * 4, [20.0] * 4, joint_names=arm_joints("left_arm")
        )
        t0 = time.monotonic()
        report = robot.follow("left_arm", trajectory)
        return report, time.monotonic() - t0 - trajectory.duration
    finally:
        robot.stop_sampler()


def test_a_servo_at_rest_short_of_its_goal_ends_the_settle_early() -> None:
    # Sagging 0.04 rad (twice the tolerance) and not moving: at rest after two reads.
    report, settle = _follow(_Servos(sag=2 * SETTLE_TOLERANCE_RAD))
    assert report.completed  # within 5 tolerances: the correction removes the rest
    assert report.max_tracking_error_rad > SETTLE_TOLERANCE_RAD
    assert settle < SETTLE_TIMEOUT_S / 2


def test_a_joint_still_closing_on_its_goal_is_waited_for() -> None:
    # 0.04 rad short, closing at 0.3 rad/s: 0.015 rad per 50 ms read, well above the rest
    # threshold, so the settle waits until the joint is within the tolerance.
    creep = 0.3
    assert creep * SETTLE_READ_PERIOD_S > 2 * SETTLED_STEP_RAD
    report, _ = _follow(_Servos(sag=2 * SETTLE_TOLERANCE_RAD, creep=creep))
    assert report.max_tracking_error_rad < SETTLE_TOLERANCE_RAD
    assert report.completed


class _TwoArms(_Servos):
    """Both small arms at their setpoints, every command logged with its time."""

    def __init__(self) -> None:
        super().__init__(sag=0.0)
        self.goals = {"left_arm": np.zeros(4), "right_arm": np.zeros(3)}
        self.commands: list[tuple[str, float]] = []

    def command_arm(self, arm: str, q: Any, move_time_s: float) -> None:
        self.goals[arm] = np.asarray(q, dtype=float).copy()
        self.commands.append((arm, time.monotonic()))

    def read_arm(self, arm: str) -> np.ndarray:
        return self.goals[arm].copy()


def test_both_small_arms_stream_in_one_loop() -> None:
    servos = _TwoArms()
    robot = HardwareRobot(_Spot(), servos, lidar=None)  # type: ignore[arg-type]
    try:
        moves = {
            arm: time_parameterize(
                [np.zeros(n), np.full(n, 0.3 if arm == "left_arm" else 0.6)],
                [2.0] * n,
                [20.0] * n,
                joint_names=arm_joints(arm),
            )
            for arm, n in (("left_arm", 4), ("right_arm", 3))
        }
        t0 = time.monotonic()
        reports = robot.follow_arms(moves)
        elapsed = time.monotonic() - t0
        longest = max(m.duration for m in moves.values())
        assert elapsed < longest + 0.3 < sum(m.duration for m in moves.values()) + 0.3
        assert all(r.completed for r in reports.values())
        # Within each period both arms got their setpoint, left then right, while both move.
        first = [arm for arm, _ in servos.commands[:4]]
        assert first == ["left_arm", "right_arm", "left_arm", "right_arm"]
        for arm, move in moves.items():
            np.testing.assert_allclose(servos.goals[arm], move.positions[-1])
        try:
            robot.follow_arms({"spot_arm": moves["left_arm"], "left_arm": moves["left_arm"]})
        except ValueError as exc:
            assert "Spot arm alone" in str(exc)
        else:
            raise AssertionError("the Spot arm with a small arm was not refused")
    finally:
        robot.stop_sampler()
