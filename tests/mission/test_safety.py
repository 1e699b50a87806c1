"""The safety layer with a fake robot: limits, watchdog on a hand-driven clock, E-Stop, dry run."""

from __future__ import annotations

import io
import json
import math
import threading
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from locoharv.errors import UnknownNameError
from locoharv.mission.safety import EStopError, SafeRobot, SafetyLimits
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.interface import ExecutionReport, Robot
from locoharv.robot.trajectory import JointTrajectory, time_parameterize

LEFT = dac.LEFT_ARM.joint_names
COMMANDS = ("follow", "command_end_effector", "command_base", "wait", "stop")


class FakeRobot:
    """Records every call; its clock is set by hand; ``follow`` can block until ``stop``."""

    def __init__(self, block_follow: bool = False) -> None:
        self.now = 0.0
        self.calls: list[tuple[str, Any]] = []
        self.block_follow = block_follow
        self.following = threading.Event()
        self.stopped = threading.Event()

    def time(self) -> float:
        return self.now

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        return np.zeros(len(dac.LEFT_ARM.joints if arm == "left_arm" else dac.RIGHT_ARM.joints))

    def end_effector_position(self, name: str) -> float:
        return 0.0

    def follow(
        self, arm: str, trajectory: JointTrajectory, rate_hz: float = 10.0
    ) -> ExecutionReport:
        self.calls.append(("follow", (arm, trajectory, rate_hz)))
        if self.block_follow:
            self.following.set()
            assert self.stopped.wait(5.0), "follow never stopped"
            return ExecutionReport(False, 1, 0.0, 0.0, "stopped")
        return ExecutionReport(True, len(trajectory.times), trajectory.duration, 0.0)

    def command_end_effector(self, name: str, value: float, duration_s: float) -> None:
        self.calls.append(("command_end_effector", (name, value, duration_s)))

    def command_base(self, vx: float, vy: float, wz: float) -> None:
        self.calls.append(("command_base", (vx, vy, wz)))

    def wait(self, duration_s: float) -> None:
        self.calls.append(("wait", duration_s))

    def camera_frame(self) -> Any:
        return None

    def lidar_scan(self) -> Any:
        return None

    def body_pose(self) -> NDArray[np.float64]:
        return np.eye(4)

    def stop(self) -> None:
        self.calls.append(("stop", None))
        self.stopped.set()

    def sent(self, name: str) -> list[Any]:
        return [args for n, args in self.calls if n == name]


def _traj(path: list[list[float]], vel: float = 2.0, acc: float = 20.0) -> JointTrajectory:
    return time_parameterize(np.array(path), vel, acc, joint_names=LEFT)


def _safe(robot: FakeRobot, **kwargs: Any) -> SafeRobot:
    return SafeRobot(robot, watchdog_thread=False, **kwargs)


def test_safe_robot_is_a_robot() -> None:
    assert isinstance(SafeRobot(FakeRobot(), watchdog_thread=False), Robot)


def test_positions_are_clipped_to_the_joint_limits() -> None:
    robot = FakeRobot()
    safe = _safe(robot)
    over = _traj([[0.0, 0.0, 0.0, 0.0], [3.9, 1.9, -2.4, 0.5]])  # j1-j3 beyond their limits
    safe.follow("left_arm", over)
    ((_, stream, rate),) = robot.sent("follow")
    assert rate == 10.0
    # The 10 Hz stream itself (the last setpoint may come sooner: the trajectory's end).
    np.testing.assert_allclose(np.diff(stream.times)[:-1], 0.1, atol=1e-9)
    lower, upper = np.array(dac.LEFT_ARM.lower), np.array(dac.LEFT_ARM.upper)
    assert np.all(stream.positions >= lower) and np.all(stream.positions <= upper)
    # What the backend streams from it, densely, stays inside too.
    dense = stream.at(np.linspace(stream.times[0], stream.times[-1], 2000))
    assert np.all(dense >= lower - 1e-12) and np.all(dense <= upper + 1e-12)
    np.testing.assert_allclose(stream.positions[-1], [3.4, 1.6, -2.0, 0.5])
    # Within limits, the stream is the trajectory's own 10 Hz sampling.
    ok = _traj([[0.0, 0.0, 0.0, 0.0], [1.0, 0.5, -0.5, 0.2]])
    safe.follow("left_arm", ok)
    np.testing.assert_array_equal(robot.sent("follow")[1][1].positions, ok.sample(10.0).positions)


def test_too_fast_streams_are_slowed_down_along_the_same_path() -> None:
    robot = FakeRobot()
    safe = _safe(robot)
    vmax = dac.SERVO.max_speed
    fast = _traj([[0.0, 0.0, 0.0, 0.0], [2.0, 1.0, 0.0, 0.0]], vel=3.0 * vmax, acc=500.0)
    safe.follow("left_arm", fast)
    ((_, stream, _),) = robot.sent("follow")
    steps = np.abs(np.diff(stream.positions, axis=0)) / np.diff(stream.times)[:, None]
    assert steps.max() <= vmax * (1 + 1e-9)
    assert np.abs(stream.velocities).max() <= vmax * (1 + 1e-9)
    assert stream.duration > fast.duration * 1.5
    np.testing.assert_allclose(stream.positions[-1], fast.positions[-1])
    # Every setpoint lies on the planned straight segment (the path is unchanged).
    d = fast.positions[-1] - fast.positions[0]
    s = stream.positions @ d / (d @ d)
    np.testing.assert_allclose(stream.positions, np.outer(s, d), atol=1e-9)


def test_bad_arm_joints_and_end_effector_values() -> None:
    robot = FakeRobot()
    safe = _safe(robot)
    with pytest.raises(UnknownNameError, match="available: spot_arm, left_arm, right_arm"):
        safe.follow("tail", _traj([[0.0] * 4, [0.1] * 4]))
    with pytest.raises(ValueError, match="are not"):
        safe.follow("right_arm", _traj([[0.0] * 4, [0.1] * 4]))
    safe.command_end_effector("pincher", 1.4, 0.5)
    safe.command_end_effector("roll", -4.0, 0.5)
    assert robot.sent("command_end_effector") == [
        ("pincher", 1.0, 0.5),
        ("roll", dac.CAGE_ROLL_RANGE_RAD[0], 0.5),
    ]


def test_watchdog_stops_a_moving_base_after_300_ms_of_silence() -> None:
    robot = FakeRobot()
    safe = _safe(robot)
    safe.command_base(0.3, 0.0, 0.0)
    robot.now = 0.29
    assert not safe.poll_watchdog()
    safe.command_base(0.3, 0.0, 0.1)  # renewed at 0.29 s: covered until 0.59 s
    robot.now = 0.58
    assert not safe.poll_watchdog()
    assert robot.sent("stop") == []
    robot.now = 0.60
    assert safe.poll_watchdog()
    assert len(robot.sent("stop")) == 1 and safe.watchdog_trips == 1
    robot.now = 5.0
    assert not safe.poll_watchdog()  # tripped once, then disarmed until the next command
    safe.command_base(0.0, 0.0, 0.0)  # a stopped base needs no renewal
    robot.now = 50.0
    assert not safe.poll_watchdog()


def test_watchdog_covers_a_running_follow_and_stops_a_hung_one() -> None:
    robot = FakeRobot(block_follow=True)
    safe = _safe(robot, settle_s=0.5)
    traj = _traj([[0.0] * 4, [1.0, 0.0, 0.0, 0.0]])
    worker = threading.Thread(target=safe.follow, args=("left_arm", traj))
    worker.start()
    assert robot.following.wait(5.0)
    robot.now = traj.duration + 0.5 + 0.29  # the trajectory, its settling, 290 ms of silence
    assert not safe.poll_watchdog()
    robot.now = traj.duration + 0.5 + 0.31
    assert safe.poll_watchdog()
    worker.join(5.0)
    assert not worker.is_alive() and len(robot.sent("stop")) == 1


def test_watchdog_thread_runs_on_the_robot_clock() -> None:
    robot = FakeRobot()
    with SafeRobot(robot) as safe:
        safe.command_base(0.5, 0.0, 0.0)
        robot.now = 0.31
        assert robot.stopped.wait(5.0)
    assert safe.watchdog_trips == 1


def _enter_state(state: str, robot: FakeRobot, safe: SafeRobot) -> threading.Thread | None:
    if state == "moving_base":
        safe.command_base(0.4, 0.0, 0.0)
    elif state == "after_watchdog_trip":
        safe.command_base(0.4, 0.0, 0.0)
        robot.now = 1.0
        assert safe.poll_watchdog()
    elif state == "estopped":
        safe.estop("first press")
    elif state == "following":
        robot.block_follow = True
        traj = _traj([[0.0] * 4, [1.0, 0.0, 0.0, 0.0]])
        worker = threading.Thread(target=safe.follow, args=("left_arm", traj))
        worker.start()
        assert robot.following.wait(5.0)
        return worker
    return None


@pytest.mark.parametrize(
    "state", ["idle", "moving_base", "following", "after_watchdog_trip", "estopped", "dry_run"]
)
def test_estop_works_from_every_state_and_latches(state: str) -> None:
    robot = FakeRobot()
    safe = _safe(robot, dry_run=state == "dry_run")
    worker = _enter_state(state, robot, safe)
    stops_before = len(robot.sent("stop"))
    safe.estop()
    assert safe.estopped
    assert len(robot.sent("stop")) == stops_before + 1  # reaches the robot, dry run or not
    if worker is not None:
        worker.join(5.0)
        assert not worker.is_alive()
    robot.block_follow = False
    calls_before = len(robot.calls)
    traj = _traj([[0.0] * 4, [0.1] * 4])
    with pytest.raises(EStopError, match="E-Stop latched"):
        safe.follow("left_arm", traj)
    with pytest.raises(EStopError):
        safe.command_base(0.1, 0.0, 0.0)
    with pytest.raises(EStopError):
        safe.command_end_effector("cage", 1.0, 0.5)
    assert len(robot.calls) == calls_before  # nothing left
    safe.joint_positions("left_arm")  # reads stay available
    safe.stop()  # stopping is never refused
    safe.release()
    assert safe.follow("left_arm", traj).completed


def test_dry_run_logs_the_exact_commands_and_sends_nothing() -> None:
    robot = FakeRobot()
    log = io.StringIO()
    safe = _safe(robot, dry_run=True, log=log)
    traj = _traj([[0.0] * 4, [3.8, 0.5, -0.5, 0.2]])  # j1 clipped at 3.4 rad
    report = safe.follow("left_arm", traj)
    safe.command_end_effector("pincher", 0.8, 1.0)
    safe.command_base(0.2, 0.0, 0.0)
    safe.wait(0.5)
    safe.stop()
    assert [n for n, _ in robot.calls if n in COMMANDS] == []  # nothing sent
    lines = [json.loads(s) for s in log.getvalue().splitlines()]
    assert [x["command"] for x in lines] == ["follow", "end_effector", "base", "wait", "stop"]
    assert not any(x["sent"] for x in lines)
    follow = lines[0]
    # The logged stream is exactly what a real run would have sent.
    live_robot = FakeRobot()
    _safe(live_robot).follow("left_arm", traj)
    ((_, stream, _),) = live_robot.sent("follow")
    assert follow["positions"] == stream.positions.tolist()
    assert follow["times"] == stream.times.tolist()
    assert follow["joint_names"] == list(LEFT) and follow["clipped"] > 0
    assert lines[1] == {**lines[1], "name": "pincher", "value": 0.8, "duration_s": 1.0}
    # Reads answer with the commanded state; the clock advances by the commands' durations.
    assert report.completed and report.reason == "dry run"
    np.testing.assert_allclose(safe.joint_positions("left_arm"), [3.4, 0.5, -0.5, 0.2])
    assert safe.end_effector_position("pincher") == 0.8
    assert safe.time() == pytest.approx(stream.duration + 1.0 + 0.5)
    assert not math.isnan(follow["t"])


def test_live_commands_are_logged_as_sent() -> None:
    robot = FakeRobot()
    log = io.StringIO()
    safe = _safe(robot, log=log)
    safe.follow("left_arm", _traj([[0.0] * 4, [0.3] * 4]))
    (entry,) = [json.loads(s) for s in log.getvalue().splitlines()]
    assert entry["sent"] and entry["positions"] == robot.sent("follow")[0][1].positions.tolist()


def test_limits_come_from_the_robot_constants() -> None:
    limits = SafetyLimits.from_robot()
    assert set(limits.arms) == {"spot_arm", "left_arm", "right_arm"}
    assert limits.arm("right_arm").lower == dac.RIGHT_ARM.lower
    assert limits.arm("spot_arm").velocity == (10.0,) * 6


def test_arms_streamed_together_are_each_checked_and_sent_at_once() -> None:
    robot = FakeRobot()
    sent: list[dict[str, JointTrajectory]] = []
    robot.follow_arms = lambda trajectories, rate_hz=10.0: (  # type: ignore[attr-defined]
        sent.append(dict(trajectories))
        or {a: ExecutionReport(True, 1, t.duration, 0.0) for a, t in trajectories.items()}
    )
    safe = _safe(robot)
    over = _traj([[0.0, 0.0, 0.0, 0.0], [3.9, 1.9, -2.4, 0.5]])  # beyond the left arm's limits
    right = time_parameterize(
        np.array([[0.0, 0.0, 0.0], [0.2, 0.1, -0.1]]), 2.0, 20.0,
        joint_names=dac.RIGHT_ARM.joint_names,
    )  # fmt: skip
    reports = safe.follow_arms({"left_arm": over, "right_arm": right})
    assert set(reports) == {"left_arm", "right_arm"}
    ((streams),) = sent
    np.testing.assert_allclose(streams["left_arm"].positions[-1], [3.4, 1.6, -2.0, 0.5])
    np.testing.assert_array_equal(streams["right_arm"].positions, right.sample(10.0).positions)
    with pytest.raises(UnknownNameError):
        safe.follow_arms({"tail": right})
    # Dry run: both logged, nothing sent, the longer one's time passes.
    dry = _safe(FakeRobot(), dry_run=True)
    dry_reports = dry.follow_arms({"left_arm": over, "right_arm": right})
    assert all(r.reason == "dry run" for r in dry_reports.values())
