"""SE(3)/SO(3) helpers: inverses invert, rotations compose, Euler angles and rotation vectors
round-trip, skew is the cross product, the SO(3) Jacobian matches finite differences."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from locoharv.robot.transforms import (
    cross,
    euler_zyx,
    inverse,
    matrix_from_quat,
    planar_pose,
    pose,
    quat_from_matrix,
    quat_from_rotvec,
    quat_from_rpy,
    rot_x,
    rot_y,
    rot_z,
    rotation_about_axis,
    rotation_angle,
    skew,
    so3_left_jacobian_inv,
    so3_log,
    vee,
)

HYP = settings(derandomize=True, database=None, deadline=None, max_examples=200)

_angle = st.floats(-math.pi, math.pi)
_vec = st.tuples(*(st.floats(-2.0, 2.0),) * 3).map(np.array)
# Rotation vectors strictly inside the ball of radius π, where the log is unique.
_rotvec = st.tuples(_vec, st.floats(0.0, math.pi - 1e-3)).map(
    lambda v: v[0] / max(np.linalg.norm(v[0]), 1e-9) * v[1]
)


def _rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def _exp(w: np.ndarray) -> np.ndarray:
    """exp([w]×) by Rodrigues' formula, independent of the module under test."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]) / th
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


@HYP
@given(yaw=_angle, pitch=_angle, roll=_angle, p=_vec)
def test_inverse_times_pose_is_the_identity(yaw, pitch, roll, p) -> None:
    X = pose(_rotation(yaw, pitch, roll), p)
    np.testing.assert_allclose(inverse(X) @ X, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(X @ inverse(X), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(inverse(X), np.linalg.inv(X), atol=1e-12)


def test_pose_is_homogeneous_and_broadcasts() -> None:
    rng = np.random.default_rng(0)
    R = rotation_about_axis(2, rng.uniform(-3, 3, (5, 2)))  # (5, 2, 3, 3)
    p = rng.normal(size=(5, 2, 3))
    X = pose(R, p)
    assert X.shape == (5, 2, 4, 4)
    np.testing.assert_array_equal(X[..., :3, :3], R)
    np.testing.assert_array_equal(X[..., :3, 3], p)
    np.testing.assert_array_equal(X[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (5, 2, 4)))
    np.testing.assert_array_equal(pose(np.eye(3), (1.0, 2.0, 3.0))[:3, 3], [1.0, 2.0, 3.0])


@HYP
@given(a=_angle, b=_angle)
def test_principal_rotations_compose_by_adding_angles(a, b) -> None:
    for rot in (rot_x, rot_y, rot_z):
        np.testing.assert_allclose(rot(a) @ rot(b), rot(a + b), atol=1e-12)
        np.testing.assert_allclose(rot(a).T, rot(-a), atol=1e-15)


@HYP
@given(a=_angle)
def test_scalar_and_batched_principal_rotations_agree(a) -> None:
    for k, rot in enumerate((rot_x, rot_y, rot_z)):
        R = rot(a)
        np.testing.assert_allclose(R, rotation_about_axis(k, a), atol=1e-15)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(R) - 1.0) < 1e-12
        # The axis itself does not move.
        np.testing.assert_allclose(R[:, k], np.eye(3)[k], atol=0.0)


def test_batched_rotation_about_axis_is_a_rotation() -> None:
    angles = np.random.default_rng(5).uniform(-np.pi, np.pi, 50)
    for k in range(3):
        R = rotation_about_axis(k, angles)
        assert R.shape == (50, 3, 3)
        np.testing.assert_allclose(
            R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
        )
        np.testing.assert_allclose(np.linalg.det(R), 1.0)


@HYP
@given(
    yaw=_angle,
    pitch=st.floats(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3),
    roll=_angle,
)
def test_euler_zyx_round_trips(yaw, pitch, roll) -> None:
    y, p, r = euler_zyx(_rotation(yaw, pitch, roll))
    assert abs(math.remainder(y - yaw, 2 * math.pi)) < 1e-9
    assert abs(p - pitch) < 1e-9
    assert abs(math.remainder(r - roll, 2 * math.pi)) < 1e-9


@HYP
@given(x=st.floats(-5, 5), y=st.floats(-5, 5), z=st.floats(-1, 1), yaw=_angle)
def test_planar_pose_reads_back_a_heading(x, y, z, yaw) -> None:
    X = pose(rot_z(yaw), (x, y, z))
    px, py, pyaw = planar_pose(X)
    assert (px, py) == (x, y)
    assert abs(math.remainder(pyaw - yaw, 2 * math.pi)) < 1e-12
    assert pyaw == euler_zyx(X[:3, :3])[0]


@HYP
@given(a=_vec, b=_vec)
def test_skew_is_the_cross_product(a, b) -> None:
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-12)
    np.testing.assert_allclose(cross(a, b), np.cross(a, b), atol=1e-12)
    np.testing.assert_array_equal(skew(a), -skew(a).T)
    np.testing.assert_allclose(vee(skew(a)), 2.0 * a, atol=0.0)


@HYP
@given(w=_rotvec)
def test_so3_log_inverts_the_exponential(w) -> None:
    R = _exp(w)
    np.testing.assert_allclose(so3_log(R), w, atol=1e-9)
    assert abs(float(rotation_angle(R)) - float(np.linalg.norm(w))) < 1e-9


def test_so3_log_near_zero_and_near_pi() -> None:
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    for th in (0.0, 1e-9, 1e-7, math.pi - 1e-7, math.pi):
        w = so3_log(_exp(th * axis))
        assert abs(float(np.linalg.norm(w)) - th) < 1e-6
        if th > 1e-8:
            # The axis, up to sign at π (θa and −θa are the same rotation there).
            assert abs(abs(float(w @ axis)) / np.linalg.norm(w) - 1.0) < 1e-6


def test_rotation_angle_is_batched() -> None:
    angles = np.array([0.0, 0.3, 1.0, math.pi])
    np.testing.assert_allclose(rotation_angle(rotation_about_axis(1, angles)), angles, atol=1e-12)


@HYP
@given(w=_rotvec, omega=_vec)
def test_left_jacobian_inverse_matches_finite_differences(w, omega) -> None:
    # log(exp(h ω) R) = log R + h J_l⁻¹(log R) ω + O(h²).
    if np.linalg.norm(w) > math.pi - 0.05:
        w = w * ((math.pi - 0.05) / np.linalg.norm(w))
    R = _exp(w)
    e = so3_log(R)
    h = 1e-6
    numeric = (so3_log(_exp(h * omega) @ R) - so3_log(_exp(-h * omega) @ R)) / (2 * h)
    np.testing.assert_allclose(so3_left_jacobian_inv(e) @ omega, numeric, atol=1e-5)


@HYP
@given(yaw=_angle, pitch=_angle, roll=_angle)
def test_quaternions_round_trip(yaw, pitch, roll) -> None:
    R = _rotation(yaw, pitch, roll)
    q = quat_from_rpy(roll, pitch, yaw)
    np.testing.assert_array_equal(q, quat_from_matrix(R))
    assert abs(float(np.linalg.norm(q)) - 1.0) < 1e-12
    np.testing.assert_allclose(matrix_from_quat(q), R, atol=1e-12)


@HYP
@given(w=_rotvec)
def test_quat_from_rotvec_is_the_exponential(w) -> None:
    q = quat_from_rotvec(w)
    th = float(np.linalg.norm(w))
    assert abs(q[0] - math.cos(th / 2)) < 1e-12
    np.testing.assert_allclose(matrix_from_quat(q), _exp(w), atol=1e-12)


def test_quat_from_rotvec_of_zero_is_the_identity() -> None:
    np.testing.assert_array_equal(quat_from_rotvec(np.zeros(3)), [1.0, 0.0, 0.0, 0.0])
