"""Tests of perception/pose.py and the point-cloud steps it chains, on synthetic and twin frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from locoharv.errors import ConfigError
from locoharv.perception import (
    PoseConfig,
    SyntheticFruit,
    d435i_camera_model,
    estimate_fruit_poses,
    fit_axisymmetric,
    kmeans,
    mask_point_cloud,
    oriented_bounding_box,
    range_histogram_filter,
    render_synthetic_fruit,
)

CAMERA = d435i_camera_model()


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = abs(float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))))
    return math.degrees(math.acos(min(1.0, c)))


def _spheroid_surface(rng: np.random.Generator, fruit: SyntheticFruit) -> np.ndarray:
    """The camera-visible surface points of a spheroid, by ray casting the colour imager."""
    _, depth, masks = render_synthetic_fruit(CAMERA, [fruit])
    from locoharv.perception import align_depth_to_color

    aligned = align_depth_to_color(
        depth, CAMERA.depth, CAMERA.color, CAMERA.X_color_depth, CAMERA.color.shape
    )
    return mask_point_cloud(masks[0], aligned, CAMERA.color)


# --- histogram filter, k-means, OBB, fit ------------------------------------------------------


def test_histogram_filter_removes_planted_background_cluster() -> None:
    rng = np.random.default_rng(1)
    fruit = SyntheticFruit((0.0, 0.0, 0.5))
    P = _spheroid_surface(rng, fruit)
    background = P[rng.choice(P.shape[0], P.shape[0] // 4)] * (1.0 + 0.5 / 0.5)  # 0.5 m behind
    cloud = np.vstack([P, background])
    keep = range_histogram_filter(cloud)
    assert keep[: P.shape[0]].mean() > 0.999  # the fruit stays
    assert not keep[P.shape[0] :].any()  # the background goes


def test_histogram_filter_reduces_flying_pixels() -> None:
    rng = np.random.default_rng(2)
    P = _spheroid_surface(rng, SyntheticFruit((0.0, 0.0, 0.5)))
    # Flying pixels: mixed depths spread uniformly between the fruit and a wall 1 m behind.
    n_fly = P.shape[0] // 10
    rays = P[rng.choice(P.shape[0], n_fly)]
    flying = rays * rng.uniform(1.0, 3.0, size=(n_fly, 1))
    keep = range_histogram_filter(np.vstack([P, flying]))
    kept_flying = keep[P.shape[0] :].mean()
    assert keep[: P.shape[0]].mean() > 0.999
    assert kept_flying < 0.15  # only those landing within the fruit's own depth window stay


def test_histogram_filter_prefers_the_nearer_of_two_comparable_modes() -> None:
    rng = np.random.default_rng(3)
    near = rng.normal([0, 0, 0.5], 0.005, size=(800, 3))
    far = rng.normal([0, 0, 1.2], 0.005, size=(1000, 3))
    keep = range_histogram_filter(np.vstack([near, far]))
    assert keep[:800].all() and not keep[800:].any()


def test_kmeans_separates_two_fruit_from_their_detection_centroids() -> None:
    rng = np.random.default_rng(4)
    a = rng.normal([0.0, 0, 0.5], 0.02, size=(500, 3))
    b = rng.normal([0.12, 0, 0.55], 0.02, size=(400, 3))
    labels, C = kmeans(np.vstack([a, b]), np.array([[0.01, 0, 0.5], [0.1, 0, 0.55]]))
    assert (labels[:500] == 0).mean() > 0.99 and (labels[500:] == 1).mean() > 0.99
    np.testing.assert_allclose(C[0], a.mean(axis=0), atol=2e-3)


@pytest.mark.parametrize("tilt_deg", [0.0, 25.0, 50.0])
def test_obb_recovers_a_known_ellipsoid_long_axis(tilt_deg: float) -> None:
    rng = np.random.default_rng(5)
    t = math.radians(tilt_deg)
    axis = np.array([math.sin(t), -math.cos(t), 0.0])  # tilted in the image plane, up
    # Full ellipsoid surface samples (a fruit seen all round): PCA is exact up to sampling.
    u = rng.normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    e1 = np.array([math.cos(t), math.sin(t), 0.0])
    P = (
        0.05 * u[:, :1] * axis
        + 0.033 * u[:, 1:2] * e1
        + 0.033 * u[:, 2:3] * np.array([0, 0, 1.0])
        + [0, 0, 0.5]
    )
    box = oriented_bounding_box(P)
    assert _angle_deg(box.R[:, 2], axis) < 1.0
    assert box.R[:, 2] @ np.array([0, -1.0, 0]) > 0  # signed toward the image top
    np.testing.assert_allclose(box.R.T @ box.R, np.eye(3), atol=1e-12)
    assert np.linalg.det(box.R) == pytest.approx(1.0)
    np.testing.assert_allclose(sorted(box.extents), [0.066, 0.066, 0.1], atol=3e-3)
    # Gravity given: "up" follows it.
    assert oriented_bounding_box(P, up=-axis).R[:, 2] @ axis < 0


def test_obb_long_axis_of_a_visible_spheroid_surface() -> None:
    fruit = SyntheticFruit((0.02, 0.0, 0.5), (0.3, -1.0, 0.0), 0.034, 0.05)
    P = _spheroid_surface(np.random.default_rng(6), fruit)
    box = oriented_bounding_box(P)
    assert _angle_deg(box.R[:, 2], np.array(fruit.axis_color)) < 2.0


# Spheroids seen side-on and obliquely: (centre, axis, radius, half-length).
SPHEROIDS = [
    SyntheticFruit((0.0, 0.0, 0.45), (0.0, -1.0, 0.0), 0.033, 0.05),
    SyntheticFruit((0.05, -0.03, 0.6), (0.2, -1.0, 0.1), 0.036, 0.055),
    SyntheticFruit(
        (-0.04, 0.05, 0.4), (0.0, -1.0, 0.5), 0.03, 0.045
    ),  # axis tilted 27° to the camera
    SyntheticFruit((0.0, 0.02, 0.8), (-0.3, -1.0, -0.3), 0.04, 0.06),
]


def _errors(config: PoseConfig, noise: bool) -> tuple[list[float], list[float], list[float]]:
    """(paper-centroid error, corrected error [m], corrected axis error [deg]) per spheroid."""
    rng = np.random.default_rng(7)
    e_paper, e_corr, e_axis = [], [], []
    for fruit in SPHEROIDS:
        rgb, depth, masks = render_synthetic_fruit(CAMERA, [fruit], 2.0, rng if noise else None)
        res = estimate_fruit_poses(rgb, depth, masks, [0.9], CAMERA, config=config)
        assert len(res) == 1, res.message
        f = res.fruits[0]
        c = np.array(fruit.center_color)
        e_paper.append(float(np.linalg.norm(f.position_color - c)))
        e_corr.append(float(np.linalg.norm(f.position_corrected_color - c)))
        e_axis.append(_angle_deg(f.axis_corrected_color, np.array(fruit.axis_color)))
    return e_paper, e_corr, e_axis


@pytest.mark.parametrize("noise", [False, True])
def test_corrected_centre_beats_the_centroid_on_synthetic_spheroids(noise: bool) -> None:
    e_paper, e_corr, e_axis = _errors(PoseConfig(), noise)
    # The visible surface's centroid sits about 2/3 of a radius (~2 cm) toward the camera.
    assert min(e_paper) > 0.015
    assert np.median(e_corr) < 0.004, e_corr
    assert max(e_corr) < 0.007, e_corr
    assert max(e_axis) < 5.0, e_axis


def test_axisymmetric_fit_is_the_default_for_its_axis() -> None:
    """The choice of the default: the surface-of-revolution fit against the ray shift.

    Both correct the centroid's ~2 cm bias to a few mm (on the twin's pear-shaped fruit both
    are within ~1 mm); the fit also re-aims the long axis, which the PCA box tilts toward the
    camera when the fruit is seen obliquely (12–13° on twin frames; 7° after the fit).
    """
    _, e_fit, a_fit = _errors(PoseConfig(center_method="axisymmetric"), noise=True)
    _, e_shift, a_obb = _errors(PoseConfig(center_method="ray_shift"), noise=True)
    assert max(e_shift) < 0.01 and max(e_fit) < 0.007
    assert abs(np.median(e_fit) - np.median(e_shift)) < 0.001
    assert np.mean(a_fit) < np.mean(a_obb)


def test_fit_axisymmetric_recovers_a_tilted_axis() -> None:
    fruit = SPHEROIDS[2]
    P = _spheroid_surface(np.random.default_rng(8), fruit)
    box = oriented_bounding_box(P)
    c, a, r, h = fit_axisymmetric(P, box.R[:, 2])
    assert _angle_deg(a, np.array(fruit.axis_color)) < 2.0
    # The far end hides behind the fruit when its axis points toward the camera, which
    # shortens the visible length and moves the midpoint toward the camera by a few mm.
    assert np.linalg.norm(c - np.array(fruit.center_color)) < 4e-3
    assert r == pytest.approx(fruit.radius_m, abs=2e-3)
    assert h == pytest.approx(fruit.half_length_m, abs=4e-3)


def test_two_fruit_kmeans_and_per_mask_agree_and_world_frame() -> None:
    fruits = [
        SyntheticFruit((-0.06, 0.0, 0.5), (0.0, -1.0, 0.0)),
        SyntheticFruit((0.07, 0.01, 0.55), (0.2, -1.0, 0.0)),
    ]
    rgb, depth, masks = render_synthetic_fruit(CAMERA, fruits, 2.0, np.random.default_rng(9))
    X_W_color = np.eye(4)
    X_W_color[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # optical z forward = world x
    X_W_color[:3, 3] = [1.0, 2.0, 1.5]
    results = {
        mode: estimate_fruit_poses(
            rgb, depth, masks, [0.9, 0.8], CAMERA, X_W_color, config=PoseConfig(clustering=mode)
        )
        for mode in ("kmeans", "per_mask")
    }
    for res in results.values():
        assert len(res) == 2
        for f in res.fruits:
            truth = np.array(fruits[f.detection].center_color)
            assert np.linalg.norm(f.position_corrected_color - truth) < 4e-3
            assert f.position_corrected_W is not None and f.axis_W is not None
            np.testing.assert_allclose(
                f.position_corrected_W, X_W_color[:3, :3] @ f.position_corrected_color + [1, 2, 1.5]
            )
            assert f.axis_W[2] > 0.9  # world up: the camera's "up" came from X_W_color
            assert 0.0 < f.confidence <= f.score
            assert 0.8 < f.visible_fraction <= 1.0
            assert f.point_count > 1000
    a = {f.detection: f.position_color for f in results["kmeans"].fruits}
    b = {f.detection: f.position_color for f in results["per_mask"].fruits}
    for j in a:
        assert np.linalg.norm(a[j] - b[j]) < 1e-3


def test_visible_fraction_drops_with_occlusion() -> None:
    fruit = SyntheticFruit((0.0, 0.0, 0.5))
    rgb, depth, masks = render_synthetic_fruit(CAMERA, [fruit], 2.0)
    full = estimate_fruit_poses(rgb, depth, masks, [1.0], CAMERA).fruits[0]
    half_mask = masks.copy()
    cols = np.flatnonzero(masks[0].any(axis=0))
    half_mask[0, :, : (cols[0] + cols[-1]) // 2] = False  # a leaf hides the left half
    half = estimate_fruit_poses(rgb, depth, half_mask, [1.0], CAMERA).fruits[0]
    assert full.visible_fraction > 0.9
    assert half.visible_fraction < 0.8 * full.visible_fraction


# --- never a crash ---------------------------------------------------------------------------


def _frame() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return render_synthetic_fruit(CAMERA, [SyntheticFruit((0.0, 0.0, 0.5))], 2.0)


def test_empty_image() -> None:
    _, depth, masks = _frame()
    res = estimate_fruit_poses(np.zeros((0, 0, 3), np.uint8), depth, masks, [1.0], CAMERA)
    assert len(res) == 0 and "empty colour image" in res.message
    res = estimate_fruit_poses(None, np.zeros((0, 0)), masks, [1.0], CAMERA)
    assert len(res) == 0 and "empty depth" in res.message


def test_no_masks() -> None:
    rgb, depth, _ = _frame()
    res = estimate_fruit_poses(rgb, depth, np.zeros((0, 480, 640), bool), [], CAMERA)
    assert len(res) == 0 and "no detections" in res.message


def test_all_zero_depth() -> None:
    rgb, depth, masks = _frame()
    res = estimate_fruit_poses(rgb, np.zeros_like(depth), masks, [1.0], CAMERA)
    assert len(res) == 0 and "no valid depth" in res.message


def test_nan_depth() -> None:
    rgb, depth, masks = _frame()
    res = estimate_fruit_poses(rgb, np.full_like(depth, np.nan), masks, [1.0], CAMERA)
    assert len(res) == 0 and "no valid depth" in res.message
    # NaN over the fruit only: the detection has no points, and the message says so.
    holed = depth.copy()
    holed[depth < 1.0] = np.nan
    res = estimate_fruit_poses(rgb, holed, masks, [1.0], CAMERA)
    assert len(res) == 0 and "valid depth points" in res.message


@pytest.mark.parametrize("which", ["rgb", "depth", "masks", "scores"])
def test_mismatched_image_sizes(which: str) -> None:
    rgb, depth, masks = _frame()
    scores: list[float] = [1.0]
    if which == "rgb":
        rgb = rgb[:240]
    elif which == "depth":
        depth = depth[:, :320]
    elif which == "masks":
        masks = masks[:, :, :600]
    else:
        scores = [1.0, 0.5]
    res = estimate_fruit_poses(rgb, depth, masks, scores, CAMERA)
    assert len(res) == 0 and res.message
    assert "px" in res.message or "scores" in res.message or "depth image" in res.message


def test_integer_depth_in_millimetres() -> None:
    rgb, depth, masks = _frame()
    from dataclasses import replace

    cam_mm = replace(CAMERA, depth_scale_m=0.001)
    a = estimate_fruit_poses(rgb, depth, masks, [1.0], CAMERA).fruits[0]
    b = estimate_fruit_poses(rgb, np.round(depth * 1000).astype(np.uint16), masks, [1.0], cam_mm)
    assert np.linalg.norm(b.fruits[0].position_corrected_color - a.position_corrected_color) < 1e-3


def test_pose_config_from_dict_names_valid_keys() -> None:
    assert PoseConfig.from_dict({"clustering": "per_mask"}).clustering == "per_mask"
    with pytest.raises(ConfigError, match="available"):
        PoseConfig.from_dict({"clusterin": "kmeans"})
    with pytest.raises(ConfigError, match="per_mask"):
        PoseConfig(clustering="dbscan")  # type: ignore[arg-type]


# --- the twin ----------------------------------------------------------------------------


@pytest.mark.slow
def test_twin_frame_with_ground_truth_masks() -> None:
    """Orchard seed 3: corrected centre within 5 mm of the fruit's true centre, axis < 10°."""
    from locoharv.perception.camera_model import RgbdCameraModel
    from locoharv.sim.scene import load_scene
    from locoharv.sim.simulator import Simulator
    from locoharv.sim.snapshot import take_snapshot
    from locoharv.sim.world import build_world

    world = build_world(load_scene("orchard"), 3)
    sim = Simulator(world)
    snap = take_snapshot(sim, np.random.default_rng(3))
    frame = snap.frame
    camera = RgbdCameraModel.from_dict(frame.camera_json())
    ids = [int(i) for i in np.unique(frame.segmentation) if i > 0]
    masks = np.stack([frame.segmentation == i for i in ids])
    res = estimate_fruit_poses(frame.rgb, frame.depth, masks, np.ones(len(ids)), camera)
    assert res.fruits, res.message
    framed = snap.fruit
    pose = next(f for f in res.fruits if ids[f.detection] == framed + 1)
    handle = world.fruits[framed]
    X_W_fruit = sim.body_pose(handle.body)
    # The fruit body's origin is the abscission point at its top, z up the long axis; its
    # centre is half the fruit's length below.
    axis_true = X_W_fruit[:3, 2]
    center_true = X_W_fruit[:3, 3] - 0.5 * handle.length_m * axis_true
    assert pose.position_corrected_W is not None and pose.axis_corrected_W is not None
    err_corr = float(np.linalg.norm(pose.position_corrected_W - center_true))
    err_paper = float(np.linalg.norm(pose.position_W - center_true))
    axis_err = _angle_deg(pose.axis_corrected_W, axis_true)
    print(
        f"twin: centroid {err_paper * 1e3:.1f} mm, corrected {err_corr * 1e3:.1f} mm, "
        f"axis {axis_err:.1f} deg"
    )
    assert err_corr < 0.005
    assert axis_err < 10.0
    assert err_paper > err_corr


def test_partial_sort_percentiles_equal_numpys() -> None:
    from locoharv.perception.shape_fit import _percentiles

    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 10, 1001):
        x = rng.normal(size=n)
        for q in ((0.5, 99.5), (2.0,), (0.0, 100.0), (50.0,)):
            np.testing.assert_allclose(_percentiles(x, q), np.percentile(x, q), atol=1e-12)
