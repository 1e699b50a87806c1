"""The Spot driver: the bosdyn commands it builds, and a whole session against the local Spot."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from bosdyn.api import robot_command_pb2
from local_spot import local_spot_config

from locoharv.drivers.spot import SpotCommandError, SpotConnectionError, SpotDriver
from locoharv.drivers.spot_commands import (
    MAX_ARM_TRAJECTORY_POINTS,
    arm_joint_move_command,
    split_trajectory,
    stop_command,
    velocity_command,
)
from locoharv.drivers.spot_emulator import SpotEmulator
from locoharv.robot.spot_constants import ARM_JOINT_ACCEL_LIMITS_RAD_S2, ARM_JOINT_NAMES, ARM_JOINTS
from locoharv.robot.trajectory import JointTrajectory

_FIELDS = ("sh0", "sh1", "el0", "el1", "wr0", "wr1")


def _ramp(q0: np.ndarray, q1: np.ndarray, duration: float, n: int) -> JointTrajectory:
    times = np.linspace(0.0, duration, n)
    positions = q0 + (q1 - q0) * (times / duration)[:, None]
    velocities = np.tile((q1 - q0) / duration, (n, 1))
    return JointTrajectory(ARM_JOINT_NAMES, times, positions, velocities)


def test_arm_joint_move_command_is_a_valid_protobuf_with_the_planned_knots() -> None:
    n = MAX_ARM_TRAJECTORY_POINTS
    traj = _ramp(np.zeros(6), np.array([0.1, -1.0, 1.5, 0.2, -0.3, 0.4]), 1.2, n)
    traj = JointTrajectory(traj.joint_names, traj.times + 5.0, traj.positions, traj.velocities)
    command = arm_joint_move_command(traj, reference_time_s=1_700_000_000.25)
    parsed = robot_command_pb2.RobotCommand.FromString(command.SerializeToString())
    assert parsed.IsInitialized()
    trajectory = parsed.synchronized_command.arm_command.arm_joint_move_command.trajectory
    assert len(trajectory.points) == n
    # The robot's joint limits travel with every trajectory (Spot arm: 10 rad/s, 5 rad/s²).
    assert trajectory.maximum_velocity.value == min(j.velocity for j in ARM_JOINTS) == 10.0
    assert trajectory.maximum_acceleration.value == min(ARM_JOINT_ACCEL_LIMITS_RAD_S2) == 5.0
    for k, point in enumerate(trajectory.points):
        q = [getattr(point.position, f).value for f in _FIELDS]
        v = [getattr(point.velocity, f).value for f in _FIELDS]
        assert q == pytest.approx(traj.positions[k], abs=1e-12)
        assert v == pytest.approx(traj.velocities[k], abs=1e-12)
        t = point.time_since_reference.seconds + point.time_since_reference.nanos * 1e-9
        assert t == pytest.approx(traj.times[k] - 5.0, abs=1e-9)  # relative to the first knot
    ref = trajectory.reference_time
    assert ref.seconds + ref.nanos * 1e-9 == pytest.approx(1_700_000_000.25, abs=1e-6)


def test_arm_command_rejects_other_joints_and_too_many_points() -> None:
    traj = _ramp(np.zeros(6), np.ones(6), 1.0, 3)
    wrong = JointTrajectory(tuple("abcdef"), traj.times, traj.positions, traj.velocities)
    with pytest.raises(ValueError, match="not"):
        arm_joint_move_command(wrong)
    with pytest.raises(ValueError, match="points"):
        arm_joint_move_command(_ramp(np.zeros(6), np.ones(6), 60.0, MAX_ARM_TRAJECTORY_POINTS + 1))


def test_long_streams_split_into_chunks_that_join_at_shared_knots() -> None:
    traj = _ramp(np.zeros(6), np.ones(6), 60.0, 601)  # a 60 s stream at 10 Hz
    chunks = split_trajectory(traj)
    assert all(len(c.times) <= MAX_ARM_TRAJECTORY_POINTS for c in chunks)
    for a, b in itertools.pairwise(chunks):
        assert b.times[0] == a.times[-1]
        np.testing.assert_array_equal(b.positions[0], a.positions[-1])
    joined = np.concatenate([chunks[0].times] + [c.times[1:] for c in chunks[1:]])
    np.testing.assert_array_equal(joined, traj.times)


def test_velocity_and_stop_commands_are_valid_protobufs() -> None:
    cmd = velocity_command(0.3, -0.1, 0.2)
    parsed = robot_command_pb2.RobotCommand.FromString(cmd.SerializeToString())
    v = parsed.synchronized_command.mobility_command.se2_velocity_request.velocity
    assert (v.linear.x, v.linear.y, v.angular) == pytest.approx((0.3, -0.1, 0.2))
    assert stop_command().full_body_command.HasField("stop_request")


def test_a_whole_session_lost_connection_and_recovery(spot: SpotEmulator) -> None:
    driver = SpotDriver(local_spot_config(spot)).connect()
    s = spot.services
    # Authenticated, time-synced, lease acquired, E-Stop endpoint registered, powered, standing.
    assert s.tokens and s.lease is not None and len(s.estop_endpoints) == 1
    assert driver.motors_on()
    np.testing.assert_allclose(driver.arm_joint_positions(), spot.arm_q())

    goal = np.array([0.0, -1.2, 1.8, 0.0, 0.6, 0.0])
    report = driver.follow_arm(_ramp(driver.arm_joint_positions(), goal, 1.0, 11))
    assert report.completed and report.commands == 11
    np.testing.assert_allclose(spot.arm_q(), goal, atol=1e-9)
    np.testing.assert_allclose(driver.arm_joint_positions(), goal, atol=1e-9)
    arm = [c for c in s.robot.commands if c.synchronized_command.HasField("arm_command")]
    sizes = [
        len(c.synchronized_command.arm_command.arm_joint_move_command.trajectory.points)
        for c in arm
    ]
    assert sizes == [MAX_ARM_TRAJECTORY_POINTS, 2]  # 11 knots: 10, then the shared knot and 1

    driver.command_velocity(0.5, 0.0, 0.0)
    time.sleep(0.3)
    x_moving = driver.body_pose()[0, 3]
    assert 0.05 < x_moving < 0.3
    time.sleep(0.5)  # the command expires by itself (VELOCITY_COMMAND_S)
    x_end = spot.body_xyyaw()[0]
    time.sleep(0.2)
    assert spot.body_xyyaw()[0] == pytest.approx(x_end)

    images = driver.hand_images()
    assert images.rgb.shape == (480, 640, 3) and images.depth.shape == (480, 640)
    assert float(np.median(images.depth)) == pytest.approx(0.8)

    # The connection drops: the next RPC says so, the session is marked lost, stop() does not
    # raise, and the robot cuts its motors by itself when the E-Stop check-ins stop.
    spot.stop()
    with pytest.raises(SpotConnectionError, match="lost"):
        driver.arm_joint_positions()
    assert not driver.connected
    assert driver.stop() is False
    deadline = time.monotonic() + 3.0
    while not s.robot.estopped and time.monotonic() < deadline:
        time.sleep(0.05)
    assert s.robot.estopped and not s.robot.motors_on

    # The robot comes back (rebooted): a fresh session works again.
    spot.restart()
    driver.reconnect()
    assert driver.connected and driver.motors_on()
    report = driver.follow_arm(_ramp(driver.arm_joint_positions(), np.zeros(6) + 0.1, 0.5, 6))
    assert report.completed
    driver.close()
    assert s.lease is None and not s.estop_endpoints  # returned and deregistered


def test_follow_reports_a_connection_lost_mid_motion(spot: SpotEmulator) -> None:
    driver = SpotDriver(local_spot_config(spot)).connect()
    traj = _ramp(driver.arm_joint_positions(), np.zeros(6), 2.0, 21)
    import threading

    threading.Timer(0.5, spot.stop).start()
    report = driver.follow_arm(traj)
    assert not report.completed and "lost" in report.reason
    driver.close()


def test_wrong_password_and_read_only_sessions(spot: SpotEmulator) -> None:
    with pytest.raises(SpotCommandError):
        SpotDriver(local_spot_config(spot, password="nope")).connect()
    driver = SpotDriver(local_spot_config(spot), read_only=True).connect()
    assert spot.services.lease is None and not spot.services.estop_endpoints
    assert not driver.motors_on()
    with pytest.raises(SpotCommandError, match="read-only"):
        driver.command_velocity(0.1, 0.0, 0.0)
    driver.close()
