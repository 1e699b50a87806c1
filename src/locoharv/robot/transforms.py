"""Rigid transforms: SE(3) poses, SO(3) rotations and quaternions, the one copy every layer uses.

Conventions, the same everywhere in LocoHarv:

- A pose X_AB is the 4×4 homogeneous matrix of frame B in frame A (Drake's monogram): a point
  with coordinates p_B in B has p_A = R_AB p_B + p_AB in A, and X_AC = X_AB X_BC.
- Rotations are 3×3 matrices acting on column vectors; angles are in [rad], lengths in [m].
- Quaternions are (w, x, y, z), MuJoCo's order, unit length.
- Euler angles are Z-Y-X (yaw, pitch, roll): R = R_z(yaw) R_y(pitch) R_x(roll), the body's
  heading first, then its pitch and roll about the rotated axes.

The scalar helpers (``rot_x``, ``cross``, ...) use ``math`` and build small arrays from literals:
the solvers and the physics loop call them once per step, where NumPy's per-call overhead
dominates. The batched ones
(``rotation_about_axis``, ``pose``, ``vee``, ``rotation_angle``) broadcast over leading
dimensions. This module sits at the bottom of the package: it imports no other part of LocoHarv.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "cross",
    "euler_zyx",
    "inverse",
    "matrix_from_quat",
    "planar_pose",
    "pose",
    "quat_from_matrix",
    "quat_from_rotvec",
    "quat_from_rpy",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_about_axis",
    "rotation_angle",
    "skew",
    "so3_left_jacobian_inv",
    "so3_log",
    "vee",
]

FloatArray = NDArray[np.float64]


# --- poses ------------------------------------------------------------------------------------


def pose(R_AB: ArrayLike, p_AB: ArrayLike) -> FloatArray:
    """The homogeneous pose X_AB from its rotation and translation.

        X_AB = [[R_AB, p_AB], [0, 1]]

    Args:
        R_AB: rotation of B in A, shape ``(..., 3, 3)``.
        p_AB: origin of B in A [m], shape ``(..., 3)`` (or broadcastable to it).

    Returns:
        X_AB, shape ``(..., 4, 4)``.
    """
    R = np.asarray(R_AB, dtype=float)
    X = np.zeros((*R.shape[:-2], 4, 4))
    X[..., :3, :3] = R
    X[..., :3, 3] = p_AB
    X[..., 3, 3] = 1.0
    return X


def inverse(X_AB: FloatArray) -> FloatArray:
    """The rigid inverse X_BA = X_AB⁻¹ of one pose, without a general matrix inverse.

        X_BA = [[R_ABᵀ, −R_ABᵀ p_AB], [0, 1]]

    Args:
        X_AB: pose of B in A, shape ``(4, 4)`` [m].

    Returns:
        X_BA, shape ``(4, 4)`` [m].
    """
    X_BA = np.eye(4)
    X_BA[:3, :3] = X_AB[:3, :3].T
    X_BA[:3, 3] = -X_AB[:3, :3].T @ X_AB[:3, 3]
    return X_BA


def planar_pose(X_WB: ArrayLike) -> tuple[float, float, float]:
    """The planar part (x [m], y [m], yaw [rad]) of a pose, yaw about the world z axis.

        yaw = atan2(R₁₀, R₀₀)

    which is the Z-Y-X yaw of :func:`euler_zyx` (the heading of the body's x axis).

    Args:
        X_WB: pose of B in the world W, shape ``(4, 4)`` [m].
    """
    X = np.asarray(X_WB, dtype=float)
    return float(X[0, 3]), float(X[1, 3]), math.atan2(float(X[1, 0]), float(X[0, 0]))


# --- rotations --------------------------------------------------------------------------------


def rot_x(angle: float) -> FloatArray:
    """Rotation about x by ``angle`` [rad]: [[1, 0, 0], [0, c, −s], [0, s, c]], shape ``(3, 3)``."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> FloatArray:
    """Rotation about y by ``angle`` [rad]: [[c, 0, s], [0, 1, 0], [−s, 0, c]], shape ``(3, 3)``."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> FloatArray:
    """Rotation about z by ``angle`` [rad]: [[c, −s, 0], [s, c, 0], [0, 0, 1]], shape ``(3, 3)``."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_about_axis(k: int, angle: ArrayLike) -> FloatArray:
    """Rotation matrices about principal axis ``k`` (0 = x, 1 = y, 2 = z) by ``angle`` [rad].

    With i = k + 1 and j = k + 2 (mod 3): R_kk = 1, R_ii = R_jj = cos a, R_ji = −R_ij = sin a;
    for one angle this is ``rot_x``, ``rot_y`` or ``rot_z``.

    Args:
        k: the axis, 0, 1 or 2.
        angle: angles [rad], any shape.

    Returns:
        Array of shape ``angle.shape + (3, 3)``.
    """
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((*angle.shape, 3, 3))
    i, j = (k + 1) % 3, (k + 2) % 3
    R[..., k, k] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def euler_zyx(R: FloatArray) -> tuple[float, float, float]:
    """Z-Y-X Euler angles (yaw, pitch, roll) [rad] of R = R_z(yaw) R_y(pitch) R_x(roll).

        yaw = atan2(R₁₀, R₀₀),   pitch = asin(−R₂₀),   roll = atan2(R₂₁, R₂₂)

    with pitch in [−π/2, π/2] (−R₂₀ clipped to [−1, 1] against rounding).

    Args:
        R: rotation matrix, shape ``(3, 3)``.
    """
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    return math.atan2(R[1, 0], R[0, 0]), pitch, math.atan2(R[2, 1], R[2, 2])


def cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """a × b of two 3-vectors, shape ``(3,)``, in scalar arithmetic.

    ``np.cross`` costs tens of µs a call in its axis handling; this is the same product,
    [a₁b₂ − a₂b₁, a₂b₀ − a₀b₂, a₀b₁ − a₁b₀].
    """
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def skew(v: FloatArray) -> FloatArray:
    """The cross-product matrix [v]× of a 3-vector: [v]× b = v × b, shape ``(3, 3)``.

    [v]× = [[0, −v₂, v₁], [v₂, 0, −v₀], [−v₁, v₀, 0]]
    """
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vee(M: FloatArray) -> FloatArray:
    """(M₂₁ − M₁₂, M₀₂ − M₂₀, M₁₀ − M₀₁) of 3×3 matrices ``(..., 3, 3)``, shape ``(..., 3)``.

    For a skew-symmetric M = [v]× this is 2v; for a rotation R = exp([θa]×) it is 2 sin θ · a.
    """
    return np.stack(
        [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]],
        axis=-1,
    )


def rotation_angle(R: FloatArray) -> FloatArray:
    """Rotation angles θ ∈ [0, π] of rotation matrices ``(..., 3, 3)`` [rad], shape ``(...)``.

        θ = atan2(|vee(R)| / 2, (tr R − 1) / 2)

    accurate near 0 and π, where arccos((tr R − 1)/2) loses half its digits.
    """
    tr = np.trace(R, axis1=-2, axis2=-1)
    return np.arctan2(0.5 * np.linalg.norm(vee(R), axis=-1), 0.5 * (tr - 1.0))


def so3_log(R: FloatArray) -> FloatArray:
    """The rotation vector θa of one rotation matrix, R = exp([θa]×) [rad], shape ``(3,)``.

    θa = θ / sin θ · vee(R) / 2 away from 0 and π (its series 1 + θ²/6 near 0); near π the axis
    comes from the symmetric part, (R + I) / 2 ≈ a aᵀ, signed by vee(R).

    Args:
        R: rotation matrix, shape ``(3, 3)``.
    """
    th = float(rotation_angle(R))
    w = 0.5 * vee(R)
    if th < 1e-6:
        return w * (1.0 + th * th / 6.0)
    if th < math.pi - 1e-6:
        return w * (th / math.sin(th))
    # Near π: the axis from the symmetric part, R + I ≈ 2 a aᵀ.
    B = 0.5 * (R + np.eye(3))
    k = int(np.argmax(np.diag(B)))
    a = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
    if float(a @ w) < 0:
        a = -a
    return th * a


def so3_left_jacobian_inv(e: FloatArray) -> FloatArray:
    """The inverse left Jacobian of SO(3) at the rotation vector e (θ = |e|), shape ``(3, 3)``.

        J_l⁻¹(e) = I − ½[e]× + (1/θ² − (1 + cos θ)/(2θ sin θ)) [e]×²

    the coefficient tending to 1/12 + θ²/720 as θ → 0. It maps a rotation's angular velocity
    (in the fixed frame) to the rate of its rotation vector: ė = J_l⁻¹(e) ω.

    Args:
        e: rotation vector [rad], shape ``(3,)``, θ < π.
    """
    th = float(np.linalg.norm(e))
    E = skew(e)
    if th < 1e-4:
        coef = 1.0 / 12.0 + th * th / 720.0
    else:
        coef = 1.0 / (th * th) - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    return np.eye(3) - 0.5 * E + coef * (E @ E)


# --- quaternions ------------------------------------------------------------------------------


def quat_from_matrix(R: FloatArray) -> FloatArray:
    """Unit quaternion (w, x, y, z) of a rotation matrix ``(3, 3)`` (MuJoCo's ``mju_mat2Quat``)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R.flatten())
    return quat


def matrix_from_quat(quat: ArrayLike) -> FloatArray:
    """Rotation matrix ``(3, 3)`` of a unit quaternion (w, x, y, z) (``mju_quat2Mat``)."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Quaternion (w, x, y, z) of R = R_z(yaw) R_y(pitch) R_x(roll), angles in [rad]."""
    return quat_from_matrix(rot_z(yaw) @ rot_y(pitch) @ rot_x(roll))


def quat_from_rotvec(rotvec: FloatArray) -> FloatArray:
    """Quaternion (w, x, y, z) of the rotation vector θa [rad]: the exponential map.

    q = (cos(θ/2), sin(θ/2) a),   θ = |rotvec|,   the identity (1, 0, 0, 0) for θ = 0.
    """
    q = np.empty(4)
    angle = float(np.linalg.norm(rotvec))
    if angle > 0.0:
        mujoco.mju_axisAngle2Quat(q, rotvec / angle, angle)
    else:
        q[:] = (1.0, 0.0, 0.0, 0.0)
    return q
