"""A 3D voxel occupancy map updated from LiDAR scans and wrist depth frames by ray casting.

Each voxel holds the log-odds l = log(p / (1 − p)) of being occupied; l = 0 exactly marks a voxel
never observed (unknown; the sensor model's increments and clamping bounds never sum to exactly 0
in practice, and an observed voxel at p = 0.5 would be free by either reading). A measurement ray
from a sensor origin to a return updates, once per insert,

- every voxel it passes through before the return: l ← max(l + l_miss, l_min)  (free);
- the voxel holding the return: l ← min(l + l_hit, l_max)  (occupied);

the usual inverse sensor model with clamping (Hornung et al., "OctoMap", Autonomous Robots 2013:
p_hit = 0.7, p_miss = 0.4, clamping at 0.12 / 0.97). A voxel that is both passed through and hit
in one insert counts as hit only, as in OctoMap. Returns beyond ``max_range_m`` only clear space up
to that range.

Ray casting is vectorised with NumPy: every ray is clipped to the grid's box (slab test) and
sampled at ``step_fraction × resolution`` along its length, so a voxel crossed by a ray is updated
unless the ray only clips its corner by less than the step.

The map satisfies planning's ``OccupancyQuery`` protocol structurally: ``resolution_m`` and
``occupied(points_W) -> (n,) bool``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import ConfigError
from locoharv.mapping.snapshot import Capsule, OccupancySnapshot

__all__ = ["OccupancyConfig", "PointFilter", "VoxelOccupancy", "depth_points", "log_odds"]

logger = logging.getLogger(__name__)


# Which world points (n, 3) [m] to use for clearing only, (n,) bool: returns on the robot's own
# body (MoveIt's self filter), whose rays still show the space before them free.
PointFilter = Callable[[NDArray[np.float64]], NDArray[np.bool_]]


def log_odds(p: float) -> float:
    """log(p / (1 − p)) of a probability p in (0, 1)."""
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class OccupancyConfig:
    """Sensor model and query behaviour of the occupancy map.

    Attributes:
        p_hit: probability that a voxel holding a return is occupied [-] (OctoMap: 0.7).
        p_miss: probability that a voxel a ray passes through is occupied [-] (OctoMap: 0.4).
        p_min, p_max: clamping bounds of the occupancy probability [-] (OctoMap: 0.12, 0.97);
            they keep the map able to change its mind within a few observations.
        p_occupied: voxels above this probability are occupied [-].
        unknown_is_occupied: what :meth:`VoxelOccupancy.occupied` says about never-observed
            voxels and points outside the grid (False: free, the optimistic default for
            planning around observed obstacles; True: conservative).
        max_range_m: LiDAR returns farther than this clear space up to it and mark nothing [m].
        step_fraction: ray sample spacing as a fraction of the resolution [-].
        depth_max_width_px: depth frames are subsampled to at most this width [px] (640 → 160).
    """

    p_hit: float = 0.7
    p_miss: float = 0.4
    p_min: float = 0.12
    p_max: float = 0.97
    p_occupied: float = 0.5
    unknown_is_occupied: bool = False
    max_range_m: float = 10.0
    step_fraction: float = 1.0
    depth_max_width_px: int = 160

    def __post_init__(self) -> None:
        for name in ("p_hit", "p_miss", "p_min", "p_max", "p_occupied"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ConfigError(f"occupancy.{name} must be in (0, 1), got {v}")
        if not self.p_min < self.p_occupied < self.p_max:
            raise ConfigError("occupancy: expected p_min < p_occupied < p_max")
        if self.p_hit <= 0.5 or self.p_miss >= 0.5:
            raise ConfigError("occupancy: expected p_hit > 0.5 and p_miss < 0.5")
        if self.max_range_m <= 0 or self.step_fraction <= 0 or self.depth_max_width_px < 1:
            raise ConfigError(
                "occupancy.max_range_m, step_fraction and depth_max_width_px must be positive"
            )


def depth_points(
    depth: ArrayLike, K: ArrayLike, X_W_depth: ArrayLike, max_width_px: int
) -> NDArray[np.float64]:
    """A depth frame's pixels as world points (n, 3) [m], as :meth:`VoxelOccupancy.insert_depth`
    takes them: subsampled with the stride s = ⌈W / max_width_px⌉ from offset s // 2, pixels
    without depth (0, NaN) skipped, p_W = X_W_depth · (z (u − c_x) / f_x, z (v − c_y) / f_y, z).

    Raises:
        ValueError: ``depth`` is not (H, W).
    """
    z_full = np.asarray(depth, dtype=np.float32)
    if z_full.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {z_full.shape}")
    Km = np.asarray(K, dtype=np.float64)
    X = np.asarray(X_W_depth, dtype=np.float64)
    stride = max(1, math.ceil(z_full.shape[1] / max_width_px))
    z = z_full[stride // 2 :: stride, stride // 2 :: stride]
    v, u = np.nonzero(np.isfinite(z) & (z > 0))
    zs = z[v, u].astype(np.float64)
    u_px = u * stride + stride // 2
    v_px = v * stride + stride // 2
    p_C = np.stack(
        [(u_px - Km[0, 2]) * zs / Km[0, 0], (v_px - Km[1, 2]) * zs / Km[1, 1], zs], axis=1
    )  # (n, 3) in the optical frame
    return np.asarray(p_C @ X[:3, :3].T + X[:3, 3], dtype=np.float64)


class VoxelOccupancy:
    """Dense log-odds voxel grid over an axis-aligned box of the world.

    Args:
        resolution_m: voxel edge [m].
        origin: world position of the grid's minimum corner, (3,) [m].
        size: extent of the grid along x, y, z, (3,) [m]; rounded up to whole voxels.
        config: sensor model and query behaviour.

    Raises:
        ConfigError: non-positive resolution or size, or a grid of more than 2³¹ voxels.
    """

    def __init__(
        self,
        resolution_m: float = 0.05,
        origin: ArrayLike = (-5.0, -5.0, -0.5),
        size: ArrayLike = (10.0, 10.0, 3.0),
        config: OccupancyConfig | None = None,
    ) -> None:
        if resolution_m <= 0:
            raise ConfigError(f"resolution_m must be positive, got {resolution_m}")
        self.config = config or OccupancyConfig()
        self.resolution_m = float(resolution_m)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        extent = np.asarray(size, dtype=np.float64).reshape(3)
        if np.any(extent <= 0):
            raise ConfigError(f"size must be positive along every axis, got {extent.tolist()}")
        self.shape: tuple[int, int, int] = tuple(  # type: ignore[assignment]
            int(n) for n in np.ceil(extent / self.resolution_m - 1e-9)
        )
        if math.prod(self.shape) >= 2**31:
            raise ConfigError(f"grid of {self.shape} voxels is too large; coarsen or shrink it")
        c = self.config
        self._l_hit = np.float32(log_odds(c.p_hit))
        self._l_miss = np.float32(log_odds(c.p_miss))
        self._l_min = np.float32(log_odds(c.p_min))
        self._l_max = np.float32(log_odds(c.p_max))
        self._l_occ = np.float32(log_odds(c.p_occupied))
        self._log_odds = np.zeros(self.shape, dtype=np.float32)  # 0 = unknown
        self._flat = self._log_odds.reshape(-1)  # a view
        _, ny, nz = self.shape
        self._strides = np.array([ny * nz, nz, 1], dtype=np.int64)
        logger.debug(
            "VoxelOccupancy %s voxels at %.3f m (%.0f MB)",
            self.shape, self.resolution_m, self._log_odds.nbytes / 1e6,
        )  # fmt: skip

    # ------------------------------------------------------------------ geometry
    @property
    def size_m(self) -> NDArray[np.float64]:
        """Extent of the grid, (3,) [m]."""
        return np.array(self.shape) * self.resolution_m

    @property
    def log_odds_grid(self) -> NDArray[np.float32]:
        """The log-odds, (nx, ny, nz) float32, 0 where unknown (read-only view)."""
        view = self._log_odds.view()
        view.flags.writeable = False
        return view

    def voxel_index(self, points_W: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Integer voxel indices (n, 3) of world points (n, 3) [m] and whether each is inside."""
        p = np.asarray(points_W, dtype=np.float64).reshape(-1, 3)
        ijk = np.floor((p - self.origin) / self.resolution_m).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < np.array(self.shape)), axis=1)
        return ijk, inside

    def voxel_centers(self, ijk: ArrayLike) -> NDArray[np.float64]:
        """World centres (n, 3) [m] of voxel indices (n, 3)."""
        return self.origin + (np.asarray(ijk, dtype=np.float64) + 0.5) * self.resolution_m

    # ------------------------------------------------------------------- queries
    def probability(self, points_W: ArrayLike) -> NDArray[np.float64]:
        """Occupancy probability at world points (n, 3) [m]; NaN where unknown or outside."""
        ijk, inside = self.voxel_index(points_W)
        out = np.full(len(ijk), np.nan)
        lin = ijk[inside] @ self._strides
        values = self._flat[lin].astype(np.float64)
        out[inside] = np.where(values == 0.0, np.nan, 1.0 / (1.0 + np.exp(-values)))
        return out

    def occupied(self, points_W: ArrayLike) -> NDArray[np.bool_]:
        """Whether the voxels holding world points (n, 3) [m] are occupied, (n,) bool.

        Unknown voxels and points outside the grid count as free unless
        ``config.unknown_is_occupied``.
        """
        ijk, inside = self.voxel_index(points_W)
        out = np.full(len(ijk), self.config.unknown_is_occupied)
        values = self._flat[ijk[inside] @ self._strides]
        known = values != 0.0
        state = np.full(len(values), self.config.unknown_is_occupied)
        state[known] = values[known] > self._l_occ
        out[inside] = state
        return out

    def occupied_voxels(self) -> NDArray[np.float64]:
        """Centres of the occupied voxels, (k, 3) [m] in the world (for display)."""
        ijk = np.argwhere((self._log_odds > self._l_occ) & (self._log_odds != 0.0))
        return self.voxel_centers(ijk)

    def known_fraction(self) -> float:
        """Fraction of the grid's voxels observed at least once [-]."""
        return float(np.count_nonzero(self._flat) / self._flat.size)

    def clear(self) -> None:
        """Forget every observation."""
        self._flat[:] = 0.0

    def snapshot(self, free: Sequence[Capsule] = ()) -> OccupancySnapshot:
        """The occupied / free verdict of every voxel now, unknown decided by
        ``config.unknown_is_occupied``, the regions ``free`` carved out (a frozen value for a
        planning scene; later inserts do not change it)."""
        unknown = self._log_odds == 0.0
        grid = np.where(unknown, self.config.unknown_is_occupied, self._log_odds > self._l_occ)
        return OccupancySnapshot.carve(
            self.resolution_m, self.origin, grid, self.config.unknown_is_occupied, free
        )

    # ------------------------------------------------------------------- updates
    def mark_free(self, points_W: ArrayLike) -> None:
        """Set the voxels holding world points (n, 3) [m] to observed free (l_min): space known
        to be empty, such as the volume the robot's own links fill now. Points outside the grid
        are ignored."""
        ijk, inside = self.voxel_index(points_W)
        self._flat[ijk[inside] @ self._strides] = self._l_min

    def insert_scan(
        self,
        points_W: ArrayLike,
        origin_W: ArrayLike,
        max_range_m: float | None = None,
        clear_only: PointFilter | None = None,
    ) -> None:
        """Insert a LiDAR scan: free space along each ray, occupied at each return.

        Args:
            points_W: returns in the world frame, (n, 3) [m].
            origin_W: sensor origin in the world frame, (3,) [m].
            max_range_m: returns farther than this only clear space up to it [m]; default
                ``config.max_range_m``.
            clear_only: returns that clear space up to them but mark nothing (the robot's own
                body); None: every return marks.
        """
        p = np.asarray(points_W, dtype=np.float64).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        self._insert_rays(
            np.asarray(origin_W, dtype=np.float64).reshape(3),
            p,
            self.config.max_range_m if max_range_m is None else max_range_m,
            None if clear_only is None else ~np.asarray(clear_only(p), dtype=bool),
        )

    def insert_depth(
        self,
        depth: ArrayLike,
        K: ArrayLike,
        X_W_depth: ArrayLike,
        max_range_m: float | None = None,
        clear_only: PointFilter | None = None,
    ) -> None:
        """Insert a depth frame by back-projecting (a subsample of) its pixels.

        Pixels without depth (0, NaN) carry no information and are skipped. The frame is
        subsampled with a stride that brings its width to at most ``config.depth_max_width_px``.

        Args:
            depth: z-depth in the optical frame (x right, y down, z forward), (H, W) [m].
            K: camera matrix, (3, 3) [px], pixel centres at integer coordinates.
            X_W_depth: world pose of the optical frame, (4, 4) [m].
            max_range_m: depths beyond this only clear space up to it [m]; default
                ``config.max_range_m``.
            clear_only: back-projected points that clear space up to them but mark nothing
                (the robot's own body); None: every point marks.
        """
        X = np.asarray(X_W_depth, dtype=np.float64)
        p_W = depth_points(depth, K, X, self.config.depth_max_width_px)
        self._insert_rays(
            X[:3, 3].copy(),
            p_W,
            self.config.max_range_m if max_range_m is None else max_range_m,
            None if clear_only is None else ~np.asarray(clear_only(p_W), dtype=bool),
        )

    def _insert_rays(
        self,
        origin: NDArray[np.float64],
        ends: NDArray[np.float64],
        max_range_m: float,
        marks: NDArray[np.bool_] | None = None,
    ) -> None:
        if len(ends) == 0:
            return
        res = self.resolution_m
        delta = ends - origin
        length = np.linalg.norm(delta, axis=1)
        ok = length > 1e-9
        delta, length, ends = delta[ok], length[ok], ends[ok]
        direction = delta / length[:, None]
        hit = length <= max_range_m
        if marks is not None:
            hit &= marks[ok]
        free_len = np.minimum(length, max_range_m)
        # Slab test: the part [t_in, t_out] of each ray inside the grid's box [m].
        g0 = (origin - self.origin) / res  # origin in voxel units, (3,)
        box = np.array(self.shape, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / direction
            ta = (0.0 - g0) * inv * res
            tb = (box - g0) * inv * res
        t_near = np.where(direction == 0, np.where((g0 >= 0) & (g0 < box), -np.inf, np.inf), ta)
        t_far = np.where(direction == 0, np.where((g0 >= 0) & (g0 < box), np.inf, -np.inf), tb)
        t_lo = np.minimum(t_near, t_far).max(axis=1)
        t_hi = np.maximum(t_near, t_far).min(axis=1)
        t_in = np.maximum(t_lo, 0.0)
        t_out = np.minimum(t_hi, free_len)

        # Hit voxels are read before the free-space pass and written after it, so a voxel
        # both passed through and hit counts as hit only.
        ijk_hit, inside = self.voxel_index(ends[hit])
        hit_lin = ijk_hit[inside] @ self._strides
        hit_before = self._flat[hit_lin]

        step = self.config.step_fraction * res
        span = t_out - t_in
        # Samples at t_in + (k + ½)·step for k < count, the last one before t_out [m].
        count = np.where(span > 0, np.ceil(span / step - 0.5), 0).astype(np.int64)
        total = int(count.sum())
        if total:
            # Per axis, sample k of ray i is at a_i + k·b_i in voxel units (float32). Inside the
            # box the coordinates are >= 0 up to rounding, so the truncating cast is a floor
            # and only the upper bound needs clipping.
            d_vox = (direction / res).astype(np.float32)  # (n, 3) [voxel/m]
            start = (g0 + (t_in + 0.5 * step)[:, None] * (direction / res)).astype(np.float32)
            first = (np.cumsum(count) - count).astype(np.float32)
            k = np.arange(total, dtype=np.float32) - np.repeat(first, count)
            lin = np.zeros(total, dtype=np.int32)
            for axis in range(3):
                c = np.repeat(d_vox[:, axis] * np.float32(step), count)
                c *= k
                c += np.repeat(start[:, axis], count)
                ci = c.astype(np.int32)
                np.minimum(ci, self.shape[axis] - 1, out=ci)
                if self._strides[axis] != 1:
                    ci *= np.int32(self._strides[axis])
                lin += ci
            values = self._flat[lin]
            values += self._l_miss
            self._flat[lin] = np.maximum(values, self._l_min)
        self._flat[hit_lin] = np.minimum(hit_before + self._l_hit, self._l_max)
