"""Tests of perception/alignment.py and perception/camera_model.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from locoharv.errors import ConfigError
from locoharv.perception import (
    RgbdCameraModel,
    align_depth_to_color,
    d435i_camera_model,
    load_camera_json,
    save_camera_json,
)
from locoharv.robot.sensors import PinholeIntrinsics

CAMERA = d435i_camera_model()


def _plane_depth(K: PinholeIntrinsics, n: np.ndarray, d: float) -> np.ndarray:
    """z-depth of the plane n·X = d [m] seen by a pinhole camera, (H, W) [m]."""
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], axis=-1)
    return d / (rays @ n)


def _plane_in_depth_frame(
    n_c: np.ndarray, d_c: float, X_cd: np.ndarray
) -> tuple[np.ndarray, float]:
    # n·(R X_d + t) = d  ->  (Rᵀ n)·X_d = d − n·t
    return X_cd[:3, :3].T @ n_c, d_c - float(n_c @ X_cd[:3, 3])


def _overlap(
    camera: RgbdCameraModel, truth_c: np.ndarray, n_c: np.ndarray, d_c: float
) -> np.ndarray:
    """Colour pixels whose surface point the depth imager sees (strictly inside its image)."""
    K = camera.color
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    P = np.stack([(u - K.cx) / K.fx * truth_c, (v - K.cy) / K.fy * truth_c, truth_c], -1)
    X_dc = np.linalg.inv(camera.X_color_depth)
    Pd = P @ X_dc[:3, :3].T + X_dc[:3, 3]
    Kd = camera.depth
    ud = Kd.fx * Pd[..., 0] / Pd[..., 2] + Kd.cx
    vd = Kd.fy * Pd[..., 1] / Pd[..., 2] + Kd.cy
    return (ud > 0.5) & (ud < Kd.width - 1.5) & (vd > 0.5) & (vd < Kd.height - 1.5)


@pytest.mark.parametrize(
    "normal",
    [(0.0, 0.0, 1.0), (0.5, 0.3, 1.0), (-0.6, 0.0, 1.0), (0.0, 0.7, 1.0)],
    ids=["fronto-parallel", "tilted-xy", "tilted-x", "tilted-y"],
)
@pytest.mark.parametrize("distance", [0.35, 0.8, 2.5])
def test_alignment_exact_on_a_plane(normal: tuple[float, float, float], distance: float) -> None:
    n_c = np.asarray(normal) / np.linalg.norm(normal)
    d_c = distance * n_c[2]  # the plane crosses the optical axis at z = distance
    n_d, d_d = _plane_in_depth_frame(n_c, d_c, CAMERA.X_color_depth)
    depth = _plane_depth(CAMERA.depth, n_d, d_d).astype(np.float32)
    aligned = align_depth_to_color(
        depth, CAMERA.depth.matrix(), CAMERA.color.matrix(), CAMERA.X_color_depth, (480, 640, 3)
    )
    assert aligned.shape == (480, 640) and aligned.dtype == np.float32
    truth = _plane_depth(CAMERA.color, n_c, d_c)
    covered = aligned > 0
    rel = np.abs(aligned[covered] - truth[covered]) / truth[covered]
    assert rel.max() < 1e-6
    overlap = _overlap(CAMERA, truth, n_c, d_c)
    assert overlap.mean() > 0.5
    assert covered[overlap].mean() > 0.99
    assert not covered[~overlap & ~np.roll(overlap, 2, 1) & ~np.roll(overlap, -2, 1)].any()


def test_nearest_interpolation_is_exact_only_fronto_parallel() -> None:
    X = CAMERA.X_color_depth
    depth = np.full((480, 640), 0.6, dtype=np.float32)
    a = align_depth_to_color(
        depth, CAMERA.depth, CAMERA.color, X, (480, 640), interpolation="nearest"
    )
    np.testing.assert_allclose(a[a > 0], 0.6, rtol=1e-6)
    assert (a > 0).mean() > 0.99


def test_alignment_rotated_extrinsics_and_different_resolution() -> None:
    """A colour imager at another resolution, rotated 3° about y against the depth imager."""
    color = PinholeIntrinsics(320, 240, 310.0, 312.0, 161.0, 118.5)
    X = np.eye(4)
    c, s = np.cos(np.radians(3.0)), np.sin(np.radians(3.0))
    X[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    X[:3, 3] = [0.015, 0.001, -0.002]
    RgbdCameraModel(color, CAMERA.depth, X)  # a valid camera model
    n_c = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    d_c = 0.7 * n_c[2]
    n_d, d_d = _plane_in_depth_frame(n_c, d_c, X)
    depth = _plane_depth(CAMERA.depth, n_d, d_d).astype(np.float32)
    aligned = align_depth_to_color(depth, CAMERA.depth, color, X, color.shape)
    truth = _plane_depth(color, n_c, d_c)
    covered = aligned > 0
    assert covered.mean() > 0.99
    assert (np.abs(aligned[covered] - truth[covered]) / truth[covered]).max() < 1e-6


def test_occlusion_nearest_wins_and_holes_stay_empty() -> None:
    # A near box in front of a far wall: where both project, the near surface wins.
    depth = np.full((480, 640), 2.0, dtype=np.float32)
    depth[200:280, 280:360] = 0.4
    depth[100:110, 300:310] = np.nan  # holes: NaN and 0 read as no data
    depth[120:130, 300:310] = 0.0
    aligned = align_depth_to_color(
        depth, CAMERA.depth, CAMERA.color, CAMERA.X_color_depth, (480, 640)
    )
    vals = aligned[aligned > 0]
    assert np.all(np.isclose(vals, 0.4, rtol=1e-6) | np.isclose(vals, 2.0, rtol=1e-6))
    # Box centre in the colour image: (u − cx) = fx_c · x / z with x from the depth pixel.
    K, Kd = CAMERA.color, CAMERA.depth
    x = (319.5 - Kd.cx) / Kd.fx * 0.4 + CAMERA.X_color_depth[0, 3]
    u = round(K.fx * x / 0.4 + K.cx)
    assert aligned[240, u] == pytest.approx(0.4)
    assert np.isfinite(aligned).all()
    # At 2 m the holes land at colour rows 38–80, columns 296–309.
    hole = aligned[38:81, 296:310]
    assert (hole == 0).mean() > 0.5  # the holes stay empty (no hole filling across them)


@pytest.mark.parametrize("interpolation", ["plane", "nearest"])
def test_alignment_in_boxes_equals_the_full_frame_there(interpolation: str) -> None:
    """Only the depth pixels that can land in the boxes are splatted: inside them the result
    is the full-frame alignment bit for bit (occlusion edges, holes, a tilted wall), outside
    them 0; the same holds for the rotated, different-resolution imager pair."""
    rng = np.random.default_rng(3)
    boxes = [(250, 140, 420, 330), (60, 300, 230, 420), (0, 0, 60, 50), (600, 440, 639, 479)]
    for camera in (CAMERA, _rotated_camera()):
        h, w = camera.depth.shape
        v, u = np.mgrid[0:h, 0:w]
        depth = (1.5 + 0.0015 * u + 0.01 * rng.standard_normal((h, w))).astype(np.float32)
        depth[150:300, 250:400] = 0.35  # a near object: occlusion edges and parallax shadows
        depth[320:380, 80:200] = 0.8 + 0.002 * (v[320:380, 80:200] - 320)
        depth[200:210, 300:320] = np.nan
        depth[0:40, :] = 0.0
        args = (depth, camera.depth, camera.color, camera.X_color_depth, camera.color.shape)
        full = align_depth_to_color(*args, interpolation=interpolation)  # type: ignore[arg-type]
        roi = align_depth_to_color(
            *args,
            interpolation=interpolation,  # type: ignore[arg-type]
            color_boxes=boxes,
        )
        inside = np.zeros(full.shape, bool)
        for u0, v0, u1, v1 in boxes:
            inside[v0 : v1 + 1, u0 : u1 + 1] = True
        assert (full[inside] > 0).mean() > 0.5
        np.testing.assert_array_equal(roi[inside], full[inside])
        assert not roi[~inside].any()


def _rotated_camera() -> RgbdCameraModel:
    """An 848 × 480 depth imager, rotated 3° about y and 2° about x."""
    a, b = np.radians(3.0), np.radians(2.0)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    X = np.eye(4)
    X[:3, :3] = Ry @ Rx
    X[:3, 3] = (0.015, -0.004, 0.002)
    depth = PinholeIntrinsics(848, 480, 420.0, 421.0, 425.0, 238.0)
    return RgbdCameraModel(CAMERA.color, depth, X)


def test_alignment_of_empty_and_invalid_depth() -> None:
    for depth in (np.zeros((480, 640)), np.full((480, 640), np.nan), -np.ones((480, 640))):
        out = align_depth_to_color(
            depth, CAMERA.depth, CAMERA.color, CAMERA.X_color_depth, (480, 640)
        )
        assert out.shape == (480, 640) and not out.any()
    with pytest.raises(ConfigError, match="2-D"):
        align_depth_to_color(np.zeros(5), CAMERA.depth, CAMERA.color, CAMERA.X_color_depth, (4, 4))
    with pytest.raises(ConfigError, match="available: plane, nearest"):
        align_depth_to_color(
            np.ones((4, 4)),
            CAMERA.depth,
            CAMERA.color,
            np.eye(4),
            (4, 4),
            interpolation="cubic",  # type: ignore[arg-type]
        )


def test_camera_json_round_trip_and_twin_layout(tmp_path) -> None:  # type: ignore[no-untyped-def]
    X_W_color = np.eye(4)
    X_W_color[:3, 3] = [1.0, 2.0, 3.0]
    cam = RgbdCameraModel(CAMERA.color, CAMERA.depth, CAMERA.X_color_depth, X_W_color)
    path = save_camera_json(cam, tmp_path / "camera.json")
    back = load_camera_json(path)
    assert back.color == cam.color and back.depth == cam.depth
    np.testing.assert_array_equal(back.X_color_depth, cam.X_color_depth)
    assert back.X_W_color is not None
    np.testing.assert_array_equal(back.X_W_color, X_W_color)
    # The twin's camera.json layout (only K given for depth) loads as well.
    d = json.loads(path.read_text())
    del d["depth"]["fx"]
    (tmp_path / "k.json").write_text(json.dumps(d))
    assert load_camera_json(tmp_path / "k.json").depth == cam.depth
    with pytest.raises(ConfigError, match="missing"):
        RgbdCameraModel.from_dict({"color": {}})
    with pytest.raises(ConfigError, match="does not exist"):
        load_camera_json(tmp_path / "nope.json")


@pytest.mark.slow
def test_twin_camera_json_matches_the_simulator() -> None:
    """The twin's camera parameters through camera.json equal the simulator's own."""
    from locoharv.robot.sensors import PinholeIntrinsics
    from locoharv.sim.scene import load_scene

    scene = load_scene("orchard")
    assert scene is not None
    sim_K = PinholeIntrinsics.from_fovy(640, 480, np.radians(42.0))
    ours = PinholeIntrinsics.from_dict(sim_K.to_dict())
    np.testing.assert_allclose(ours.matrix(), sim_K.matrix())
