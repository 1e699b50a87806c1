"""Shape fits of one fruit's point cloud: a PCA oriented bounding box, a surface of revolution.

The pose pipeline (:mod:`locoharv.perception.pose`) fits both to each fruit's cluster: the box
gives the orientation (its long axis, signed up) and the extents, the surface of revolution
(:func:`fit_axisymmetric`) the corrected centre and axis; :func:`ray_shift_center` is the
fallback centre. All work in the points' own frame (the colour optical frame in the pipeline).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from locoharv.errors import ConfigError
from locoharv.robot.transforms import cross

__all__ = [
    "OrientedBox",
    "fit_axisymmetric",
    "oriented_bounding_box",
    "ray_shift_center",
    "unit_vector",
]

Vec3 = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class OrientedBox:
    """A PCA oriented bounding box.

    Attributes:
        center: box centre (midpoint of the extents), (3,) [m].
        R: box axes as columns (x, y, z) in the points' frame, (3, 3); z = long axis.
        extents: full side lengths along (x, y, z), (3,) [m].
    """

    center: Vec3
    R: NDArray[np.float64]
    extents: Vec3


def unit_vector(v: NDArray[np.floating] | Sequence[float]) -> Vec3:
    """v / |v| as float64.

    Raises:
        ConfigError: v is zero or not finite.
    """
    u: Vec3 = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(u))
    if not n > 0 or not math.isfinite(n):
        raise ConfigError(f"cannot normalise the vector {u.tolist()}")
    return u / n


def _percentiles(x: NDArray[np.float64], q: Sequence[float]) -> list[float]:
    """``np.percentile(x, q)`` (linear interpolation) from one partial sort, not a full one."""
    n = x.shape[0]
    pos = [min(max(qi, 0.0), 100.0) / 100.0 * (n - 1) for qi in q]
    lo = [math.floor(p) for p in pos]
    kth = sorted({i for j in lo for i in (j, min(j + 1, n - 1))})
    part = np.partition(x, kth)
    out = []
    for p, j in zip(pos, lo):
        a, b = float(part[j]), float(part[min(j + 1, n - 1)])
        out.append(a + (b - a) * (p - j))
    return out


def _basis(axis: Vec3) -> tuple[Vec3, Vec3]:
    """Two unit vectors completing ``axis`` to a right-handed orthonormal basis."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = unit_vector(cross(axis, helper))
    return e1, cross(axis, e1)


def oriented_bounding_box(
    points: NDArray[np.floating], up: NDArray[np.floating] | None = None
) -> OrientedBox:
    """PCA oriented bounding box of a point cloud.

    The principal axes are the eigenvectors of the points' covariance, by decreasing variance;
    the box's z is the first (the long axis), signed so that z·up ≥ 0; x is the second, signed
    toward +x of the points' frame (image right in an optical frame); y = z × x. The extents are
    the points' ranges along those axes and the centre is their midpoint.

    Args:
        points: (n, 3) points [m], n ≥ 3.
        up: direction that counts as "up" in the points' frame (default: −y, the image top of
            an optical frame).

    Returns:
        The box.

    Raises:
        ConfigError: fewer than 3 points.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] < 3:
        raise ConfigError(f"an oriented box needs at least 3 points, got {P.shape[0]}")
    up_v = np.array([0.0, -1.0, 0.0]) if up is None else unit_vector(up)
    mean = P.mean(axis=0)
    D = P - mean
    _, vecs = np.linalg.eigh(np.einsum("ni,nj->ij", D, D))  # ascending eigenvalues
    z = vecs[:, 2] * (1.0 if vecs[:, 2] @ up_v >= 0 else -1.0)
    x = vecs[:, 1] * (1.0 if vecs[0, 1] >= 0 else -1.0)
    R = np.column_stack([x, cross(z, x), z])
    local = D @ R  # (n, 3)
    lo, hi = local.min(axis=0), local.max(axis=0)
    return OrientedBox(center=mean + R @ (0.5 * (lo + hi)), R=R, extents=hi - lo)


def fit_axisymmetric(
    points: NDArray[np.floating],
    axis: NDArray[np.floating],
    slice_m: float = 0.01,
    end_percentile: float = 0.5,
    iterations: int = 3,
) -> tuple[Vec3, Vec3, float, float]:
    """Fit a surface of revolution (circles across a common, possibly tilted, axis).

    With the axis direction a and a point c on it, each point P has an axial coordinate
    s = (P − c)·a and a 2-D position q in the plane across a. On a surface of revolution
    |q − (c₀ + s c₁)|² = r(s)², with c₀ + s c₁ the axis' offset (c₁ its tilt). Expanding,
    |q|² = 2 q·c₀ + 2 s q·c₁ + e_k, e_k = r_k² − |c(s)|² per slice k of ``slice_m``: linear in
    (c₀, c₁, e₁…e_K), solved by least squares; c and a are then moved by (c₀, c₁) and the fit
    repeated (``iterations`` times), so |c(s)|² becomes negligible within a slice. The
    algebraic (Kåsa) circle fit is unbiased enough here: a fruit seen from outside shows about
    half of each circle.

    Args:
        points: (n, 3) points on the visible surface [m], n ≥ 10.
        axis: initial axis direction (e.g. the OBB's long axis), (3,).
        slice_m: slice thickness along the axis [m].
        end_percentile: the visible ends are the ``end_percentile`` and 100 − ``end_percentile``
            percentiles of s [%].
        iterations: refits.

    Returns:
        (centre (3,) [m], axis (3,) unit with the input's sign, largest slice radius [m],
        half the visible length [m]). The centre is the axis point midway between the ends.

    Raises:
        ConfigError: too few points or a degenerate system.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] < 10:
        raise ConfigError(f"an axisymmetric fit needs at least 10 points, got {P.shape[0]}")
    a0 = unit_vector(axis)
    a = a0.copy()
    c = P.mean(axis=0)
    radii = np.zeros(0)
    for _ in range(iterations):
        e1, e2 = _basis(a)
        L = (P - c) @ np.column_stack([a, e1, e2])  # (n, 3): axial s, then q across
        s, q = L[:, 0], L[:, 1:]
        s_lo, s_hi = _percentiles(s, (end_percentile, 100.0 - end_percentile))
        n_slices = int(np.clip(np.ceil((s_hi - s_lo) / slice_m), 1, 30))
        k = ((s - s_lo) * (n_slices / max(s_hi - s_lo, 1e-9))).astype(np.int64)
        np.clip(k, 0, n_slices - 1, out=k)
        Fb = np.empty((P.shape[0], 5))  # columns: F (n, 4) = [2q, 2sq], then b = |q|²
        np.multiply(q, 2.0, out=Fb[:, 0:2])
        np.multiply(Fb[:, 0:2], s[:, None], out=Fb[:, 2:4])
        Fb[:, 4] = np.einsum("ij,ij->i", q, q)
        # Eliminating the per-slice constants e_k is the same as removing each slice's mean
        # from F and b; the remaining 4 × 4 normal equations need no LAPACK least squares
        # (whose threads stall on a busy 2-core machine).
        counts = np.bincount(k, minlength=n_slices).astype(np.float64)
        used = counts > 0
        inv_n = np.where(used, 1.0 / np.maximum(counts, 1.0), 0.0)
        means = np.column_stack(
            [np.bincount(k, Fb[:, j], minlength=n_slices) * inv_n for j in range(5)]
        )  # (n_slices, 5)
        Fbc = Fb - means[k]
        M = Fbc.T @ Fbc  # (5, 5): the normal matrix N = M[:4, :4] and right side M[:4, 4]
        N = M[:4, :4]
        eig = np.linalg.eigvalsh(N)  # ascending; N is symmetric positive semi-definite
        if not eig[0] > 1e-12 * eig[-1]:
            raise ConfigError("axisymmetric fit: degenerate points (ill-conditioned)")
        sol = np.linalg.solve(N, M[:4, 4])
        F_mean, b_mean = means[:, :4], means[:, 4]
        c0, c1 = sol[0:2], sol[2:4]
        e = b_mean[used] - F_mean[used] @ sol  # r_k² − |c(s)|² per used slice
        c = c + c0[0] * e1 + c0[1] * e2
        a = unit_vector(a + c1[0] * e1 + c1[1] * e2)
        radii = np.sqrt(np.maximum(e + float(c0 @ c0), 0.0))
    a = a if a @ a0 >= 0 else -a
    s = (P - c) @ a
    s_lo, s_hi = _percentiles(s, (end_percentile, 100.0 - end_percentile))
    center = c + 0.5 * (s_lo + s_hi) * a
    return center, a, float(radii.max(initial=0.0)), 0.5 * float(s_hi - s_lo)


def ray_shift_center(points: Vec3, box: OrientedBox, front_percentile: float = 2.0) -> Vec3:
    """The box centre moved along the viewing ray to one radius behind the front surface.

    With v = c / |c| the ray through the box centre c (the camera at the origin), r half the
    box's x width and d_front the ``front_percentile`` of the points' distances p·v, the centre
    is c + (d_front + r − c·v) v.

    Args:
        points: (n, 3) points of the fruit's visible surface [m].
        box: their oriented bounding box.
        front_percentile: where the front surface is among the distances along v [%].

    Returns:
        The centre, (3,) [m].
    """
    v = unit_vector(box.center)
    radius = 0.5 * float(box.extents[0])
    front = _percentiles(points @ v, (front_percentile,))[0]
    return box.center + (front + radius - float(box.center @ v)) * v
