"""Spot's leg (kinematic-inertial) odometry, as the twin gives it: the true planar motion with
drift.

Spot reports its body pose in an ``odom`` frame integrated from leg kinematics and its IMU. It
is smooth and drifts: the distance walked is off by a scale error, the path bends sideways and
the heading creeps. :class:`LegOdometry` reproduces that from the twin's true base pose. Per
trial it draws a distance scale error and a sideways drift (both ``drift_fraction`` 1σ of the
distance walked) and a heading drift (``yaw_drift_deg_per_m`` 1σ per metre walked), and applies
them to each planar increment of the true motion. Height, roll and pitch are reported as they
are: the IMU measures roll and pitch against gravity and the legs measure the body's height.

The drift figures are assumptions of the order reported for legged kinematic-inertial odometry
(about 1-5 % of the distance travelled: Bloesch et al., "State Estimation for Legged Robots",
RSS 2012; Camurri et al., "Pronto", Frontiers in Robotics and AI 2020); they live in the scene's
``robot`` section (``odometry_drift_fraction``, ``odometry_yaw_drift_deg_per_m``) and
docs/parameters.md lists them. The mission uses this only as the LiDAR odometry's motion prior
(:meth:`locoharv.mapping.odometry.LidarOdometry.update`); on hardware that prior is Spot's own
odometry.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.robot.transforms import planar_pose, pose, rot_z

__all__ = ["LegOdometry"]


class LegOdometry:
    """Drifting planar odometry of the base, fed with its true pose.

    Args:
        X_W_body0: the true base pose where odometry starts (the odometry frame's origin is
            there: ``pose()`` returns it at first), (4, 4) [m].
        drift_fraction: 1σ of the distance scale error and of the sideways drift, as a
            fraction of the distance walked [-].
        yaw_drift_deg_per_m: 1σ of the heading drift per metre walked [deg/m].
        rng: draws this trial's drift.
    """

    def __init__(
        self,
        X_W_body0: ArrayLike,
        drift_fraction: float,
        yaw_drift_deg_per_m: float,
        rng: np.random.Generator,
    ) -> None:
        if drift_fraction < 0 or yaw_drift_deg_per_m < 0:
            raise ValueError("odometry drift must be >= 0")
        X0 = np.asarray(X_W_body0, dtype=float)
        self._true = planar_pose(X0)
        self._odom = self._true
        self._scale = 1.0 + float(rng.normal(0.0, drift_fraction))
        self._sideways = float(rng.normal(0.0, drift_fraction))
        self._yaw_per_m = math.radians(float(rng.normal(0.0, yaw_drift_deg_per_m)))
        self._pose = X0.copy()
        self.distance_m = 0.0

    def update(self, X_W_body: ArrayLike) -> NDArray[np.float64]:
        """Integrate the motion to the true pose ``X_W_body`` (4, 4) and return the odometry's
        pose of the base, (4, 4) [m]."""
        X = np.asarray(X_W_body, dtype=float)
        x, y, yaw = planar_pose(X)
        x0, y0, yaw0 = self._true
        # The true increment in the previous body frame.
        c, s = math.cos(yaw0), math.sin(yaw0)
        dx, dy = c * (x - x0) + s * (y - y0), -s * (x - x0) + c * (y - y0)
        dyaw = math.atan2(math.sin(yaw - yaw0), math.cos(yaw - yaw0))
        step = math.hypot(dx, dy)
        # Drifted: scaled, bent sideways, the heading creeping with the distance.
        ex = self._scale * dx - self._sideways * dy
        ey = self._scale * dy + self._sideways * dx
        eyaw = dyaw + self._yaw_per_m * step
        ox, oy, oyaw = self._odom
        c, s = math.cos(oyaw), math.sin(oyaw)
        self._odom = (ox + c * ex - s * ey, oy + s * ex + c * ey, oyaw + eyaw)
        self._true = (x, y, yaw)
        self.distance_m += step
        # Height, roll and pitch as measured (legs, IMU); x, y, yaw from the integration.
        R_true = X[:3, :3]
        R = rot_z(self._odom[2] - yaw) @ R_true
        out = pose(R, (self._odom[0], self._odom[1], X[2, 3]))
        self._pose = out
        return out.copy()

    def pose(self) -> NDArray[np.float64]:
        """The last odometry pose of the base, (4, 4) [m]."""
        return self._pose.copy()
