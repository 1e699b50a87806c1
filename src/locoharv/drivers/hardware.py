"""The real LocoHarv-3 behind the mission's ``Robot`` protocol: Spot + the dual arm + a camera.

:class:`HardwareRobot` composes the three drivers:

- ``spot_arm``, the base, the body pose (leg odometry) and the E-Stop endpoint: :mod:`.spot`;
- ``left_arm``, ``right_arm`` and the end effectors: the LX-16A bus (:mod:`.lx16a_bus`);
- the wrist camera: the RealSense D435i (:mod:`.realsense`) or Spot's own hand camera.

It is configured by one robot YAML (:class:`RobotConfig`, ``examples/robot-emulated.yaml``,
docs/hardware.md) and is always used inside the safety layer (``mission.safety.SafeRobot``):
limits, watchdog, E-Stop and the command log live there, once, for every backend.

Sensor readings are posed at their capture time, never at the time they are read:

- Spot's body pose and arm joints are kept over the last seconds (:class:`StateHistory`, from
  every state read and a :data:`STATE_SAMPLE_HZ` sampler); a camera frame's pose is the hand's
  at the frame's capture, and a LiDAR revolution's points are re-expressed in the sensor's frame
  now by the body's motion since its capture (motion compensation on Spot's odometry);
- a frame or revolution captured before the last joint motion ended (``follow``, an end
  effector's move) is never handed out: the arms in it are where they were, and the self filter
  would take them for obstacles. ``camera_frame`` and ``lidar_scan`` wait for the next one.

Its clock is the computer's monotonic clock; ``stop()`` and ``estop()`` may come from any
thread (the safety layer's watchdog, its E-Stop) and end a running ``follow`` or ``wait``;
``estop()`` cuts Spot's motors through its E-Stop endpoint. ``close()`` sits Spot down and
powers it off safely (also after Ctrl-C, when the caller closes in ``finally``).
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from locoharv.config import load_yaml
from locoharv.drivers.lidar_link import LatestScan, LidarLinkConfig
from locoharv.drivers.lx16a_bus import (
    COMMAND_PERIOD_S,
    END_EFFECTOR_RANGES_RAD,
    DualArmServos,
    load_servo_config,
)
from locoharv.drivers.lx16a_protocol import DEG_PER_TICK
from locoharv.drivers.realsense import RealSenseCamera, RealSenseConfig
from locoharv.drivers.spot import SpotConfig, SpotDriver
from locoharv.drivers.state_history import SpotSample, StateHistory
from locoharv.errors import ConfigError, LocoHarvError, UnknownNameError
from locoharv.robot.arms import arm_chain
from locoharv.robot.interface import ExecutionReport
from locoharv.robot.trajectory import JointTrajectory

__all__ = ["HardwareRobot", "LatestScan", "LidarLinkConfig", "RobotConfig", "load_robot_config"]

log = logging.getLogger(__name__)

CAMERA_CHOICES = ("realsense", "spot_hand", "none")
# A small arm has reached its goal when every joint is this close [rad] (the LX-16A's resolution
# is 0.24°; the servos settle within a few ticks) ...
SETTLE_TOLERANCE_RAD = 0.02
# ... and is given this long after its last setpoint to get there [s] ...
SETTLE_TIMEOUT_S = 0.6
# ... or has come to rest short of it: no joint's reading moved more than this between two
# reads this far apart [rad, s]. A proportional servo under load stops short of its setpoint by
# its sag (which ``follow_with_correction`` removes), so waiting for the tolerance alone would
# wait the whole timeout after every motion; the twin's robot ends its settle the same way
# (``sim.backend.SETTLED_SPEED_RAD_S``, 0.05 rad/s). Readings come in whole ticks of 0.24°
# [LX16A] (half ticks for a tandem pair's mean), and a servo at rest flickers by one: 1.5 ticks
# lies between that flicker and a joint still moving (2 ticks), about 0.13 rad/s over 50 ms.
SETTLED_STEP_RAD = 1.5 * math.radians(DEG_PER_TICK)
SETTLE_READ_PERIOD_S = 0.05
# While the base moves, its velocity command is renewed this often [s] (Spot's commands expire
# after spot.VELOCITY_COMMAND_S).
BASE_RENEW_S = 0.2
# Spot's state is sampled this often into the state history that poses each camera frame and
# LiDAR revolution at its capture time [Hz] (an assumption, not a Spot figure: at the stand-off
# walk's 0.5 m/s, linear interpolation between 50 ms samples is off by well under a voxel).
STATE_SAMPLE_HZ = 20.0


@dataclass(frozen=True)
class RobotConfig:
    """The robot config file (docs/hardware.md, "Robot config reference").

    Attributes:
        spot: how to reach Spot.
        servos: the dual arm's ``servos.yaml`` (relative paths are relative to this file).
        servo_port: serial port of the bus linker, overriding the one in ``servos``.
        camera: wrist frames from the ``realsense``, Spot's ``spot_hand`` camera, or ``none``.
        realsense: the RealSense's settings (``camera: realsense``).
        lidar: the LiDAR on Spot's back (its UDP data port); None: no LiDAR (the operator
            steers on Spot's odometry, the map is the wrist camera's alone).
        sitl: ``host:port`` of the SITL rig's control port (``locoharv emulate --twin``:
            trials and their physical score); None on a robot.
    """

    spot: SpotConfig = field(default_factory=SpotConfig)
    servos: str = "servos.yaml"
    servo_port: str | None = None
    camera: Literal["realsense", "spot_hand", "none"] = "realsense"
    realsense: RealSenseConfig = field(default_factory=RealSenseConfig)
    lidar: LidarLinkConfig | None = None
    sitl: str | None = None

    def __post_init__(self) -> None:
        if self.camera not in CAMERA_CHOICES:
            raise UnknownNameError("camera", self.camera, CAMERA_CHOICES)


def load_robot_config(path: str | Path) -> RobotConfig:
    """Read a robot config; relative file paths in it are resolved against its folder.

    Raises:
        ConfigError: the file or a field is wrong, or a file it names does not exist; the
            message names the field and what to do.
    """
    path = Path(path)
    config = load_yaml(path, RobotConfig)
    base = path.parent

    def resolve(value: str | None) -> str | None:
        if value is None:
            return None
        p = Path(value).expanduser()
        return str(p if p.is_absolute() else base / p)

    servos = resolve(config.servos)
    assert servos is not None
    if not Path(servos).is_file():
        raise ConfigError(f"{path}: servos: {servos} not found (a servos.yaml, see examples/)")
    spot = replace(config.spot, ca_cert=resolve(config.spot.ca_cert))
    realsense = replace(config.realsense, recording=resolve(config.realsense.recording))
    return replace(config, servos=servos, spot=spot, realsense=realsense)


@functools.lru_cache(maxsize=1)
def hand_camera_extrinsics() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Poses of the D435i's colour and depth optical frames in the hand frame M, each (4, 4)
    [m]: the mount of the twin's model (``robot/model.py``), which is the robot's drawing."""
    import mujoco

    from locoharv.robot.model import robot_spec

    model = robot_spec().compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)

    def pose(pos: Any, mat: Any) -> NDArray[np.float64]:
        X = np.eye(4)
        X[:3, :3] = np.asarray(mat).reshape(3, 3)
        X[:3, 3] = pos
        return X

    X_WM = pose(data.site("hand").xpos, data.site("hand").xmat)
    X_MW = np.linalg.inv(X_WM)
    optical = np.diag([1.0, -1.0, -1.0])  # MuJoCo camera (−z forward, +y up) -> optical
    out = []
    for name in ("wrist_color", "wrist_depth"):
        X = pose(data.cam(name).xpos, data.cam(name).xmat)
        X[:3, :3] = X[:3, :3] @ optical
        out.append(X_MW @ X)
    return out[0], out[1]


class HardwareRobot:
    """LocoHarv-3 on its drivers (module docstring).

    Args:
        spot: the open Spot session.
        servos: the dual arm's bus.
        camera: the RealSense (``camera: realsense``), or None.
        camera_source: where ``camera_frame`` reads from.
    """

    def __init__(
        self,
        spot: SpotDriver,
        servos: DualArmServos,
        camera: RealSenseCamera | None = None,
        camera_source: str = "realsense",
        lidar: Any = None,
    ) -> None:
        self.spot = spot
        self.servos = servos
        self.camera = camera
        self.camera_source = camera_source
        self.lidar = lidar
        self._stop = threading.Event()
        self._base = (0.0, 0.0, 0.0)
        self.history = StateHistory()
        # Readings captured before this [s, monotonic] show the arms where they were.
        self._settled_at = -math.inf
        self._closed = threading.Event()
        self._sampler: threading.Thread | None = None

    def start_sampler(self, rate_hz: float = STATE_SAMPLE_HZ) -> None:
        """Sample Spot's state into :attr:`history` at ``rate_hz`` on a thread until
        :meth:`close`."""
        if self._sampler is not None:
            return
        period = 1.0 / rate_hz

        def run() -> None:
            while not self._closed.wait(period):
                try:
                    self._sample()
                except Exception as exc:  # the mission's own reads report a lost robot
                    log.debug("state sampler: %s", exc)

        self._sampler = threading.Thread(target=run, name="spot-state", daemon=True)
        self._sampler.start()

    def stop_sampler(self) -> None:
        """End the sampler (:meth:`close` does)."""
        self._closed.set()
        if self._sampler is not None:
            self._sampler.join(timeout=2.0)
            self._sampler = None

    def _sample(self) -> SpotSample:
        """Read Spot's state once and record it, stamped at the read's midpoint."""
        t0 = time.monotonic()
        state = self.spot.robot_state()
        t = 0.5 * (t0 + time.monotonic())
        sample = SpotSample(t, self.spot.body_pose(state), self.spot.arm_joint_positions(state))
        self.history.add(sample)
        return sample

    def state_at(self, t: float) -> SpotSample:
        """Spot's body pose and arm joints at ``t`` [s, monotonic], from the history (sampled
        now first when ``t`` is newer than its last sample)."""
        if t >= self.history.latest_time:
            self._sample()
        return self.history.at(t)

    def _moved(self) -> None:
        """A joint motion ended now: older readings show the arms where they were."""
        self._settled_at = time.monotonic()

    @classmethod
    def connect(cls, config: RobotConfig, read_only: bool = False) -> HardwareRobot:
        """Open every driver of ``config``; ``read_only`` sends nothing (dry run: no lease, no
        E-Stop, no power, no servo writes).

        Raises:
            ConfigError: the servo port does not exist (is ``locoharv emulate`` running?).
            SpotConnectionError, SpotCommandError: Spot cannot be reached or refuses.
        """
        overrides = {"port": config.servo_port} if config.servo_port else None
        bus_config = load_servo_config(config.servos, overrides)
        if not Path(bus_config.port).exists():
            raise ConfigError(
                f"servo bus port {bus_config.port} does not exist: plug in the bus linker, or "
                "start `locoharv emulate` for the emulated robot"
            )
        servos = DualArmServos.from_config(bus_config, load=not read_only)
        camera = lidar = spot = None
        try:
            spot = SpotDriver(config.spot, read_only=read_only).connect()
            if config.camera == "realsense":
                camera = RealSenseCamera(config.realsense).start()
            if config.lidar is not None:
                lidar = LatestScan(config.lidar).start()
        except Exception:
            servos.close()
            for device in (camera, lidar, spot):
                if device is not None:
                    device.close()
            raise
        robot = cls(spot, servos, camera, config.camera, lidar)
        robot.start_sampler()
        return robot

    def close(self) -> None:
        """Stop and close every driver."""
        self.stop_sampler()
        self.stop()
        self.spot.close()
        self.servos.close()
        if self.camera is not None:
            self.camera.close()
        if self.lidar is not None:
            self.lidar.close()

    # ------------------------------------------------------------------ reads
    def time(self) -> float:
        """The computer's monotonic clock [s]."""
        return time.monotonic()

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        """Measured joints [rad]: Spot's state for ``spot_arm``, the servos for the others."""
        if arm == "spot_arm":
            return self._sample().arm
        return self.servos.read_arm(arm)

    def end_effector_position(self, name: str) -> float:
        """``pincher``/``cage`` close fraction [0, 1], ``roll`` [rad], read from the servos."""
        if name not in END_EFFECTOR_RANGES_RAD:
            raise UnknownNameError("end effector", name, tuple(END_EFFECTOR_RANGES_RAD))
        q = self.servos.read_joints([name])[name]
        if name == "roll":
            return q
        lo, hi = END_EFFECTOR_RANGES_RAD[name]
        return (q - lo) / (hi - lo)

    def body_pose(self) -> NDArray[np.float64]:
        """The body in Spot's odometry frame, (4, 4) [m]."""
        return self._sample().X_odom_body

    def camera_frame(self) -> Any:
        """The latest wrist RGB-D frame, as the twin's ``RgbdFrame`` (segmentation all 0)."""
        from locoharv.robot.sensors import PinholeIntrinsics, RgbdFrame

        if self.camera_source == "spot_hand":
            images = self.spot.hand_images()
            h, w = images.depth.shape
            k = PinholeIntrinsics(w, h, images.fx, images.fy, images.cx, images.cy)
            X_W_color = images.X_odom_body @ images.X_body_sensor
            blank = np.zeros((h, w), dtype=np.int32)
            return RgbdFrame(
                images.rgb, images.depth, blank, blank, k, k, X_W_color, X_W_color.copy(),
                np.eye(4), images.time,
            )  # fmt: skip
        if self.camera is None:
            raise LocoHarvError("no wrist camera configured (robot config: camera: none)")
        deadline = time.monotonic() + self.camera.config.timeout_s
        frame = self.camera.frame()
        while frame.time < self._settled_at:  # the arms in it are where they were
            if time.monotonic() > deadline:
                raise LocoHarvError(
                    f"RealSense: no frame captured after the last motion within "
                    f"{self.camera.config.timeout_s} s"
                )
            frame = self.camera.frame()
        X_M_color, _ = hand_camera_extrinsics()
        at = self.state_at(float(frame.time))
        X_W_color = at.X_odom_body @ arm_chain("spot_arm").fk(at.arm) @ X_M_color
        return replace(frame, X_W_color=X_W_color, X_W_depth=X_W_color @ frame.X_color_depth)

    def lidar_scan(self) -> Any:
        """The LiDAR's latest complete revolution captured after the last joint motion,
        ``time`` its capture on the monotonic clock [s]; its points re-expressed in the
        sensor's frame now (the body's motion since the capture, from the state history),
        ``X_W_sensor`` the body pose now times the mount (``robot.sensors.lidar_mount_pose``)."""
        if self.lidar is None:
            raise LocoHarvError("no LiDAR configured (robot config: lidar)")
        from locoharv.robot.sensors import lidar_mount_pose

        scan = self.lidar.latest(after=self._settled_at)
        X_BS = lidar_mount_pose()
        X_S_then = self.state_at(float(scan.time)).X_odom_body @ X_BS
        X_S_now = self.body_pose() @ X_BS
        T = np.linalg.solve(X_S_now, X_S_then)  # the sensor then, in the sensor now
        points = np.asarray(scan.points, dtype=float) @ T[:3, :3].T + T[:3, 3]
        return replace(scan, points=points.astype(np.float32), X_W_sensor=X_S_now)

    # ------------------------------------------------------------------ commands
    def follow(
        self, arm: str, trajectory: JointTrajectory, rate_hz: float = 10.0
    ) -> ExecutionReport:
        """Stream ``trajectory`` to ``arm`` and wait until it ends (or ``stop``)."""
        self._stop.clear()
        try:
            if arm == "spot_arm":
                return self.spot.follow_arm(trajectory, self._stop)
            return self._follow_servos({arm: trajectory}, rate_hz)[arm]
        finally:
            self._moved()

    def follow_arms(
        self, trajectories: Mapping[str, JointTrajectory], rate_hz: float = 10.0
    ) -> dict[str, ExecutionReport]:
        """Stream the small arms' trajectories together on the servo bus and wait until both
        end (or ``stop``). The Spot arm moves alone (:meth:`follow`).

        Raises:
            ValueError: no trajectories, or ``spot_arm`` among them with another arm.
        """
        if not trajectories:
            raise ValueError("follow_arms: no trajectories")
        if "spot_arm" in trajectories:
            if len(trajectories) > 1:
                raise ValueError(
                    f"the hardware backend moves the Spot arm alone; got {', '.join(trajectories)}"
                )
            return {"spot_arm": self.follow("spot_arm", trajectories["spot_arm"], rate_hz)}
        self._stop.clear()
        try:
            return self._follow_servos(trajectories, rate_hz)
        finally:
            self._moved()

    def _follow_servos(
        self, trajectories: Mapping[str, JointTrajectory], rate_hz: float
    ) -> dict[str, ExecutionReport]:
        streams = {arm: t.sample(rate_hz).positions for arm, t in trajectories.items()}
        n = max(len(p) for p in streams.values())
        period = 1.0 / rate_hz
        t_start = time.monotonic()
        for k in range(n):
            for arm, positions in streams.items():
                if k < len(positions):
                    self.servos.command_arm(arm, positions[k], period)
            delay = t_start + (k + 1) * period - time.monotonic()
            if k + 1 < n and delay > 0 and self._stop.wait(delay):
                elapsed = time.monotonic() - t_start
                return {
                    arm: ExecutionReport(False, min(k + 1, len(p)), elapsed, 0.0, "stopped")
                    for arm, p in streams.items()
                }
        goals = {arm: positions[-1] for arm, positions in streams.items()}
        errors = dict.fromkeys(streams, math.inf)
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        previous: dict[str, NDArray[np.float64]] = {}
        while True:
            q = {arm: self.servos.read_arm(arm) for arm in streams}
            errors = {arm: float(np.abs(q[arm] - goals[arm]).max()) for arm in streams}
            if max(errors.values()) < SETTLE_TOLERANCE_RAD or time.monotonic() > deadline:
                break
            if previous and all(
                float(np.abs(q[arm] - previous[arm]).max()) <= SETTLED_STEP_RAD for arm in streams
            ):
                break  # at rest short of the goal (module constants)
            previous = q
            if self._stop.wait(SETTLE_READ_PERIOD_S):
                break
        elapsed = time.monotonic() - t_start
        reports = {}
        for arm, positions in streams.items():
            error = errors[arm]
            completed = error < 5 * SETTLE_TOLERANCE_RAD
            short = f"{arm} stopped {np.degrees(error):.1f}° short of the goal"
            reason = "" if completed else short
            reports[arm] = ExecutionReport(completed, len(positions), elapsed, error, reason)
        return reports

    def command_end_effector(self, name: str, value: float, duration_s: float) -> None:
        """One MOVE_TIME_WRITE over 80 % of ``duration_s``, then wait the rest [s]."""
        self._stop.clear()
        self.servos.command_end_effector(name, value, max(COMMAND_PERIOD_S, 0.8 * duration_s))
        self._stop.wait(max(0.0, duration_s))
        self._moved()

    def command_base(self, vx: float, vy: float, wz: float) -> None:
        """Body-frame base velocity [m/s, m/s, rad/s]; ``wait`` keeps renewing it."""
        self._base = (vx, vy, wz)
        self.spot.command_velocity(vx, vy, wz)

    def wait(self, duration_s: float) -> None:
        """Let ``duration_s`` [s] pass, renewing a non-zero base velocity (Spot lets a velocity
        command expire on purpose)."""
        self._stop.clear()
        end = time.monotonic() + max(0.0, duration_s)
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            if self._stop.wait(min(left, BASE_RENEW_S)):
                return
            if any(v != 0.0 for v in self._base) and end - time.monotonic() > 0:
                self.spot.command_velocity(*self._base)

    def estop(self) -> None:
        """E-Stop: Spot's motors off through its E-Stop endpoint (``spot.estop_level``: sit
        then cut, or cut), every servo stopped; ends a running follow or wait. Holds until
        :meth:`release_estop`."""
        self._stop.set()
        self._base = (0.0, 0.0, 0.0)
        if not self.spot.estop():
            self.spot.stop()  # read-only or unreachable: at least the normal stop
        try:
            self.servos.stop()
        except Exception:  # the E-Stop must reach Spot even when the bus is gone
            log.exception("servo bus stop failed")

    def release_estop(self) -> None:
        """Release Spot's E-Stop; its motors stay off until powered on again."""
        self.spot.release_estop()

    def stop(self) -> None:
        """Stop everything now (base, Spot arm, every servo); ends a running follow or wait."""
        self._stop.set()
        self._base = (0.0, 0.0, 0.0)
        self.spot.stop()
        try:
            self.servos.stop()
        except Exception:  # a stop must reach Spot even when the bus is gone
            log.exception("servo bus stop failed")
