"""The safety layer between the mission and any robot backend, sim or hardware.

``SafeRobot(robot)`` is itself a ``Robot``: the mission is handed one and never knows. Every
command passes through it before it reaches the backend:

- **Joint and velocity limits.** A trajectory becomes its ``rate_hz`` command stream here, and
  the backend receives that stream as its knots, so what it streams is exactly what was checked.
  Speeds are checked on the stream (knot velocities and the mean speed |Δq|/Δt between
  setpoints) against the arm's velocity limits; a stream that is too fast is slowed down as a
  whole (time-scaled by the worst ratio: the path is the one the planner validated, only later).
  Then every setpoint is clipped to the joint limits; clipping is a projection onto a box, so it
  never makes a step longer and the speed bound still holds. End-effector values are clipped to
  their ranges. Limits come from the robot constants (``SafetyLimits.from_robot``).
- **Watchdog.** While something moves on this layer's command (a base velocity, or a motion that
  is being executed), commands must keep arriving: a blocking command covers its own duration
  (a follow its trajectory plus ``settle_s`` for the backend to settle), a base velocity covers
  ``watchdog_s`` after the latest command. When that window passes by more than ``watchdog_s``
  (300 ms) a background thread calls ``robot.stop()``. The clock is the robot's own (sim time in
  the twin, wall time on hardware), or any callable, so tests drive it by hand.
- **E-Stop.** ``estop()`` works from every state and from any thread: it E-Stops the robot
  (even in dry run: stopping is never the unsafe choice) and latches; every motion command then
  raises ``EStopError`` until ``release()``. Reads stay available. A backend with its own
  E-Stop (:class:`SupportsEStop`: the hardware's cuts Spot's motors through its E-Stop
  endpoint) gets ``estop()``, and ``release_estop()`` on release; any other gets ``stop()``.
- **Dry run.** ``dry_run=True`` sends no command at all: each command is written to ``log`` as
  one JSON line, exactly as it would have left (the clipped, time-scaled stream), and the layer
  answers reads with the commanded state and advances its clock by the commands' durations.

Backends must accept ``stop()`` from another thread and end a running ``follow`` on it.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import IO, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from locoharv.errors import LocoHarvError, UnknownNameError
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc
from locoharv.robot.interface import ExecutionReport, Robot
from locoharv.robot.trajectory import JointTrajectory

__all__ = [
    "ArmLimits",
    "EStopError",
    "SafeRobot",
    "SafetyLimits",
    "SupportsEStop",
    "enforce_limits",
]

logger = logging.getLogger(__name__)

# Commands must keep arriving this often while something moves [s] (issue 7: 300 ms).
WATCHDOG_S = 0.3
# Time a backend may take after the last setpoint of a follow to settle (SimRobot settles for
# up to 0.6 s) before the watchdog counts it as silent [s].
SETTLE_ALLOWANCE_S = 1.0
# How often the watchdog thread looks at the clock [s] (wall time).
_POLL_S = 0.02
# Position slack before a setpoint counts as clipped (float noise at a limit) [rad].
_CLIP_TOL_RAD = 1e-9


@runtime_checkable
class SupportsEStop(Protocol):
    """A backend with an E-Stop of its own, beyond ``Robot.stop`` (the hardware: Spot's
    E-Stop endpoint cuts its motors)."""

    def estop(self) -> None:
        """E-Stop now (motor power off); holds until ``release_estop``."""
        ...

    def release_estop(self) -> None:
        """Release the E-Stop (the motors stay off until powered on again)."""
        ...


class EStopError(LocoHarvError):
    """The E-Stop is latched: motion commands are refused until ``SafeRobot.release()``."""

    def __init__(self, command: str, reason: str) -> None:
        self.command = command
        self.reason = reason
        super().__init__(f"{command} refused: E-Stop latched ({reason}); call release() first")


@dataclass(frozen=True)
class ArmLimits:
    """One arm's limits.

    Attributes:
        joint_names: joints from the base outwards.
        lower: lower joint limits [rad].
        upper: upper joint limits [rad].
        velocity: joint speed limits [rad/s].
    """

    joint_names: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]


def _default_end_effectors() -> dict[str, tuple[float, float]]:
    return {"pincher": (0.0, 1.0), "cage": (0.0, 1.0), "roll": dac.CAGE_ROLL_RANGE_RAD}


@dataclass(frozen=True)
class SafetyLimits:
    """Limits enforced by the safety layer.

    Attributes:
        arms: limits by arm name.
        end_effectors: allowed command range by end effector (close fraction for ``pincher``
            and ``cage`` [1], angle for ``roll`` [rad]).
    """

    arms: Mapping[str, ArmLimits]
    end_effectors: Mapping[str, tuple[float, float]] = field(default_factory=_default_end_effectors)

    @classmethod
    def from_robot(cls) -> SafetyLimits:
        """The robot constants' limits: the Spot arm's URDF limits and 10 rad/s, the small
        arms' design limits and the LX-16A's no-load speed."""
        spot = ArmLimits(
            sc.ARM_JOINT_NAMES,
            tuple(j.lower for j in sc.ARM_JOINTS),
            tuple(j.upper for j in sc.ARM_JOINTS),
            tuple(j.velocity for j in sc.ARM_JOINTS),
        )
        small = {
            a.name: ArmLimits(a.joint_names, a.lower, a.upper, (dac.SERVO.max_speed,) * a.dof)
            for a in (dac.LEFT_ARM, dac.RIGHT_ARM)
        }
        return cls(arms={"spot_arm": spot, **small})

    def arm(self, name: str) -> ArmLimits:
        """Limits of arm ``name``."""
        if name not in self.arms:
            raise UnknownNameError("arm", name, tuple(self.arms))
        return self.arms[name]


def enforce_limits(
    limits: ArmLimits, trajectory: JointTrajectory, rate_hz: float
) -> tuple[JointTrajectory, float, int]:
    """The ``rate_hz`` command stream of ``trajectory`` within ``limits``.

    Returns:
        The stream (knots at the setpoints), the time scale applied (1 when the speeds were
        within the limits) and the number of clipped setpoint values.

    Raises:
        ValueError: the trajectory's joints are not the arm's.
    """
    if tuple(trajectory.joint_names) != limits.joint_names:
        raise ValueError(f"trajectory joints {trajectory.joint_names} are not {limits.joint_names}")
    vmax = np.asarray(limits.velocity)
    lower, upper = np.asarray(limits.lower), np.asarray(limits.upper)
    t0 = float(trajectory.times[0])
    scale = 1.0
    traj = trajectory
    for _ in range(8):  # converges in one or two rounds; each only slows down
        stream = traj.sample(rate_hz)
        speed = np.abs(stream.velocities)
        if len(stream.times) > 1:
            steps = np.abs(np.diff(stream.positions, axis=0)) / np.diff(stream.times)[:, None]
            speed = np.vstack([speed, steps])
        ratio = float(np.max(speed / vmax))
        if ratio <= 1.0 + 1e-9:
            break
        scale *= ratio * 1.001
        traj = JointTrajectory(
            trajectory.joint_names,
            t0 + (trajectory.times - t0) * scale,
            trajectory.positions,
            trajectory.velocities / scale,
        )
    positions = np.clip(stream.positions, lower, upper)
    clipped_mask = np.abs(positions - stream.positions) > _CLIP_TOL_RAD
    velocities = np.clip(np.where(clipped_mask, 0.0, stream.velocities), -vmax, vmax)
    out = JointTrajectory(stream.joint_names, stream.times, positions, velocities)
    return out, scale, int(np.count_nonzero(clipped_mask))


class SafeRobot:
    """A ``Robot`` that enforces limits, a command watchdog, an E-Stop and an optional dry run.

    Args:
        robot: the backend (``SimRobot`` or the hardware robot).
        limits: limits to enforce (``SafetyLimits.from_robot()`` by default).
        watchdog_s: longest silence while something moves [s].
        dry_run: log the commands instead of sending them.
        log: text stream for the JSON-lines command log (every command, sent or not); with
            None the lines go to the module logger at INFO in dry run, nowhere otherwise.
        clock: time source of the watchdog [s] (the robot's clock by default).
        settle_s: time a follow may take after its last setpoint [s].
        watchdog_thread: start the background thread (tests call ``poll_watchdog`` instead).
    """

    def __init__(
        self,
        robot: Robot,
        limits: SafetyLimits | None = None,
        watchdog_s: float = WATCHDOG_S,
        dry_run: bool = False,
        log: IO[str] | None = None,
        *,
        clock: Callable[[], float] | None = None,
        settle_s: float = SETTLE_ALLOWANCE_S,
        watchdog_thread: bool = True,
    ) -> None:
        if not watchdog_s > 0:
            raise ValueError(f"watchdog_s must be positive [s], got {watchdog_s}")
        self.robot = robot
        self.limits = limits if limits is not None else SafetyLimits.from_robot()
        self.watchdog_s = watchdog_s
        self.dry_run = dry_run
        self.settle_s = settle_s
        self._log = log
        self._clock = clock if clock is not None else self.time
        self._lock = threading.RLock()
        self._estop_reason: str | None = None
        # Watchdog state: something moves on our command; until when it is covered [s].
        self._base_moving = False
        self._busy = 0
        self._covered_until = -math.inf
        self.watchdog_trips = 0
        # Dry run: commanded state and elapsed command time [s].
        self._dry_elapsed = 0.0
        self._dry_joints: dict[str, NDArray[np.float64]] = {}
        self._dry_end_effectors: dict[str, float] = {}
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        if watchdog_thread:
            self._thread = threading.Thread(
                target=self._watch, name="locoharv-watchdog", daemon=True
            )
            self._thread.start()

    def close(self) -> None:
        """Stop the watchdog thread."""
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    def __enter__(self) -> SafeRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ E-Stop
    @property
    def estopped(self) -> bool:
        """The E-Stop is latched."""
        return self._estop_reason is not None

    def estop(self, reason: str = "operator") -> None:
        """Stop now and latch: motion commands raise ``EStopError`` until ``release``.

        Safe from any state and any thread; the stop reaches the robot even in dry run.
        """
        with self._lock:
            self._estop_reason = reason
            self._base_moving = False
        self._record({"command": "estop", "reason": reason}, sent=True)
        if isinstance(self.robot, SupportsEStop):
            self.robot.estop()
        else:
            self.robot.stop()
        logger.warning("E-Stop: %s", reason)

    def release(self) -> None:
        """Unlatch the E-Stop (nothing moves until the next command; a backend with its own
        E-Stop releases it, and its motors stay off until powered on)."""
        with self._lock:
            self._estop_reason = None
            self._covered_until = -math.inf
        robot = self.robot
        if isinstance(robot, SupportsEStop):
            self._record({"command": "release"}, sent=True)
            robot.release_estop()
        else:
            self._record({"command": "release"}, sent=False)

    def _check_estop(self, command: str) -> None:
        reason = self._estop_reason
        if reason is not None:
            raise EStopError(command, reason)

    # ------------------------------------------------------------------ watchdog
    def poll_watchdog(self) -> bool:
        """Trip the watchdog if commands stopped arriving; returns True when it tripped.

        Something moves (a base velocity, or a blocking command in progress) and the clock is
        more than ``watchdog_s`` past the time the latest command covered: stop the robot.
        """
        with self._lock:
            armed = self._base_moving or self._busy > 0
            now = self._clock()
            if not armed or now <= self._covered_until + self.watchdog_s:
                return False
            self._base_moving = False
            self._busy = 0
            self._covered_until = -math.inf
            self.watchdog_trips += 1
        logger.warning(
            "watchdog: no command for more than %.0f ms; stopping", self.watchdog_s * 1e3
        )
        self._record({"command": "stop", "reason": "watchdog"}, sent=not self.dry_run)
        if not self.dry_run:
            self.robot.stop()
        return True

    def _watch(self) -> None:
        while not self._closed.wait(_POLL_S):
            try:
                self.poll_watchdog()
            except Exception:  # the watchdog must outlive a failing clock read
                logger.exception("watchdog poll failed")

    def _begin(self, duration_s: float) -> None:
        with self._lock:
            self._busy += 1
            self._covered_until = self._clock() + max(0.0, duration_s)

    def _end(self) -> None:
        with self._lock:
            self._busy = max(0, self._busy - 1)
            self._covered_until = self._clock()

    # ------------------------------------------------------------------ log
    def _record(self, entry: dict[str, Any], sent: bool) -> None:
        line = json.dumps({"t": round(self._safe_time(), 6), **entry, "sent": sent})
        if self._log is not None:
            with self._lock:
                self._log.write(line + "\n")
                self._log.flush()
        elif self.dry_run:
            logger.info("%s", line)

    def _safe_time(self) -> float:
        try:
            return float(self._clock())
        except Exception:  # logging must never be what fails
            return math.nan

    # ------------------------------------------------------------------ Robot: reads
    def time(self) -> float:
        """The robot's clock [s] (plus the commands' durations in dry run)."""
        return self.robot.time() + self._dry_elapsed

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        """Measured joints [rad] (in dry run: the last commanded, once commanded)."""
        if self.dry_run and arm in self._dry_joints:
            return self._dry_joints[arm].copy()
        return self.robot.joint_positions(arm)

    def end_effector_position(self, name: str) -> float:
        """Measured end-effector position (in dry run: the last commanded, once commanded)."""
        if self.dry_run and name in self._dry_end_effectors:
            return self._dry_end_effectors[name]
        return self.robot.end_effector_position(name)

    def camera_frame(self) -> Any:
        """The backend's latest wrist RGB-D frame."""
        return self.robot.camera_frame()

    def lidar_scan(self) -> Any:
        """The backend's latest LiDAR scan."""
        return self.robot.lidar_scan()

    def body_pose(self) -> NDArray[np.float64]:
        """The backend's base pose, 4×4."""
        return self.robot.body_pose()

    # ------------------------------------------------------------------ Robot: commands
    def _checked(self, arm: str, trajectory: JointTrajectory, rate_hz: float) -> JointTrajectory:
        """``trajectory`` within ``arm``'s limits, as it will be streamed; recorded."""
        stream, scale, clipped = enforce_limits(self.limits.arm(arm), trajectory, rate_hz)
        if scale > 1.0:
            logger.warning("%s: stream too fast, slowed down %.3fx", arm, scale)
        if clipped:
            logger.warning("%s: %d setpoint values clipped to the joint limits", arm, clipped)
        self._record(
            {
                "command": "follow",
                "arm": arm,
                "rate_hz": rate_hz,
                "joint_names": list(stream.joint_names),
                "times": stream.times.tolist(),
                "positions": stream.positions.tolist(),
                "time_scale": scale,
                "clipped": clipped,
            },
            sent=not self.dry_run,
        )
        return stream

    def follow(
        self, arm: str, trajectory: JointTrajectory, rate_hz: float = 10.0
    ) -> ExecutionReport:
        """Check ``trajectory`` against ``arm``'s limits and stream it (or log it in dry run).

        Raises:
            EStopError: the E-Stop is latched.
            UnknownNameError: ``arm`` has no limits.
        """
        self._check_estop("follow")
        stream = self._checked(arm, trajectory, rate_hz)
        if self.dry_run:
            self._dry_elapsed += stream.duration
            self._dry_joints[arm] = stream.positions[-1].copy()
            return ExecutionReport(True, len(stream.times), stream.duration, 0.0, "dry run")
        self._begin(stream.duration + self.settle_s)
        try:
            return self.robot.follow(arm, stream, rate_hz)
        finally:
            self._end()

    def follow_arms(
        self, trajectories: Mapping[str, JointTrajectory], rate_hz: float = 10.0
    ) -> dict[str, ExecutionReport]:
        """:meth:`follow` for several arms at once: each checked against its limits, all
        streamed together (or logged in dry run).

        Raises:
            EStopError: the E-Stop is latched.
            UnknownNameError: an arm has no limits.
        """
        self._check_estop("follow_arms")
        streams = {arm: self._checked(arm, t, rate_hz) for arm, t in trajectories.items()}
        duration = max(s.duration for s in streams.values())
        if self.dry_run:
            self._dry_elapsed += duration
            for arm, stream in streams.items():
                self._dry_joints[arm] = stream.positions[-1].copy()
            return {
                arm: ExecutionReport(True, len(s.times), s.duration, 0.0, "dry run")
                for arm, s in streams.items()
            }
        self._begin(duration + self.settle_s)
        try:
            return self.robot.follow_arms(streams, rate_hz)
        finally:
            self._end()

    def command_end_effector(self, name: str, value: float, duration_s: float) -> None:
        """Command an end effector, its value clipped to its range.

        Raises:
            EStopError: the E-Stop is latched.
        """
        self._check_estop("command_end_effector")
        if name not in self.limits.end_effectors:
            raise UnknownNameError("end effector", name, tuple(self.limits.end_effectors))
        lo, hi = self.limits.end_effectors[name]
        clipped = min(max(float(value), lo), hi)
        if clipped != value:
            logger.warning("%s: %.4f clipped to [%.4f, %.4f]", name, value, lo, hi)
        entry = {
            "command": "end_effector",
            "name": name,
            "value": clipped,
            "duration_s": duration_s,
        }
        self._record(entry, sent=not self.dry_run)
        if self.dry_run:
            self._dry_elapsed += max(0.0, duration_s)
            self._dry_end_effectors[name] = clipped
            return
        self._begin(duration_s)
        try:
            self.robot.command_end_effector(name, clipped, duration_s)
        finally:
            self._end()

    def command_base(self, vx: float, vy: float, wz: float) -> None:
        """Command a base velocity; it must be renewed within ``watchdog_s`` while non-zero.

        Raises:
            EStopError: the E-Stop is latched.
        """
        self._check_estop("command_base")
        moving = any(v != 0.0 for v in (vx, vy, wz))
        self._record({"command": "base", "vx": vx, "vy": vy, "wz": wz}, sent=not self.dry_run)
        with self._lock:
            self._base_moving = moving and not self.dry_run
            self._covered_until = self._clock()
        if not self.dry_run:
            self.robot.command_base(vx, vy, wz)

    def wait(self, duration_s: float) -> None:
        """Let ``duration_s`` [s] pass; a moving base stays covered by the watchdog meanwhile."""
        self._record({"command": "wait", "duration_s": duration_s}, sent=not self.dry_run)
        if self.dry_run:
            self._dry_elapsed += max(0.0, duration_s)
            return
        self._begin(duration_s)
        try:
            self.robot.wait(duration_s)
        finally:
            self._end()

    def stop(self) -> None:
        """Stop everything now (never refused)."""
        with self._lock:
            self._base_moving = False
        self._record({"command": "stop"}, sent=not self.dry_run)
        if not self.dry_run:
            self.robot.stop()
