"""Spot over the Boston Dynamics SDK (``bosdyn-client``, the ``spot`` extra).

:class:`SpotDriver` holds one session with the robot:

1. **connect**: an SDK robot object for ``hostname:port`` trusting ``ca_cert`` (Boston Dynamics'
   root by default; the emulator's own CA for ``locoharv emulate``), authentication, time sync
   (commands carry robot-clock timestamps), then, unless read-only:

   - the body lease, *acquired* (``LeaseClient.acquire``: refused while another client such as
     the tablet holds it; ``take_lease`` takes it by force) and kept alive by a thread;
   - an E-Stop endpoint that *joins* the robot's active E-Stop configuration as one more
     endpoint (``EstopClient.get_config``, then ``register`` against its ``unique_id`` in its
     ``PDB_rooted`` role), so the tablet's E-Stop keeps working; ``replace_estop_config``
     replaces the configuration instead, and is refused while the motors are on (replacing it
     forgets every endpoint and cuts the motors). A thread checks in; when the check-ins stop
     for ``estop_timeout_s`` the robot settles and cuts its motors by itself;
   - motor power and a stand;
2. **commands**: the arm's 10 Hz stream as ``ArmJointMoveCommand`` trajectories
   (:func:`arm_joint_move_command`: every setpoint with its velocity and its time since a
   common reference time, the arm's velocity and acceleration limits), split into chunks of at
   most ``MAX_ARM_TRAJECTORY_POINTS`` (10, the SDK's limit); base velocity as a synchro
   ``SE2VelocityCommand`` with a short end time (Spot stops by itself when it is not renewed);
   a full-body stop; :meth:`SpotDriver.estop`, an E-Stop through the endpoint
   (``SETTLE_THEN_CUT`` or ``CUT``: motor power off, latched until :meth:`release_estop`);
3. **feedback**: robot state (arm joints, the body in odom), command feedback, and the hand
   camera's colour and depth (``ImageClient``);
4. **close** (also on Ctrl-C inside a ``with`` block or a follow): stop, sit and power off
   safely (``Robot.power_off(cut_immediately=False)``: a ``SafePowerOffCommand``), then return
   the lease and deregister the endpoint (with the RPC timeout).

Every RPC has a timeout; a lost connection raises :class:`SpotConnectionError` and marks the
session disconnected. :meth:`SpotDriver.stop` never raises: when the robot cannot be reached,
the E-Stop endpoint's timeout stops it. :meth:`SpotDriver.reconnect` opens a fresh session
(new channels, authentication, lease and E-Stop registration). docs/hardware.md, "Spot
safety", gives the SDK references.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from locoharv.drivers.spot_commands import (
    MAX_ARM_TRAJECTORY_POINTS,
    arm_joint_move_command,
    split_trajectory,
    stop_command,
    velocity_command,
)
from locoharv.drivers.spot_config import (
    ESTOP_LEVELS,
    SpotCommandError,
    SpotConfig,
    SpotConnectionError,
)
from locoharv.drivers.spot_safety import EstopSession, open_lease, safe_power_off
from locoharv.errors import ConfigError, LocoHarvError, MissingExtraError
from locoharv.robot.interface import ExecutionReport
from locoharv.robot.trajectory import JointTrajectory

__all__ = [
    "ESTOP_LEVELS",
    "MAX_ARM_TRAJECTORY_POINTS",
    "HandImages",
    "SpotCommandError",
    "SpotConfig",
    "SpotConnectionError",
    "SpotDriver",
    "arm_joint_move_command",
    "split_trajectory",
    "stop_command",
    "velocity_command",
]

log = logging.getLogger(__name__)

# The first setpoint of a follow is due this long after sending [s]: one loopback/WiFi round
# trip plus the robot's command processing, so the first knot is never in the past.
COMMAND_LEAD_S = 0.15
# A chunk is sent this long before the previous one ends [s].
CHUNK_OVERLAP_S = 0.3
# A base velocity command lasts this long unless renewed [s]; the robot then stops by itself.
VELOCITY_COMMAND_S = 0.6
# How often a follow polls feedback and robot state [s].
FEEDBACK_PERIOD_S = 0.05
# A follow waits this long after its last setpoint for the arm to report completion [s].
SETTLE_TIMEOUT_S = 2.0
# How long a power on may take [s].
POWER_ON_TIMEOUT_S = 20.0
# How long a stand may take [s].
STAND_TIMEOUT_S = 10.0
# Spot's joint names in the robot state, in ARM_JOINT_NAMES order.
SPOT_ARM_STATE_NAMES = ("arm0.sh0", "arm0.sh1", "arm0.el0", "arm0.el1", "arm0.wr0", "arm0.wr1")


def _bosdyn() -> Any:
    try:
        import bosdyn.client
    except ImportError as exc:
        raise MissingExtraError("bosdyn-client", "spot") from exc
    return bosdyn.client


@dataclass(frozen=True, eq=False)
class HandImages:
    """One hand-camera capture.

    Attributes:
        rgb: colour image, (H, W, 3) uint8.
        depth: depth in the colour camera's frame, (H, W) float32 [m]; 0 = no data.
        fx, fy, cx, cy: pinhole intrinsics of the colour camera [px] (the depth shares them).
        X_body_sensor: pose of the camera's optical frame in the body frame, (4, 4) [m].
        X_odom_body: pose of the body in odom at the capture, (4, 4) [m].
        time: local time of the capture [s].
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    fx: float
    fy: float
    cx: float
    cy: float
    X_body_sensor: NDArray[np.float64]
    X_odom_body: NDArray[np.float64]
    time: float


def _matrix(pose: Any) -> NDArray[np.float64]:
    return np.asarray(pose.to_matrix(), dtype=float)


# ------------------------------------------------------------------------------------ driver


class SpotDriver:
    """One session with Spot (module docstring).

    Args:
        config: how to reach the robot.
        read_only: no lease, E-Stop, power or stand: state and images only (dry run).
    """

    def __init__(self, config: SpotConfig, read_only: bool = False) -> None:
        self.config = config
        self.read_only = read_only
        self.connected = False
        self._robot: Any = None
        self._command: Any = None
        self._state: Any = None
        self._image: Any = None
        self._lease_keepalive: Any = None
        self._estop: EstopSession | None = None
        self._lock = threading.RLock()
        self.last_command_id: int | None = None

    # ------------------------------------------------------------------ session
    def connect(self) -> SpotDriver:
        """Open the session (module docstring, step 1).

        Raises:
            SpotConnectionError: the robot does not answer.
            SpotCommandError: login, lease, E-Stop or power was refused (``kind`` says which).
        """
        client = _bosdyn()
        from bosdyn.client.image import ImageClient
        from bosdyn.client.robot_command import RobotCommandClient, blocking_stand
        from bosdyn.client.robot_state import RobotStateClient

        c = self.config
        password = c.resolve_password()
        powered = False  # this connect powered the motors on: a failure sits and powers off
        try:
            sdk = client.create_standard_sdk(c.client_name)
            if c.ca_cert is not None:
                if not Path(c.ca_cert).is_file():
                    raise ConfigError(
                        f"spot.ca_cert: {c.ca_cert} not found (is `locoharv emulate` running?)"
                    )
                sdk.load_robot_cert(c.ca_cert)
            robot = sdk.create_robot(c.hostname)
            robot.update_secure_channel_port(c.port)
            robot.authenticate(c.username, password, timeout=c.rpc_timeout_s)
            robot.time_sync.wait_for_sync(timeout_sec=max(3.0, c.rpc_timeout_s))
            self._robot = robot
            self._state = robot.ensure_client(RobotStateClient.default_service_name)
            self._command = robot.ensure_client(RobotCommandClient.default_service_name)
            self._image = robot.ensure_client(ImageClient.default_service_name)
            if not self.read_only:
                self._lease_keepalive = open_lease(robot, c)
                self._estop = EstopSession.open(robot, c)
                if c.power_on:
                    powered = True
                    robot.power_on(timeout_sec=POWER_ON_TIMEOUT_S, timeout=c.rpc_timeout_s)
                if c.stand:
                    blocking_stand(self._command, timeout_sec=STAND_TIMEOUT_S)
        except BaseException as exc:
            # Ctrl-C or a failure after powering on: sit and power off before letting go.
            if powered:
                self._safe_power_off()
            self._teardown()
            if isinstance(exc, (KeyboardInterrupt, LocoHarvError)) or not isinstance(
                exc, Exception
            ):
                raise
            where = f"Spot at {c.hostname}:{c.port}"
            if isinstance(exc, client.exceptions.RpcError):
                raise SpotConnectionError(f"{where} did not answer: {exc}") from exc
            if isinstance(exc, (client.exceptions.Error, client.exceptions.ResponseError)):
                raise SpotCommandError(f"{where}: {exc}") from exc
            raise SpotConnectionError(f"{where}: {exc}") from exc
        self.connected = True
        log.info(
            "Spot session open at %s:%d (%s)",
            c.hostname, c.port, "read-only" if self.read_only else "lease, E-Stop, powered",
        )  # fmt: skip
        return self

    def _safe_power_off(self) -> bool:
        """Sit and power off (:func:`~locoharv.drivers.spot_safety.safe_power_off`)."""
        if self.read_only or self._robot is None:
            return False
        return safe_power_off(self._robot, self.config)

    def _teardown(self) -> None:
        """Stop the E-Stop check-ins and deregister, return the lease and drop the channels,
        without raising."""
        if self._estop is not None:
            self._estop.close()
        if self._lease_keepalive is not None:
            try:
                self._lease_keepalive.shutdown()
            except Exception:  # teardown of a dead session must not fail
                log.debug("lease keep-alive shutdown failed", exc_info=True)
        if self._robot is not None:
            try:
                self._robot.time_sync.stop()
            except Exception:
                log.debug("time sync stop failed", exc_info=True)
            try:
                self._robot.shutdown()
            except Exception:
                log.debug("robot shutdown failed", exc_info=True)
        self._estop = self._lease_keepalive = None
        self._robot = self._command = self._state = self._image = None
        self.connected = False

    def close(self) -> None:
        """Stop, sit and power off safely, return the lease, deregister the E-Stop endpoint,
        close the channels. Never raises."""
        if self.connected and not self.read_only:
            self.stop()
            self._safe_power_off()
        self._teardown()

    def reconnect(self) -> SpotDriver:
        """A fresh session (after the connection was lost or the robot rebooted)."""
        with self._lock:
            self._teardown()
            return self.connect()

    def __enter__(self) -> SpotDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _rpc(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        """Call ``fn`` and turn SDK errors into ours; a lost connection ends the session."""
        if not self.connected:
            raise SpotConnectionError(f"{what}: no session with Spot (call reconnect())")
        client = _bosdyn()
        kwargs.setdefault("timeout", self.config.rpc_timeout_s)
        try:
            return fn(*args, **kwargs)
        except client.exceptions.RpcError as exc:
            self.connected = False
            raise SpotConnectionError(f"{what}: connection to Spot lost ({exc})") from exc
        except (client.exceptions.Error, client.exceptions.ResponseError) as exc:
            raise SpotCommandError(f"{what}: Spot refused: {exc}") from exc

    # ------------------------------------------------------------------ feedback
    def robot_state(self) -> Any:
        """The latest ``bosdyn.api.RobotState``."""
        return self._rpc("robot state", self._state.get_robot_state)

    def arm_joint_positions(self, state: Any = None) -> NDArray[np.float64]:
        """The arm's measured joints in ``ARM_JOINT_NAMES`` order [rad]."""
        state = state if state is not None else self.robot_state()
        by_name = {j.name: j.position.value for j in state.kinematic_state.joint_states}
        try:
            return np.array([by_name[n] for n in SPOT_ARM_STATE_NAMES])
        except KeyError as exc:
            raise SpotCommandError(f"robot state has no arm joint {exc} (no arm?)") from exc

    def body_pose(self, state: Any = None) -> NDArray[np.float64]:
        """The body in odom, (4, 4) [m] (Spot's leg odometry)."""
        from bosdyn.client.frame_helpers import BODY_FRAME_NAME, ODOM_FRAME_NAME, get_a_tform_b

        state = state if state is not None else self.robot_state()
        snapshot = state.kinematic_state.transforms_snapshot
        return _matrix(get_a_tform_b(snapshot, ODOM_FRAME_NAME, BODY_FRAME_NAME))

    def motors_on(self, state: Any = None) -> bool:
        """Motor power is on."""
        from bosdyn.api import robot_state_pb2

        state = state if state is not None else self.robot_state()
        on = robot_state_pb2.PowerState.MOTOR_POWER_STATE_ON
        return bool(state.power_state.motor_power_state == on)

    def hand_images(self) -> HandImages:
        """Colour and depth (in the colour frame) from the hand camera."""
        from bosdyn.api import image_pb2
        from bosdyn.client.frame_helpers import BODY_FRAME_NAME, ODOM_FRAME_NAME, get_a_tform_b

        c = self.config
        responses = self._rpc(
            "hand images",
            self._image.get_image_from_sources,
            [c.hand_color_source, c.hand_depth_source],
        )
        by_source = {r.source.name: r for r in responses}
        missing = [s for s in (c.hand_color_source, c.hand_depth_source) if s not in by_source]
        if missing:
            raise SpotCommandError(f"no image from {missing}; got {sorted(by_source)}")
        color, depth = by_source[c.hand_color_source], by_source[c.hand_depth_source]
        rgb = _decode_color(color.shot.image)
        d = depth.shot.image
        if d.pixel_format != image_pb2.Image.PIXEL_FORMAT_DEPTH_U16:
            raise SpotCommandError(f"{c.hand_depth_source}: not DEPTH_U16")
        raw = np.frombuffer(d.data, dtype="<u2").reshape(d.rows, d.cols)
        scale = depth.source.depth_scale or 1000.0
        k = color.source.pinhole.intrinsics
        snapshot = color.shot.transforms_snapshot
        return HandImages(
            rgb=rgb,
            depth=(raw.astype(np.float32) / np.float32(scale)),
            fx=k.focal_length.x,
            fy=k.focal_length.y,
            cx=k.principal_point.x,
            cy=k.principal_point.y,
            X_body_sensor=_matrix(
                get_a_tform_b(snapshot, BODY_FRAME_NAME, color.shot.frame_name_image_sensor)
            ),
            X_odom_body=_matrix(get_a_tform_b(snapshot, ODOM_FRAME_NAME, BODY_FRAME_NAME)),
            time=time.time(),
        )

    # ------------------------------------------------------------------ commands
    def _send(self, what: str, command: Any, end_time_secs: float | None = None) -> int:
        if self.read_only:
            raise SpotCommandError(f"{what}: the session is read-only (dry run)", "read_only")
        command_id = int(
            self._rpc(what, self._command.robot_command, command, end_time_secs=end_time_secs)
        )
        self.last_command_id = command_id
        return command_id

    def command_velocity(self, vx: float, vy: float, wz: float) -> None:
        """Body-frame base velocity [m/s, m/s, rad/s] for ``VELOCITY_COMMAND_S``."""
        self._send("base velocity", velocity_command(vx, vy, wz), time.time() + VELOCITY_COMMAND_S)

    def stop(self) -> bool:
        """Full-body stop; never raises. Returns False when the robot could not be told (its
        E-Stop endpoint then times out and cuts the motors)."""
        if self.read_only or self._command is None:
            return False
        try:
            self._command.robot_command(stop_command(), timeout=self.config.rpc_timeout_s)
            return True
        except Exception as exc:  # stopping must never be what fails
            self.connected = False
            log.error(
                "Spot stop not delivered (%s); its E-Stop endpoint cuts the motors within %.1f s",
                exc, self.config.estop_timeout_s,
            )  # fmt: skip
            return False

    def estop(self) -> bool:
        """E-Stop: assert ``estop_level`` through this session's endpoint; never raises.

        ``settle_then_cut`` makes the robot sit and then cut motor power, ``cut`` cuts it at
        once (:meth:`EstopSession.estop`). The check-in thread keeps asserting the level, so it
        holds until :meth:`release_estop`; motion commands are refused while the motors are
        off.

        Returns:
            False when it could not be sent (read-only, no session, the robot unreachable:
            the endpoint's timeout then settles and cuts the robot).
        """
        estop = self._estop
        if self.read_only or estop is None:
            return False
        try:
            estop.estop()
            log.warning("Spot E-Stop (%s) asserted", self.config.estop_level)
            return True
        except Exception as exc:  # an E-Stop must never be what fails
            log.error(
                "Spot E-Stop not delivered (%s); its endpoint times out within %.1f s",
                exc, self.config.estop_timeout_s,
            )  # fmt: skip
            return False

    def release_estop(self) -> None:
        """Check in at NONE again: the motors may be powered on (they stay off until then)."""
        estop = self._estop
        if estop is not None:
            self._rpc("E-Stop release", lambda timeout: estop.release())

    def power_on_and_stand(self) -> None:
        """Power the motors on and stand (after an E-Stop was released)."""
        from bosdyn.client.robot_command import blocking_stand

        self._rpc(
            "power on",
            lambda timeout: self._robot.power_on(timeout_sec=POWER_ON_TIMEOUT_S, timeout=timeout),
        )
        self._rpc(
            "stand",
            lambda timeout: blocking_stand(self._command, timeout_sec=STAND_TIMEOUT_S),
        )

    def follow_arm(
        self, trajectory: JointTrajectory, stop: threading.Event | None = None
    ) -> ExecutionReport:
        """Send ``trajectory`` (its knots are the setpoints) and wait until the arm is there.

        The knots go out as ``ArmJointMoveCommand`` chunks on one reference time; while the arm
        moves, the measured joints are compared with the knots' interpolation (tracking
        error). ``stop`` set from another thread ends the follow with a full-body stop.

        Returns:
            The report; a lost connection or a refused command ends it with ``completed``
            False and the reason (the robot's E-Stop timeout stops a robot we cannot reach).
        """
        stop = stop if stop is not None else threading.Event()
        chunks = split_trajectory(trajectory)
        t0 = float(trajectory.times[0])
        start = time.time() + COMMAND_LEAD_S
        end = start + float(trajectory.times[-1]) - t0
        worst = 0.0
        sent = 0
        wall0 = time.monotonic()

        def report(completed: bool, reason: str = "") -> ExecutionReport:
            return ExecutionReport(completed, sent, time.monotonic() - wall0, worst, reason)

        try:
            command_id = None
            for i, chunk in enumerate(chunks):
                chunk_start = start + float(chunk.times[0]) - t0
                while i > 0 and time.time() < chunk_start - CHUNK_OVERLAP_S:
                    if stop.wait(FEEDBACK_PERIOD_S):
                        self.stop()
                        return report(False, "stopped")
                    worst = max(worst, self._tracking_error(trajectory, start, t0))
                command_id = self._send(
                    "arm trajectory", arm_joint_move_command(chunk, chunk_start)
                )
                sent += len(chunk.times) - (1 if i else 0)
            deadline = end + SETTLE_TIMEOUT_S
            while True:
                if stop.wait(FEEDBACK_PERIOD_S):
                    self.stop()
                    return report(False, "stopped")
                now = time.time()
                if now <= end:
                    worst = max(worst, self._tracking_error(trajectory, start, t0))
                    continue
                if self._arm_done(command_id):
                    return report(True)
                if now > deadline:
                    return report(False, "the arm did not report completion")
        except SpotConnectionError as exc:
            self.stop()
            return report(False, str(exc))
        except SpotCommandError as exc:
            return report(False, str(exc))
        except KeyboardInterrupt:
            self.stop()  # Ctrl-C: the arm must not finish the trajectory on its own
            raise

    def _tracking_error(self, trajectory: JointTrajectory, start: float, t0: float) -> float:
        q = self.arm_joint_positions()
        t = min(max(time.time() - start + t0, t0), float(trajectory.times[-1]))
        expected = np.array(
            [np.interp(t, trajectory.times, trajectory.positions[:, j]) for j in range(6)]
        )
        return float(np.abs(q - expected).max())

    def _arm_done(self, command_id: int | None) -> bool:
        from bosdyn.api.arm_command_pb2 import ArmJointMoveCommand

        if command_id is None:
            return True
        feedback = self._rpc(
            "arm feedback", self._command.robot_command_feedback, command_id
        ).feedback.synchronized_feedback.arm_command_feedback.arm_joint_move_feedback
        status = feedback.status
        if status == ArmJointMoveCommand.Feedback.STATUS_STALLED:
            raise SpotCommandError("arm trajectory stalled")
        return bool(status == ArmJointMoveCommand.Feedback.STATUS_COMPLETE)


def _decode_color(image: Any) -> NDArray[np.uint8]:
    from bosdyn.api import image_pb2

    if image.format == image_pb2.Image.FORMAT_JPEG:
        import io

        from PIL import Image

        return np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB"), dtype=np.uint8)
    channels = {
        image_pb2.Image.PIXEL_FORMAT_RGB_U8: 3,
        image_pb2.Image.PIXEL_FORMAT_RGBA_U8: 4,
        image_pb2.Image.PIXEL_FORMAT_GREYSCALE_U8: 1,
    }.get(image.pixel_format)
    if channels is None:
        raise SpotCommandError(f"unsupported colour pixel format {image.pixel_format}")
    array = np.frombuffer(image.data, dtype=np.uint8).reshape(image.rows, image.cols, channels)
    if channels == 1:
        return np.repeat(array, 3, axis=2)
    return np.ascontiguousarray(array[..., :3])
