"""The robot backend interface: what the mission may ask of a robot, sim or hardware.

The mission talks to this protocol only and never asks which backend it has (Drake's hardware
station idea). ``locoharv.sim.backend.SimRobot`` implements it over the twin; the hardware drivers
implement it over the Spot SDK, the LX-16A bus and the RealSense.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from locoharv.robot.trajectory import JointTrajectory

__all__ = ["ExecutionReport", "Robot"]


@dataclass(frozen=True)
class ExecutionReport:
    """How a streamed motion went.

    Attributes:
        completed: every command was sent and the motion finished.
        commands: number of commands sent.
        duration_s: time the motion took [s].
        max_tracking_error_rad: largest |commanded − measured| joint error seen [rad].
        reason: why it stopped early, when it did.
    """

    completed: bool
    commands: int
    duration_s: float
    max_tracking_error_rad: float
    reason: str = ""


@runtime_checkable
class Robot(Protocol):
    """A LocoHarv-3, simulated or real."""

    def time(self) -> float:
        """The robot's clock [s]."""
        ...

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        """Measured joints of ``spot_arm``, ``left_arm`` or ``right_arm`` [rad]."""
        ...

    def end_effector_position(self, name: str) -> float:
        """Measured position of ``pincher``, ``cage`` (close fraction) or ``roll`` [rad]."""
        ...

    def follow(
        self, arm: str, trajectory: JointTrajectory, rate_hz: float = 10.0
    ) -> ExecutionReport:
        """Stream ``trajectory`` to ``arm`` at ``rate_hz`` and wait until it ends."""
        ...

    def follow_arms(
        self, trajectories: Mapping[str, JointTrajectory], rate_hz: float = 10.0
    ) -> dict[str, ExecutionReport]:
        """Stream several arms' trajectories at ``rate_hz``, all starting now, and wait until
        every one ends; the reports by arm."""
        ...

    def command_end_effector(self, name: str, value: float, duration_s: float) -> None:
        """Command ``pincher``/``cage`` (close fraction in [0, 1]) or ``roll`` [rad] and wait
        ``duration_s`` [s]; ``duration_s`` <= 0: send it and return (the servo moves on while
        the next commands run)."""
        ...

    def command_base(self, vx: float, vy: float, wz: float) -> None:
        """Body-frame base velocity: forward, left [m/s] and yaw rate [rad/s]."""
        ...

    def wait(self, duration_s: float) -> None:
        """Let ``duration_s`` [s] pass (the last base command keeps acting)."""
        ...

    def camera_frame(self) -> Any:
        """The latest wrist RGB-D frame (colour, depth in its own frame, both intrinsics,
        extrinsics)."""
        ...

    def lidar_scan(self) -> Any:
        """The latest LiDAR scan (points in the sensor frame, time)."""
        ...

    def body_pose(self) -> NDArray[np.float64]:
        """Pose of the base in the robot's odometry frame, 4×4 (not ground truth on hardware)."""
        ...

    def stop(self) -> None:
        """Stop everything now: base to zero velocity, every joint holds where it is."""
        ...
