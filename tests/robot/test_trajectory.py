"""Time parameterisation: limits hold at fine sampling, the path is followed, formats round-trip."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from locoharv.robot import dual_arm_constants as dac
from locoharv.robot import spot_constants as sc
from locoharv.robot.trajectory import JointTrajectory, time_parameterize

FINE_DT_S = 1e-3
REL_TOL = 1e-6


@st.composite
def _problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    dof = draw(st.integers(1, 6))
    m = draw(st.integers(1, 6))
    q = st.floats(-3.0, 3.0)
    path = np.array([[draw(q) for _ in range(dof)] for _ in range(m)])
    if m > 2 and draw(st.booleans()):  # a collinear midpoint, merged away
        path[1] = 0.5 * (path[0] + path[2])
    vel = np.array([draw(st.floats(0.1, 10.0)) for _ in range(dof)])
    acc = np.array([draw(st.floats(0.5, 50.0)) for _ in range(dof)])
    return path, vel, acc


def _fine(traj: JointTrajectory) -> np.ndarray:
    return np.linspace(
        traj.times[0], traj.times[-1], max(2, math.ceil(traj.duration / FINE_DT_S) + 1)
    )


def _distance_to_path(q: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each row of q to the polyline through path [rad]."""
    if len(path) == 1:
        return np.linalg.norm(q - path[0], axis=1)
    d = np.full(len(q), np.inf)
    for a, b in itertools.pairwise(path):
        ab = b - a
        s = np.clip(((q - a) @ ab) / max(float(ab @ ab), 1e-300), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(q - (a + s[:, None] * ab), axis=1))
    return d


@settings(derandomize=True, database=None, max_examples=150, deadline=None)
@given(problem=_problems())
def test_limits_hold_and_the_path_is_followed(problem) -> None:
    path, vel, acc = problem
    traj = time_parameterize(path, vel, acc)
    t = _fine(traj)
    q, v = traj.at(t), traj.velocity_at(t)
    assert np.all(np.abs(v) <= vel * (1 + REL_TOL))
    assert np.all(np.abs(traj.velocities) <= vel * (1 + REL_TOL))
    if len(t) > 2:
        a = np.diff(v, axis=0) / np.diff(t)[:, None]
        assert np.all(np.abs(a) <= acc * (1 + REL_TOL) + 1e-9)
        # Velocities are the derivative of the positions (trapezoid rule: O(a·dt) at the kinks).
        fd = np.diff(q, axis=0) / np.diff(t)[:, None]
        np.testing.assert_allclose(
            fd, 0.5 * (v[1:] + v[:-1]), rtol=0, atol=acc.max() * FINE_DT_S + 1e-9
        )
    assert np.all(_distance_to_path(q, path) <= 1e-9)
    np.testing.assert_allclose(traj.at(traj.times[0]), path[0], atol=1e-12)
    np.testing.assert_allclose(traj.at(traj.times[-1]), path[-1], atol=1e-12)
    np.testing.assert_array_equal(traj.velocities[[0, -1]], 0.0)


@settings(derandomize=True, database=None, max_examples=60, deadline=None)
@given(problem=_problems())
def test_the_10hz_stream_keeps_the_limits(problem) -> None:
    path, vel, acc = problem
    traj = time_parameterize(path, vel, acc)
    cmd = traj.sample()
    dt = np.diff(cmd.times)
    assert np.all(dt <= 0.1 + 1e-9) and np.all(dt[:-1] >= 0.1 - 1e-9)
    assert cmd.times[0] == traj.times[0] and cmd.times[-1] == pytest.approx(traj.times[-1])
    np.testing.assert_allclose(cmd.positions, traj.at(cmd.times), atol=1e-12)
    assert np.all(np.abs(cmd.velocities) <= vel * (1 + REL_TOL))
    # The mean speed between two commands is an average of speeds within the limit.
    assert np.all(np.abs(np.diff(cmd.positions, axis=0)) <= vel * dt[:, None] * (1 + REL_TOL))
    np.testing.assert_allclose(cmd.positions[-1], path[-1], atol=1e-12)


def test_one_segment_is_time_optimal() -> None:
    # Trapezoid: 2 rad at 1 rad/s and 2 rad/s²: 0.5 s up, 1.5 s cruise, 0.5 s down.
    traj = time_parameterize([[0.0], [2.0]], [1.0], [2.0])
    assert traj.duration == pytest.approx(2.5)
    # Triangle: 0.5 rad at 10 rad/s, 2 rad/s²: 2·sqrt(0.5/2) s.
    traj = time_parameterize([[0.0], [0.5]], [10.0], [2.0])
    assert traj.duration == pytest.approx(1.0)
    # The slowest joint sets the pace; the others are synchronised on the same line.
    traj = time_parameterize([[0.0, 0.0], [2.0, 1.0]], [1.0, 1.0], [2.0, 2.0])
    assert traj.duration == pytest.approx(2.5)


def test_collinear_waypoints_do_not_stop_the_arm() -> None:
    straight = time_parameterize([[0.0], [1.0], [2.0]], [1.0], [2.0])
    direct = time_parameterize([[0.0], [2.0]], [1.0], [2.0])
    assert straight.duration == pytest.approx(direct.duration)
    corner = time_parameterize([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], [1.0, 1.0], [2.0, 2.0])
    assert np.any(np.all(corner.velocities == 0.0, axis=1)[1:-1])  # it stops at the corner


def test_robot_limits_from_the_constants() -> None:
    small = time_parameterize(
        [dac.RIGHT_ARM.folded, dac.RIGHT_ARM.extended],
        dac.SERVO.max_speed,
        dac.SERVO_MAX_ACCEL_RAD_S2,
        joint_names=tuple(j.name for j in dac.RIGHT_ARM.joints),
    )
    assert np.max(np.abs(small.velocities)) == pytest.approx(dac.SERVO.max_speed)
    spot_vel = [j.velocity for j in sc.ARM_JOINTS]
    spot = time_parameterize(
        [sc.ARM_STOW_Q, sc.ARM_READY_Q],
        spot_vel,
        sc.ARM_JOINT_ACCEL_LIMITS_RAD_S2,
        joint_names=sc.ARM_JOINT_NAMES,
    )
    assert spot.joint_names == sc.ARM_JOINT_NAMES
    assert np.all(np.abs(spot.velocity_at(_fine(spot))) <= np.array(spot_vel) * (1 + REL_TOL))


def test_a_slowed_trajectory_follows_the_same_path() -> None:
    traj = time_parameterize([[0.0, 0.0], [1.0, -0.5], [1.5, 0.5]], [2.0, 2.0], [5.0, 5.0], t0=3.0)
    slow = traj.slowed(2.0)
    assert slow.times[0] == traj.times[0] and slow.duration == pytest.approx(2.0 * traj.duration)
    t = traj.times[0] + np.linspace(0.0, traj.duration, 50)
    np.testing.assert_allclose(slow.at(3.0 + 2.0 * (t - 3.0)), traj.at(t), atol=1e-12)
    np.testing.assert_allclose(slow.velocity_at(3.0 + 2.0 * (t - 3.0)), traj.velocity_at(t) / 2.0)
    with pytest.raises(ValueError, match=">= 1"):
        traj.slowed(0.5)


def test_single_waypoint_is_a_hold() -> None:
    traj = time_parameterize([[0.1, 0.2]], [1.0, 1.0], [1.0, 1.0])
    assert traj.duration == 0.0
    np.testing.assert_array_equal(traj.at(5.0), [0.1, 0.2])
    assert traj.sample().times.tolist() == [0.0]


def test_json_and_csv(tmp_path: Path) -> None:
    traj = time_parameterize(
        [[0.0, 0.0], [1.0, -0.5], [0.2, 0.3]],
        [2.0, 2.0],
        [5.0, 5.0],
        joint_names=("a", "b"),
        t0=1.5,
    )
    back = JointTrajectory.from_json(traj.to_json())
    assert back.joint_names == ("a", "b")
    np.testing.assert_array_equal(back.times, traj.times)
    np.testing.assert_array_equal(back.positions, traj.positions)
    np.testing.assert_array_equal(back.velocities, traj.velocities)
    path = tmp_path / "traj.csv"
    traj.sample().to_csv(path)
    lines = path.read_text().splitlines()
    assert lines[0] == "time,a,b,a_vel,b_vel"
    rows = np.loadtxt(path, delimiter=",", skiprows=1)
    np.testing.assert_allclose(rows[:, 0], traj.sample().times, atol=1e-9)


@pytest.mark.parametrize(
    ("times", "positions"),
    [([0.0, 0.0], [[0.0], [1.0]]), ([0.0, 1.0], [[0.0]]), ([], np.zeros((0, 1)))],
)
def test_malformed_trajectories_are_rejected(times, positions) -> None:
    with pytest.raises(ValueError):
        JointTrajectory(("a",), np.array(times), np.array(positions), np.zeros_like(positions))


def test_bad_limits_are_rejected() -> None:
    with pytest.raises(ValueError, match="positive"):
        time_parameterize([[0.0], [1.0]], [0.0], [1.0])
