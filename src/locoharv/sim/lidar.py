"""The 32-beam LiDAR on Spot's back, by ray casting (``mujoco.mj_multiRay``).

One scan casts ``beams × azimuth_steps`` rays from the site origin, all at the same instant
(a real spinning LiDAR sweeps for 1 / rate_hz while the body moves; the twin ignores that
motion distortion, and the beam divergence, intensity and multiple returns). Range noise is
Gaussian with σ = ``range_noise_m`` along each ray. Rays that hit nothing within
``max_range_m`` are dropped, as a real driver drops returns without an echo.

What the LiDAR sees: geoms in the visual groups 0, 1 and 2 (the groups MuJoCo's viewer and the
camera draw by default, so the LiDAR and the camera see the same world), static geoms included;
the geoms of the body carrying the sensor (``exclude_body``, the trunk and legs of Spot with the
LiDAR housing) are excluded, the arm and dual arm are not. Geoms in groups 3-5 (collision-only
proxies, if a scene adds them) are invisible to it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from locoharv.errors import ConfigError
from locoharv.robot.sensor_constants import LIDAR
from locoharv.robot.sensors import LidarScan

__all__ = ["Lidar", "LidarConfig", "beam_directions", "beam_elevations"]

logger = logging.getLogger(__name__)

# Geom groups the LiDAR sees: MuJoCo's default visible groups 0-2 (mjvOption.geomgroup).
VISIBLE_GEOM_GROUPS = (0, 1, 2)
_N_GEOM_GROUPS = 6  # mjNGROUP


@dataclass(frozen=True)
class LidarConfig:
    """Beam pattern, rate, range and noise ([HDL32] via ``sensor_constants.LIDAR``).

    Attributes:
        beams: number of beams (vertical channels).
        elevation_min_deg, elevation_max_deg: elevation of the lowest and highest beam [deg];
            beams are evenly spaced in between.
        azimuth_steps: rays per beam per revolution; azimuth k · 2π / steps [rad], k = 0…steps−1.
        rate_hz: revolutions per second [Hz] (the simulator's scan schedule).
        max_range_m: maximum range [m].
        range_noise_m: 1-σ Gaussian range noise [m].
        geom_groups: geom groups the rays can hit.
    """

    beams: int = LIDAR.beams
    elevation_min_deg: float = LIDAR.elevation_min_deg
    elevation_max_deg: float = LIDAR.elevation_max_deg
    azimuth_steps: int = LIDAR.azimuth_steps
    rate_hz: float = LIDAR.rate_hz
    max_range_m: float = LIDAR.max_range_m
    range_noise_m: float = LIDAR.range_noise_m
    geom_groups: tuple[int, ...] = VISIBLE_GEOM_GROUPS

    @property
    def period_s(self) -> float:
        """Time between scans [s]."""
        return 1.0 / self.rate_hz


def beam_elevations(config: LidarConfig) -> np.ndarray:
    """Beam elevations, lowest first, (beams,) [rad]."""
    return np.radians(np.linspace(config.elevation_min_deg, config.elevation_max_deg, config.beams))


def beam_directions(config: LidarConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ray directions in the sensor frame, beam-major.

    d(e, a) = (cos e · cos a, cos e · sin a, sin e) for elevation e and azimuth a.

    Returns:
        directions (beams · steps, 3) [-], beam index (beams · steps,) and azimuth
        (beams · steps,) [rad].
    """
    elevation = beam_elevations(config)
    azimuth = np.arange(config.azimuth_steps) * (2.0 * math.pi / config.azimuth_steps)
    e, a = np.meshgrid(elevation, azimuth, indexing="ij")  # (beams, steps)
    dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1)
    beam = np.repeat(np.arange(config.beams), config.azimuth_steps)
    return dirs.reshape(-1, 3), beam, a.reshape(-1)


class Lidar:
    """Ray-cast LiDAR fixed at a site.

    Args:
        model: compiled model.
        config: beam pattern, range and noise.
        site: name of the site at the optical centre (its z axis is the spin axis).
        exclude_body: body whose own geoms the rays ignore (the sensor's carrier), or None.

    Raises:
        ConfigError: the site, the body or a geom group is not valid.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        config: LidarConfig = LidarConfig(),
        site: str = "lidar",
        exclude_body: str | None = "body",
    ) -> None:
        self.model = model
        self.config = config
        self._site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if self._site_id < 0:
            names = [model.site(i).name for i in range(model.nsite)]
            raise ConfigError(f"unknown site {site!r}; available: {', '.join(names)}")
        self._exclude = -1
        if exclude_body is not None:
            self._exclude = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, exclude_body)
            if self._exclude < 0:
                names = [model.body(i).name for i in range(model.nbody)]
                raise ConfigError(f"unknown body {exclude_body!r}; available: {', '.join(names)}")
        bad = [g for g in config.geom_groups if not 0 <= g < _N_GEOM_GROUPS]
        if bad:
            raise ConfigError(f"geom_groups {bad} out of range 0..{_N_GEOM_GROUPS - 1}")
        self._geomgroup = np.zeros(_N_GEOM_GROUPS, dtype=np.uint8)
        self._geomgroup[list(config.geom_groups)] = 1
        self._dirs_S, beam, azimuth = beam_directions(config)  # (n, 3) in the sensor frame
        self._beam = beam.astype(np.int16)
        self._azimuth = azimuth.astype(np.float32)
        n = len(self._dirs_S)
        self._geomid = np.empty(n, dtype=np.int32)
        self._dist = np.empty(n, dtype=np.float64)
        logger.debug("Lidar at site %r: %d rays per scan", site, n)

    @property
    def n_rays(self) -> int:
        """Rays per scan."""
        return len(self._dirs_S)

    def sensor_pose(self, data: mujoco.MjData) -> np.ndarray:
        """World pose of the sensor site, (4, 4) [m]."""
        X = np.eye(4)
        X[:3, :3] = data.site_xmat[self._site_id].reshape(3, 3)
        X[:3, 3] = data.site_xpos[self._site_id]
        return X

    def scan(self, data: mujoco.MjData, rng: np.random.Generator | None = None) -> LidarScan:
        """Cast one revolution of rays from the site's current pose.

        Args:
            data: simulation state (kinematics up to date, e.g. after mj_forward).
            rng: generator for the range noise; None gives exact ranges.

        Returns:
            The hits in the sensor frame; rays without a hit within range are dropped.
        """
        X_WS = self.sensor_pose(data)
        dirs_W = self._dirs_S @ X_WS[:3, :3].T  # (n, 3)
        mujoco.mj_multiRay(
            self.model,
            data,
            X_WS[:3, 3].copy(),
            dirs_W.reshape(-1),
            self._geomgroup,
            1,  # static (world) geoms are seen
            self._exclude,
            self._geomid,
            self._dist,
            None,
            self.n_rays,
            self.config.max_range_m,
        )
        hit = (self._geomid >= 0) & (self._dist >= 0) & (self._dist <= self.config.max_range_m)
        ranges = self._dist[hit]
        if rng is not None and self.config.range_noise_m > 0:
            ranges = ranges + rng.normal(0.0, self.config.range_noise_m, ranges.shape)
            ranges = np.maximum(ranges, 0.0)
        points = self._dirs_S[hit] * ranges[:, None]
        return LidarScan(
            points=points.astype(np.float32),
            ranges=ranges.astype(np.float32),
            beam=self._beam[hit],
            azimuth=self._azimuth[hit],
            X_W_sensor=X_WS,
            time=float(data.time),
        )
