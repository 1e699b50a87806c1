"""Synthetic RGB-D frames of spheroid fruit, ray-cast analytically, for tests and benchmarks.

The colour image's masks and the depth image come from the same analytic surfaces, each through
its own imager's intrinsics and pose, with the D435i's depth noise when asked: ground truth for
the pose pipeline without the twin (perception imports no simulator). The twin's rendered frames
are :mod:`locoharv.sim.camera`'s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from locoharv.perception.camera_model import RgbdCameraModel
from locoharv.perception.shape_fit import unit_vector

__all__ = ["SyntheticFruit", "render_synthetic_fruit"]


@dataclass(frozen=True)
class SyntheticFruit:
    """A spheroid fruit for :func:`render_synthetic_fruit`.

    Attributes:
        center_color: centre in the colour optical frame, (3,) [m].
        axis_color: long (polar) axis direction, (3,).
        radius_m: equatorial radius [m].
        half_length_m: polar semi-axis [m].
    """

    center_color: tuple[float, float, float]
    axis_color: tuple[float, float, float] = (0.0, -1.0, 0.0)
    radius_m: float = 0.035
    half_length_m: float = 0.05


def _ray_spheroids(
    rays: NDArray[np.float64], fruits: Sequence[SyntheticFruit], X: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Nearest hit z-depth along rays (n, 3) with z = 1 in a frame F where the colour frame is
    at X (4, 4) = X_F_color; returns (z (n,), fruit index (n,), -1 = none)."""
    z_best = np.full(rays.shape[0], np.inf)
    idx = np.full(rays.shape[0], -1, dtype=np.int64)
    for i, f in enumerate(fruits):
        c = X[:3, :3] @ np.asarray(f.center_color, dtype=float) + X[:3, 3]
        a = np.asarray(X[:3, :3] @ unit_vector(f.axis_color), dtype=np.float64)
        Q = (np.eye(3) - np.outer(a, a)) / f.radius_m**2 + np.outer(a, a) / f.half_length_m**2
        # (t d − c)ᵀ Q (t d − c) = 1, with t the z-depth since d_z = 1.
        A = np.einsum("ij,jk,ik->i", rays, Q, rays)
        B = -2.0 * rays @ (Q @ c)
        C = float(c @ Q @ c) - 1.0
        disc = B * B - 4.0 * A * C
        hit = disc >= 0
        t = np.full(rays.shape[0], np.inf)
        t[hit] = (-B[hit] - np.sqrt(disc[hit])) / (2.0 * A[hit])
        t[t <= 0] = np.inf
        closer = t < z_best
        z_best[closer] = t[closer]
        idx[closer] = i
    return z_best, idx


def render_synthetic_fruit(
    camera: RgbdCameraModel,
    fruits: Sequence[SyntheticFruit],
    background_depth_m: float | None = None,
    rng: np.random.Generator | None = None,
    noise_scale: float = 1.0,
) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.bool_]]:
    """Ray-cast spheroid fruit (and an optional fronto-parallel background) analytically.

    For tests and the benchmark: the colour image's masks and the depth image come from the
    same analytic surfaces, through each imager's own intrinsics and pose.

    Args:
        camera: both imagers.
        fruits: the spheroids, in the colour frame.
        background_depth_m: z of a background plane in the depth frame [m] (None = no data).
        rng: when given, Gaussian depth noise σ = noise_scale · z² · 0.08 / (f_x · 0.05) [m]
            (the D435i's RMS error formula, subpixel 0.08 px, baseline 50 mm).
        noise_scale: multiplier of that σ [-].

    Returns:
        rgb (Hc, Wc, 3) uint8 (fruit green on grey), depth (Hd, Wd) float32 [m] in the depth
        frame, masks (k, Hc, Wc) bool (visible pixels of each fruit).
    """

    def rays(K: Any) -> NDArray[np.float64]:
        v, u = np.mgrid[0 : K.height, 0 : K.width]
        return np.column_stack(
            [((u - K.cx) / K.fx).ravel(), ((v - K.cy) / K.fy).ravel(), np.ones(u.size)]
        )

    eye = np.eye(4)
    _, idx_c = _ray_spheroids(rays(camera.color), fruits, eye)
    Hc, Wc = camera.color.shape
    idx_c = idx_c.reshape(Hc, Wc)
    masks = (
        np.stack([idx_c == i for i in range(len(fruits))])
        if fruits
        else np.zeros((0, Hc, Wc), bool)
    )
    X_depth_color = np.asarray(np.linalg.inv(camera.X_color_depth), dtype=np.float64)
    z_d, _ = _ray_spheroids(rays(camera.depth), fruits, X_depth_color)
    if background_depth_m is not None:
        z_d = np.minimum(z_d, background_depth_m)
    z_d[~np.isfinite(z_d)] = 0.0
    depth = z_d.reshape(camera.depth.shape)
    if rng is not None:
        sigma = noise_scale * depth**2 * 0.08 / (camera.depth.fx * 0.05)
        depth = np.where(depth > 0, depth + sigma * rng.standard_normal(depth.shape), 0.0)
    rgb = np.full((Hc, Wc, 3), 120, dtype=np.uint8)
    rgb[idx_c >= 0] = (40, 80, 30)
    return rgb, depth.astype(np.float32), masks
