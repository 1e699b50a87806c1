"""The twin as a robot backend: :class:`SimRobot` implements :class:`locoharv.mission.Robot`.

Streaming works as on the real robot: a trajectory is sampled at the command rate (10 Hz) and
each sample becomes the servos' new setpoint; between commands the physics runs. The servos'
own speed limits and torque limits apply, so what the planner promises and what the twin does
can differ, and that difference is reported (tracking error), not hidden.

The body pose is reported as Spot reports it: in its odometry frame (``odom``), integrated from
the legs and the IMU, drifting as the robot walks (:class:`~locoharv.sim.leg_odometry.LegOdometry`,
its origin at the world's). Everything the robot reports in its frame W is in that frame: the
body pose and the camera frames' poses (the kinematics over the odometry, as on the hardware).
"""

from __future__ import annotations

import logging
import weakref
from collections.abc import Mapping
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.arms import END_EFFECTOR_ACTUATORS, arm_joints
from locoharv.robot.interface import ExecutionReport
from locoharv.robot.sensors import LidarScan, RgbdFrame
from locoharv.robot.trajectory import JointTrajectory
from locoharv.robot.transforms import inverse, pose, rot_z
from locoharv.sim.camera import RgbdCamera
from locoharv.sim.leg_odometry import LegOdometry
from locoharv.sim.lidar import Lidar
from locoharv.sim.simulator import Simulator

__all__ = ["SimRobot"]

logger = logging.getLogger(__name__)

# After the last command, wait at most this long for the joints to arrive [s].
SETTLE_TIMEOUT_S = 0.6
SETTLE_TOLERANCE_RAD = 0.01
# ... or to come to rest: every joint slower than this [rad/s]. A proportional servo under load
# stops short of its setpoint (the sag ``follow_with_correction`` removes), so waiting for the
# tolerance alone would always wait the whole timeout.
SETTLED_SPEED_RAD_S = 0.05
# The odometry integrates the stance's motion this often [s]: at Spot's top speed (1.6 m/s)
# a 3 cm chord of the walked path, so a turning path's length is counted.
ODOMETRY_PERIOD_S = 0.02


class SimRobot:
    """LocoHarv-3 in the twin, behind the mission's ``Robot`` interface.

    Args:
        sim: the simulator.
        rng: the sensors' noise.
        odometry_rng: draws the odometry's drift; None: a child of ``rng`` (``rng.spawn``,
            which leaves ``rng``'s own stream as it is).
    """

    def __init__(
        self,
        sim: Simulator,
        rng: np.random.Generator,
        odometry_rng: np.random.Generator | None = None,
    ) -> None:
        self.sim = sim
        self._rng = rng
        self._camera: RgbdCamera | None = None
        self._lidar: Lidar | None = None
        self._odometry_rng = odometry_rng if odometry_rng is not None else rng.spawn(1)[0]
        self._odometry = self._start_odometry()
        ref = weakref.ref(self)

        def integrate() -> None:
            robot = ref()
            if robot is not None:
                robot._integrate_odometry()

        sim.add_observer(integrate, ODOMETRY_PERIOD_S)

    # -------------------------------------------------------------- odometry
    def _stance(self) -> NDArray[np.float64]:
        """The base's walking pose (no sway) in the world, (4, 4) [m]."""
        p = self.sim.base.pose
        return pose(rot_z(p.yaw), (p.x, p.y, 0.0))

    def _start_odometry(self) -> LegOdometry:
        base = self.sim.world.scene.robot
        self._odometry_time = self.sim.time
        return LegOdometry(
            self.sim.body_pose("body"),
            base.odometry_drift_fraction,
            base.odometry_yaw_drift_deg_per_m,
            self._odometry_rng,
            self._stance(),
        )

    def _integrate_odometry(self) -> None:
        if self.sim.time < self._odometry_time:  # the simulation was reset: start again
            self._odometry = self._start_odometry()
        self._odometry_time = self.sim.time
        self._odometry.update(self.sim.body_pose("body"), self._stance())

    def odometry_to_world(self, point_W: NDArray[np.float64]) -> NDArray[np.float64]:
        """A point in the robot's frame W (its odometry) in the twin's world, (3,) [m] (for
        the twin's own bookkeeping: association with the model's fruit, scoring)."""
        self._integrate_odometry()
        X = inverse(self._odometry.X_odom_W)
        return X[:3, :3] @ np.asarray(point_W, dtype=float) + X[:3, 3]

    @property
    def X_odom_W(self) -> NDArray[np.float64]:
        """The world in the odometry frame at the odometry's last update, (4, 4) [m]: read
        without integrating (a recorder, truth-side, reads it: an integration would change the
        drift the robot reports)."""
        return self._odometry.X_odom_W

    @property
    def odometry_distance_m(self) -> float:
        """Distance the stance has walked since the odometry started [m]."""
        return self._odometry.distance_m

    # ----------------------------------------------------------------- state
    def time(self) -> float:
        """Simulated time [s]."""
        return self.sim.time

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        """Measured joints of ``arm`` [rad]."""
        return self.sim.joint_positions(arm)

    def end_effector_position(self, name: str) -> float:
        """``pincher``/``cage`` close fraction in [0, 1], or ``roll`` [rad], as measured."""
        if name not in END_EFFECTOR_ACTUATORS:
            raise ValueError(
                f"unknown end-effector {name!r}; available: {', '.join(END_EFFECTOR_ACTUATORS)}"
            )
        m, d = self.sim.model, self.sim.data
        joint = {"pincher": "left_pincher", "cage": "right_finger0", "roll": "right_roll"}[name]
        q = float(d.qpos[m.joint(joint).qposadr[0]])
        if name == "roll":
            return q
        lo, hi = (
            (dac.PINCHER_OPEN_M, dac.PINCHER_CLOSED_M)
            if name == "pincher"
            else dac.CAGE_CLOSE_RANGE_RAD
        )
        return (q - lo) / (hi - lo)

    def body_pose(self) -> NDArray[np.float64]:
        """The body in the odometry frame, as Spot reports it (``odom_tform_body``), (4, 4)
        [m]: the true pose while the robot has not walked, drifting as it walks."""
        self._integrate_odometry()
        return self._odometry.pose()

    # -------------------------------------------------------------- commands
    def follow(
        self, arm: str, trajectory: JointTrajectory, rate_hz: float = 10.0
    ) -> ExecutionReport:
        """Stream ``trajectory`` to ``arm`` at ``rate_hz``, then let the joints settle."""
        return self.follow_arms({arm: trajectory}, rate_hz)[arm]

    def follow_arms(
        self, trajectories: Mapping[str, JointTrajectory], rate_hz: float = 10.0
    ) -> dict[str, ExecutionReport]:
        """Stream each arm's trajectory at ``rate_hz``, all from now, then let the joints
        settle; an arm whose trajectory ends first holds its last setpoint."""
        if not trajectories:
            raise ValueError("follow_arms: no trajectories")
        streams = {}
        for arm, trajectory in trajectories.items():
            names = arm_joints(arm)
            if tuple(trajectory.joint_names) != tuple(names):
                raise ValueError(
                    f"{arm}: trajectory joints {trajectory.joint_names} are not {names}"
                )
            streams[arm] = trajectory.sample(rate_hz).positions
        period = 1.0 / rate_hz
        t0 = self.sim.time
        if "spot_arm" in streams:
            self.sim.release_hand()
        worst = dict.fromkeys(streams, 0.0)
        n = max(len(p) for p in streams.values())
        for k in range(n):
            for arm, positions in streams.items():
                if k < len(positions):
                    # Each setpoint is reached over one period: MOVE_TIME_WRITE on the
                    # LX-16A, and the interpolated joint trajectory Spot's arm follows.
                    self.sim.set_arm_target(arm, positions[k], period)
            if k < n - 1:
                self.sim.step(period)
            for arm, positions in streams.items():
                q = positions[min(k, len(positions) - 1)]
                error = float(np.abs(self.sim.joint_positions(arm) - q).max())
                worst[arm] = max(worst[arm], error)
        goals = {arm: positions[-1] for arm, positions in streams.items()}

        def off(arm: str) -> float:
            return float(np.abs(self.sim.joint_positions(arm) - goals[arm]).max())

        waited = 0.0
        while waited < SETTLE_TIMEOUT_S:
            if all(off(arm) < SETTLE_TOLERANCE_RAD for arm in streams):
                break
            if waited > 0 and all(
                float(np.abs(self.sim.joint_velocities(arm)).max()) < SETTLED_SPEED_RAD_S
                for arm in streams
            ):
                break
            self.sim.step(0.02)
            waited += 0.02
        if "spot_arm" in streams and not np.any(self.sim.base.commanded):
            self.sim.hold_hand()  # Spot holds the hand where the motion ended
        reports = {}
        for arm, positions in streams.items():
            final = off(arm)
            completed = final < 5 * SETTLE_TOLERANCE_RAD
            short = f"{arm} stopped {np.degrees(final):.1f}° short of the goal"
            reason = "" if completed else short
            reports[arm] = ExecutionReport(
                completed, len(positions), self.sim.time - t0, worst[arm], reason
            )
        return reports

    def command_end_effector(
        self, name: str, value: float, duration_s: float, rate_hz: float = 10.0
    ) -> None:
        """Move an end-effector to ``value`` over ``duration_s`` [s], as the LX-16A's
        MOVE_TIME_WRITE does: setpoints ramp at ``rate_hz`` over 80 % of the time, the rest
        lets the servo settle. (Stepping the setpoint would slam the jaw into the stem with the
        gear train's reflected inertia.) The hardware driver sends one MOVE_TIME_WRITE over the
        same 80 % instead (``drivers.hardware.HardwareRobot.command_end_effector``); commanding
        the twin that way gave the same outcomes and twist peaks on the orchard's seed 0,
        trials 0-4 (issue 18's note). ``duration_s`` <= 0: sent and not waited for."""
        if duration_s <= 0:
            # Sent and not waited for (``Step.concurrent``): the servo moves while the next
            # commands run, over one command period as the hardware driver's
            # MOVE_TIME_WRITE does.
            self.sim.set_end_effector(name, value, 1.0 / rate_hz)
            return
        start = self.end_effector_position(name)
        n = max(1, round(0.8 * duration_s * rate_hz))
        for k in range(1, n + 1):
            self.sim.set_end_effector(name, start + (value - start) * k / n)
            self.sim.step(1.0 / rate_hz)
        self.sim.step(max(0.0, duration_s - n / rate_hz))

    def command_base(self, vx: float, vy: float, wz: float) -> None:
        """Body-frame base velocity [m/s, m/s, rad/s]."""
        self.sim.command_base(vx, vy, wz)

    def wait(self, duration_s: float) -> None:
        """Advance the simulation by ``duration_s`` [s]."""
        if duration_s > 0:
            self.sim.step(duration_s)

    def stop(self) -> None:
        """Stop the base and hold every joint."""
        self.sim.stop()

    # --------------------------------------------------------------- sensors
    def camera_frame(self, masks: bool = True) -> RgbdFrame:
        """Render the wrist RGB-D camera now (noisy depth), its poses in the odometry frame.

        Args:
            masks: render the twin's true instance masks; False: zeros, as the RealSense
                driver gives them (the truth firewall asks for that, it would blank them).
        """
        if self._camera is None:
            w = self.sim.world
            self._camera = RgbdCamera(w.model, w.scene.camera, w.instance_of_geom)
        frame = self._camera.render(self.sim.data, self._rng, masks=masks)
        # Its poses in the odometry frame, as the hardware's come from odometry and kinematics.
        self._integrate_odometry()
        X_odom_W = self._odometry.X_odom_W
        return replace(
            frame, X_W_color=X_odom_W @ frame.X_W_color, X_W_depth=X_odom_W @ frame.X_W_depth
        )

    def lidar_scan(self) -> LidarScan:
        """Cast the LiDAR's rays now."""
        if self._lidar is None:
            self._lidar = Lidar(self.sim.model, self.sim.world.scene.lidar)
        return self._lidar.scan(self.sim.data, self._rng)

    def close(self) -> None:
        """Release the renderer."""
        if self._camera is not None:
            self._camera.close()
            self._camera = None
