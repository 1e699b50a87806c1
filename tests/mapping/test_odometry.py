"""LiDAR odometry on the twin, the point-cloud map, and the absolute trajectory error."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import mujoco
import numpy as np
import pytest

from locoharv.errors import ConfigError, UnknownNameError
from locoharv.mapping import (
    LidarOdometry,
    OdometryConfig,
    PointCloudMap,
    absolute_trajectory_error,
    lidar_mount_pose,
)
from locoharv.mapping.odometry import ground_mask
from locoharv.sim.leg_odometry import LegOdometry

SCAN_PERIOD_S = 0.1  # the LiDAR's 10 Hz
DRIVE_S = 8.0


@dataclass
class Drive:
    points: list[np.ndarray]  # per scan, (N, 3) in the sensor frame [m]
    times: np.ndarray  # (n,) [s]
    X_W_sensor: np.ndarray  # (n, 4, 4) truth [m]
    X_W_body: np.ndarray  # (n, 4, 4) truth [m]


def _command(t: float) -> tuple[float, float, float]:
    """Forward at 0.45 m/s, turning left at 0.2 rad/s from 1.5 s to 5.5 s (0.8 rad)."""
    return 0.45, 0.0, (0.2 if 1.5 <= t < 5.5 else 0.0)


@pytest.fixture(scope="module")
def drive() -> Drive:
    """8 s in the orchard (about 3.3 m, past the middle tree at 1.5 m), scans at 10 Hz."""
    from locoharv.sim import Lidar, Simulator, build_world, load_scene

    world = build_world(load_scene("orchard"), seed=0)
    sim = Simulator(world)
    lidar = Lidar(world.model)
    rng = np.random.default_rng(0)
    mujoco.mj_forward(sim.model, sim.data)
    scans = [lidar.scan(sim.data, rng)]
    bodies = [sim.body_pose("body")]
    while sim.time < DRIVE_S - 1e-9:
        sim.command_base(*_command(sim.time))
        sim.step(SCAN_PERIOD_S)
        scans.append(lidar.scan(sim.data, rng))
        bodies.append(sim.body_pose("body"))
    return Drive(
        points=[s.points for s in scans],
        times=np.array([s.time for s in scans]),
        X_W_sensor=np.array([s.X_W_sensor for s in scans]),
        X_W_body=np.array(bodies),
    )


@pytest.fixture(scope="module")
def odometry(drive: Drive) -> LidarOdometry:
    odom = LidarOdometry()
    for points, t in zip(drive.points, drive.times):
        odom.update(points, t)
    return odom


def test_drive_is_what_the_test_claims(drive: Drive) -> None:
    p = drive.X_W_body[:, :3, 3]
    assert 3.0 < np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)) < 3.6
    yaw = [math.atan2(X[1, 0], X[0, 0]) for X in drive.X_W_body]
    assert yaw[-1] - yaw[0] == pytest.approx(0.8, abs=0.1)


def test_lidar_odometry_ate_on_a_twin_drive(drive: Drive, odometry: LidarOdometry) -> None:
    """Measured: RMSE 0.061 m, max 0.16 m over 3.3 m (docs/mapping.md)."""
    ate = absolute_trajectory_error(odometry.sensor_trajectory, drive.X_W_sensor)
    assert ate["rmse_m"] < 0.10, ate
    assert ate["max_m"] < 0.25, ate
    # The base trajectory (through the mount) is as good; planar ATE in SE(2) too.
    ate_body = absolute_trajectory_error(odometry.body_trajectory, drive.X_W_body)
    assert ate_body["rmse_m"] < 0.10, ate_body
    planar = [(X[0, 3], X[1, 3], math.atan2(X[1, 0], X[0, 0])) for X in odometry.body_trajectory]
    truth = [(X[0, 3], X[1, 3], math.atan2(X[1, 0], X[0, 0])) for X in drive.X_W_body]
    assert absolute_trajectory_error(planar, truth)["rmse_m"] < 0.10


def test_base_pose_comes_through_the_mount(odometry: LidarOdometry) -> None:
    X_bs = lidar_mount_pose()
    np.testing.assert_allclose(X_bs[:3, 3], (-0.20, 0.0, 0.22))
    np.testing.assert_allclose(odometry.X_map_body @ X_bs, odometry.X_map_sensor, atol=1e-12)
    # The map frame is the base frame at the first scan.
    np.testing.assert_allclose(odometry.body_trajectory[0], np.eye(4), atol=1e-12)


def test_point_cloud_map_is_downsampled_and_in_the_map_frame(
    drive: Drive, odometry: LidarOdometry
) -> None:
    cloud = odometry.map
    assert cloud is not None and len(cloud) > 10_000
    keys = np.floor(cloud.points / cloud.voxel_size_m).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(cloud)  # one point per voxel
    # Map frame = body frame at start, so the ground (most of the map) lies about one standing
    # height below the origin.
    assert np.median(cloud.points[:, 2]) == pytest.approx(-0.43, abs=0.1)


def test_degenerate_scan_predicts_at_constant_velocity(
    drive: Drive, caplog: pytest.LogCaptureFixture
) -> None:
    odom = LidarOdometry()
    for points, t in zip(drive.points[:10], drive.times[:10]):
        odom.update(points, t)
    X_prev, X_last = odom.sensor_trajectory[-2:]
    with caplog.at_level(logging.WARNING, logger="locoharv.mapping.odometry"):
        X_pred = odom.update(np.empty((0, 3), dtype=np.float32), drive.times[10])
    assert "not registered" in caplog.text
    assert odom.degenerate_scans == 1
    step = np.linalg.inv(X_prev) @ X_last
    np.testing.assert_allclose(X_pred, X_last @ step, atol=1e-9)
    # Registration resumes on the next good scan: the error stays within the odometry's accuracy
    # on this drive (the whole-drive test's RMSE bound), instead of drifting off.
    odom.update(drive.points[11], drive.times[11])
    ate = absolute_trajectory_error(odom.sensor_trajectory, drive.X_W_sensor[:12])
    assert ate["max_m"] < 0.10


def _with_prior(drive: Drive, keep: list[int], seed: int = 3) -> LidarOdometry:
    legs = LegOdometry(drive.X_W_body[0], 0.02, 1.0, np.random.default_rng(seed))
    odom = LidarOdometry()
    for i in keep:
        odom.update(drive.points[i], drive.times[i], legs.update(drive.X_W_body[i]))
    return odom


def test_leg_odometry_prior_keeps_icp_from_jumping(drive: Drive) -> None:
    """Measured (docs/mapping.md): RMSE 0.041 m, max 0.067 m with a 2 % / 1°/m leg odometry as
    the prior, against 0.091 / 0.246 m at constant velocity and 0.11 / 0.18 m for the leg
    odometry alone."""
    every = list(range(len(drive.times)))
    ate = absolute_trajectory_error(_with_prior(drive, every).sensor_trajectory, drive.X_W_sensor)
    assert ate["rmse_m"] < 0.06 and ate["max_m"] < 0.10, ate
    # Better than the prior alone: the LiDAR takes out the legs' drift.
    legs = LegOdometry(drive.X_W_body[0], 0.02, 1.0, np.random.default_rng(3))
    alone = np.array([legs.update(X) for X in drive.X_W_body])
    assert ate["rmse_m"] < absolute_trajectory_error(alone, drive.X_W_body)["rmse_m"]


def test_a_second_without_scans_is_bridged(drive: Drive) -> None:
    """Scans come when the mission asks for them; a 1 s gap (scans 20-29 missing) mid-turn."""
    keep = [i for i in range(len(drive.times)) if not 20 <= i < 30]
    ate = absolute_trajectory_error(
        _with_prior(drive, keep).sensor_trajectory, drive.X_W_sensor[keep]
    )
    assert ate["max_m"] < 0.10, ate
    # At constant velocity the last 0.1 s motion is scaled to the gap (measured 0.31 m RMSE;
    # unscaled, 0.46 m).
    odom = LidarOdometry()
    for i in keep:
        odom.update(drive.points[i], drive.times[i])
    cv = absolute_trajectory_error(odom.sensor_trajectory, drive.X_W_sensor[keep])
    assert cv["rmse_m"] < 0.40, cv


def test_degenerate_scan_takes_the_odometry_step(drive: Drive) -> None:
    legs = LegOdometry(drive.X_W_body[0], 0.0, 0.0, np.random.default_rng(0))
    odom = LidarOdometry()
    for i in range(10):
        odom.update(drive.points[i], drive.times[i], legs.update(drive.X_W_body[i]))
    X_last = odom.X_map_body
    X_pred_body = odom.update(
        np.empty((0, 3)), drive.times[10], legs.update(drive.X_W_body[10])
    ) @ np.linalg.inv(lidar_mount_pose())
    step = np.linalg.inv(drive.X_W_body[9]) @ drive.X_W_body[10]
    np.testing.assert_allclose(X_pred_body, X_last @ step, atol=1e-9)


def test_empty_first_scan_does_not_crash() -> None:
    odom = LidarOdometry()
    X = odom.update(np.zeros((0, 3)), 0.0)
    np.testing.assert_allclose(X, lidar_mount_pose())
    X = odom.update(np.zeros((3, 3)), 0.1)
    np.testing.assert_allclose(X, lidar_mount_pose())
    with pytest.raises(ValueError, match="not after"):
        odom.update(np.zeros((0, 3)), 0.1)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        odom.update(np.zeros((4, 2)), 0.2)


def test_ground_mask_separates_ground_from_a_pole() -> None:
    rng = np.random.default_rng(1)
    ground = np.column_stack([rng.uniform(-5, 5, (2000, 2)), rng.normal(-0.65, 0.01, 2000)])
    pole = np.column_stack([np.full(50, 2.0), np.full(50, 1.0), np.linspace(-0.6, 0.5, 50)])
    mask = ground_mask(np.vstack([ground, pole]), 1.0, 0.15, -0.35)
    assert mask[:2000].all()
    assert not mask[2000:][pole[:, 2] > -0.45].any()


def test_config_validation() -> None:
    with pytest.raises(ConfigError):
        OdometryConfig(voxel_size_m=0.0)
    with pytest.raises(ConfigError):
        OdometryConfig(min_range_m=40.0)
    with pytest.raises(ConfigError):
        OdometryConfig(fixed_threshold_m=-1.0)


def test_point_cloud_map_keeps_first_point_per_voxel() -> None:
    cloud = PointCloudMap(0.5)
    assert cloud.insert([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2], [1.1, 0.0, 0.0]]) == 2
    assert cloud.insert([[0.3, 0.3, 0.3], [-0.1, 0.0, 0.0]]) == 1
    assert len(cloud) == 3
    # Voxels keep the first point that arrived in them.
    assert np.isclose(cloud.points, [0.1, 0.1, 0.1]).all(axis=1).any()
    assert not np.isclose(cloud.points, [0.3, 0.3, 0.3]).all(axis=1).any()


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    X = np.tile(np.eye(4), (n, 1, 1))
    X[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.3, (n, 3))).as_matrix()
    X[:, :3, 3] = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    return X


def test_ate_is_invariant_to_a_rigid_change_of_frame() -> None:
    rng = np.random.default_rng(2)
    truth = _random_poses(rng, 50)
    S = _random_poses(rng, 1)[0]
    S[:3, 3] = [3.0, -2.0, 1.0]
    for align in ("first", "umeyama"):
        ate = absolute_trajectory_error(S @ truth, truth, align=align)
        assert ate["rmse_m"] < 1e-9 and ate["rotation_rmse_rad"] < 1e-6
    assert absolute_trajectory_error(S @ truth, truth, align="none")["rmse_m"] > 1.0


def test_ate_statistics_and_umeyama_bound() -> None:
    truth = np.tile(np.eye(4), (4, 1, 1))
    truth[:, 0, 3] = [0.0, 1.0, 2.0, 3.0]
    est = truth.copy()
    est[1:, 1, 3] = [0.0, 0.3, 0.4]  # lateral errors of 0, 0, 0.3, 0.4 m
    ate = absolute_trajectory_error(est, truth)
    assert ate["rmse_m"] == pytest.approx(math.sqrt((0.09 + 0.16) / 4))
    assert ate["median_m"] == pytest.approx(0.15)
    assert ate["max_m"] == pytest.approx(0.4)
    assert absolute_trajectory_error(est, truth, "umeyama")["rmse_m"] <= ate["rmse_m"]
    # SE(2): (x, y, yaw), the same errors.
    se2 = absolute_trajectory_error(
        np.c_[est[:, :2, 3], np.zeros(4)], np.c_[truth[:, :2, 3], np.zeros(4)]
    )
    assert se2["rmse_m"] == pytest.approx(ate["rmse_m"])


def test_ate_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        absolute_trajectory_error(np.zeros((3, 4, 4)), np.zeros((2, 4, 4)))
    with pytest.raises(ValueError):
        absolute_trajectory_error(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(UnknownNameError):
        absolute_trajectory_error(
            np.tile(np.eye(4), (2, 1, 1)), np.tile(np.eye(4), (2, 1, 1)), "best"
        )  # type: ignore[arg-type]
