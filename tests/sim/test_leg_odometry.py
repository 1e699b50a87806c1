"""The twin's leg odometry: exact without drift, and drifting by its configured 1σ figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from locoharv.robot.transforms import pose, rot_x, rot_z
from locoharv.sim.base import BaseConfig
from locoharv.sim.leg_odometry import LegOdometry


def _pose(x: float, y: float, yaw: float, z: float = 0.43, roll: float = 0.0) -> np.ndarray:
    return pose(rot_z(yaw) @ rot_x(roll), (x, y, z))


def _walk(legs: LegOdometry, n: int, step_m: float, turn_rad: float = 0.0) -> np.ndarray:
    """Walk ``n`` steps forward, turning ``turn_rad`` a step; the true poses, (n + 1, 4, 4)."""
    x = y = yaw = 0.0
    truth = [_pose(x, y, yaw)]
    for k in range(n):
        x += step_m * math.cos(yaw)
        y += step_m * math.sin(yaw)
        yaw += turn_rad
        truth.append(_pose(x, y, yaw, z=0.43 + 0.01 * math.sin(k), roll=0.01 * math.cos(k)))
        legs.update(truth[-1])
    return np.array(truth)


def test_without_drift_it_is_the_truth() -> None:
    legs = LegOdometry(_pose(0, 0, 0), 0.0, 0.0, np.random.default_rng(0))
    truth = _walk(legs, 60, 0.04, turn_rad=0.01)
    np.testing.assert_allclose(legs.pose(), truth[-1], atol=1e-12)
    assert legs.distance_m == pytest.approx(60 * 0.04)


def test_height_roll_and_pitch_are_measured_not_integrated() -> None:
    legs = LegOdometry(_pose(0, 0, 0), 0.05, 3.0, np.random.default_rng(1))
    truth = _walk(legs, 40, 0.05)
    X = legs.pose()
    assert X[2, 3] == pytest.approx(truth[-1][2, 3])
    # The gravity direction in the body frame (roll, pitch) is the true one.
    np.testing.assert_allclose(X[:3, :3].T @ [0, 0, 1], truth[-1][:3, :3].T @ [0, 0, 1], atol=1e-12)


def test_drift_has_the_configured_size() -> None:
    """3 m straight ahead: the along-track error is the scale error, 1σ = 2 % of 3 m."""
    cfg = BaseConfig()
    along, heading = [], []
    for seed in range(300):
        legs = LegOdometry(
            _pose(0, 0, 0),
            cfg.odometry_drift_fraction,
            cfg.odometry_yaw_drift_deg_per_m,
            np.random.default_rng(seed),
        )
        _walk(legs, 75, 0.04)
        X = legs.pose()
        along.append(X[0, 3] - 3.0)
        heading.append(math.degrees(math.atan2(X[1, 0], X[0, 0])))
    assert np.std(along) == pytest.approx(0.02 * 3.0, rel=0.2)
    assert abs(np.mean(along)) < 0.01
    assert np.std(heading) == pytest.approx(1.0 * 3.0, rel=0.2)


def test_negative_drift_is_refused() -> None:
    with pytest.raises(ValueError, match="drift"):
        LegOdometry(np.eye(4), -0.1, 1.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="drift"):
        BaseConfig(odometry_yaw_drift_deg_per_m=-1.0)
