"""Spot's commands as bosdyn protobufs: the arm's joint trajectory, base velocity and a stop.

What :class:`~locoharv.drivers.spot.SpotDriver` sends, built here without a robot (the tests
parse them): :func:`arm_joint_move_command` carries every setpoint with its velocity and its time
since a common reference time; :func:`split_trajectory` cuts a long stream into chunks of at most
``MAX_ARM_TRAJECTORY_POINTS`` that join without a gap.
"""

from __future__ import annotations

import math
from typing import Any

from locoharv.robot.spot_constants import ARM_JOINT_ACCEL_LIMITS_RAD_S2, ARM_JOINT_NAMES, ARM_JOINTS
from locoharv.robot.trajectory import JointTrajectory

__all__ = [
    "ARM_MAX_ACCELERATION_RAD_S2",
    "ARM_MAX_VELOCITY_RAD_S",
    "MAX_ARM_TRAJECTORY_POINTS",
    "arm_joint_move_command",
    "split_trajectory",
    "stop_command",
    "velocity_command",
]

# An ArmJointTrajectory carries at most this many points: "we are only allowed to send a maximum
# of 10 points in an ArmJointTrajectory, as some checking / optimization is done under the hood"
# (Spot SDK, python/examples/arm_joint_move/arm_joint_long_trajectory.py; arm_command.proto: the
# robot's planner "works on a moving window of up to 10 points"). Longer streams go out in
# chunks, each starting at the previous one's last point, as that example does.
MAX_ARM_TRAJECTORY_POINTS = 10
# The limits every ArmJointTrajectory carries (arm_command.proto: "maximum_velocity in rad/s that
# any joint is allowed to achieve", "maximum_acceleration in rad/s^2"; unset, the robot uses its
# defaults): the slowest joint's velocity limit [rad/s] and the smallest acceleration limit
# [rad/s²] of the arm in robot/spot_constants.py, the ones the planner and the safety layer use.
ARM_MAX_VELOCITY_RAD_S = min(j.velocity for j in ARM_JOINTS)
ARM_MAX_ACCELERATION_RAD_S2 = min(ARM_JOINT_ACCEL_LIMITS_RAD_S2)
_ARM_FIELDS = ("sh0", "sh1", "el0", "el1", "wr0", "wr1")


def _timestamp(t: float) -> Any:
    from google.protobuf import timestamp_pb2

    ts = timestamp_pb2.Timestamp()
    ts.seconds = math.floor(t)
    ts.nanos = round((t - math.floor(t)) * 1e9)
    if ts.nanos >= 1_000_000_000:
        ts.seconds, ts.nanos = ts.seconds + 1, ts.nanos - 1_000_000_000
    return ts


def _duration(t: float) -> Any:
    from google.protobuf import duration_pb2

    d = duration_pb2.Duration()
    d.FromNanoseconds(round(t * 1e9))
    return d


def arm_joint_move_command(
    trajectory: JointTrajectory,
    reference_time_s: float | None = None,
    max_velocity_rad_s: float = ARM_MAX_VELOCITY_RAD_S,
    max_acceleration_rad_s2: float = ARM_MAX_ACCELERATION_RAD_S2,
) -> Any:
    """The ``RobotCommand`` carrying ``trajectory`` as one ``ArmJointMoveCommand``.

    Every knot becomes a point with its positions and velocities (sh0 … wr1 in
    ``ARM_JOINT_NAMES`` order) and ``time_since_reference = t_k − t_0``; the trajectory
    carries ``maximum_velocity`` and ``maximum_acceleration``, which no joint exceeds on the
    robot.

    Args:
        trajectory: the Spot arm's setpoints (knots), at most ``MAX_ARM_TRAJECTORY_POINTS``.
        reference_time_s: when the first knot is due, local clock [s] (bosdyn-client converts
            it to robot time when sending); None: on arrival.
        max_velocity_rad_s: joint speed limit [rad/s].
        max_acceleration_rad_s2: joint acceleration limit [rad/s²].

    Raises:
        ValueError: wrong joints, or too many points.
    """
    from bosdyn.api import robot_command_pb2

    if tuple(trajectory.joint_names) != ARM_JOINT_NAMES:
        raise ValueError(f"trajectory joints {trajectory.joint_names} are not {ARM_JOINT_NAMES}")
    n = len(trajectory.times)
    if n > MAX_ARM_TRAJECTORY_POINTS:
        raise ValueError(f"{n} points; an ArmJointTrajectory takes {MAX_ARM_TRAJECTORY_POINTS}")
    command = robot_command_pb2.RobotCommand()
    traj = command.synchronized_command.arm_command.arm_joint_move_command.trajectory
    t0 = float(trajectory.times[0])
    for t, q, v in zip(trajectory.times, trajectory.positions, trajectory.velocities):
        point = traj.points.add()
        for name, qi, vi in zip(_ARM_FIELDS, q, v):
            getattr(point.position, name).value = float(qi)
            getattr(point.velocity, name).value = float(vi)
        point.time_since_reference.CopyFrom(_duration(float(t) - t0))
    if reference_time_s is not None:
        traj.reference_time.CopyFrom(_timestamp(reference_time_s))
    traj.maximum_velocity.value = float(max_velocity_rad_s)
    traj.maximum_acceleration.value = float(max_acceleration_rad_s2)
    return command


def split_trajectory(
    trajectory: JointTrajectory, max_points: int = MAX_ARM_TRAJECTORY_POINTS
) -> list[JointTrajectory]:
    """Chunks of at most ``max_points`` knots; each chunk starts with the previous one's last
    knot, so the arm passes through every knot once and the chunks join without a gap."""
    if max_points < 2:
        raise ValueError("max_points must be >= 2")
    n = len(trajectory.times)
    chunks = []
    start = 0
    while True:
        end = min(n, start + max_points)
        chunks.append(
            JointTrajectory(
                trajectory.joint_names,
                trajectory.times[start:end],
                trajectory.positions[start:end],
                trajectory.velocities[start:end],
            )
        )
        if end >= n:
            return chunks
        start = end - 1


def velocity_command(vx: float, vy: float, wz: float) -> Any:
    """Synchro ``SE2VelocityCommand`` in the body frame: forward, left [m/s], yaw [rad/s].

    The end time is set when sending (``robot_command(..., end_time_secs=...)``)."""
    from bosdyn.client.robot_command import RobotCommandBuilder

    return RobotCommandBuilder.synchro_velocity_command(v_x=vx, v_y=vy, v_rot=wz)


def stop_command() -> Any:
    """Full-body stop: the base halts, the arm holds."""
    from bosdyn.client.robot_command import RobotCommandBuilder

    return RobotCommandBuilder.stop_command()
