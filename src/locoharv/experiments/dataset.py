"""Synthetic training data for the fruit detector: wrist-camera frames of the twin, with labels.

``generate_dataset(scenes, images, seed, out)`` renders ``images`` frames and writes them as an
ultralytics instance-segmentation dataset::

    out/
      dataset.yaml                  # path, train/val image folders, class names
      images/{train,val}/000123.png # colour image, 640 × 480 RGB
      labels/{train,val}/000123.txt # one line per fruit: "0 x1 y1 x2 y2 ..." (normalised polygon)
      depth/{train,val}/000123.npy  # z-depth in the depth imager's optical frame, float32 [m]
      masks/{train,val}/000123.png  # instance ids in the colour image (0 = background), uint8
      camera/{train,val}/000123.json# both imagers' intrinsics and extrinsics, the fruit in view

Each image ``i`` is a pure function of ``(seed, i)``: a ``numpy.random.Generator`` seeded with
``[seed, i]`` draws the scene randomisation (lighting ranges, fruit count, size and colour, leaf
density, clutter), the world seed, the fruit to frame and the viewpoint offsets, in that order.
So a dataset is reproducible from its seed whatever the number of worker processes, and a
different ``seed`` never reuses a training world (a held-out set is just another seed).

Viewpoint: the robot is posed in front of a random fruit as for a snapshot
(:func:`locoharv.sim.snapshot.frame_fruit`, fruit ≈ 0.42 m from the colour camera); the base
then moves back (or a little forward), steps sideways and turns, and the Spot arm's shoulder
yaw, wrist pitch and wrist roll are offset, so that the framed fruit appears 0.3–1.0 m away
(0.29–0.98 m over the 500 images of seed 0), anywhere in the image, sometimes cut by its border.

Labels come from the renderer's instance segmentation: each fruit's mask is split into
8-connected components, the outer boundary of each is traced (Moore-neighbour tracing, pure
NumPy/Python, :func:`trace_boundary`), simplified (Douglas–Peucker, :func:`simplify_polygon`)
and the components of one fruit are joined into one polygon by zero-width bridges (as
ultralytics' own converters do), so one fruit is one label even when leaves split it.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import yaml
from numpy.typing import NDArray
from PIL import Image
from scipy import ndimage

from locoharv.robot import spot_constants as sc
from locoharv.robot.sensors import RgbdFrame
from locoharv.sim.camera import RgbdCamera
from locoharv.sim.fruit import fruit_center_and_axis
from locoharv.sim.scene import available_scenes, load_scene
from locoharv.sim.simulator import Simulator
from locoharv.sim.snapshot import frame_fruit
from locoharv.sim.world import build_world

__all__ = [
    "CLASS_NAMES",
    "DatasetSummary",
    "RandomizationConfig",
    "generate_dataset",
    "mask_to_polygon",
    "render_sample",
    "simplify_polygon",
    "split_of",
    "trace_boundary",
]

logger = logging.getLogger(__name__)

CLASS_NAMES: tuple[str, ...] = ("avocado",)
SPLITS: tuple[str, ...] = ("train", "val")
ProgressCallback = Callable[[int, int], None]

# Moore neighbourhood in image coordinates (x right, y down), counter-clockwise as seen on
# screen starting east: E, NE, N, NW, W, SW, S, SE; (dx, dy).
_DIRECTIONS = ((1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1))


@dataclass(frozen=True)
class RandomizationConfig:
    """Per-image randomisation on top of the scene files (domain randomisation).

    Ranges are sampled uniformly per image; integer ranges include both ends.

    Attributes:
        val_fraction: share of the images written to the ``val`` split [-].
        min_instance_px: fruit with fewer visible pixels than this get no label [px].
        min_component_px: mask components smaller than this are dropped from a polygon [px].
        polygon_tolerance_px: Douglas–Peucker tolerance of the label polygons [px].
        ambient: headlight ambient intensity range [0-1].
        sun_intensity: sun diffuse intensity range [0-1].
        sun_elevation_deg: sun elevation range [deg].
        fruit_length_m: range of the per-image lower bound of the fruit length; each image's
            fruit are drawn from [low, low + ``fruit_length_spread_m``] [m].
        fruit_length_spread_m: width of each image's fruit length range [m].
        colour_jitter: relative per-channel jitter of the two fruit colours of the scene [-].
        lab_fruits: number of fruit on the lab rig.
        lab_clutter: number of clutter boxes in the lab room.
        orchard_fruits_per_tree: fruit per tree in the orchard.
        orchard_leaf_clusters: leaf clusters per branch (leaf occlusion).
        orchard_leaf_radius_m: leaf cluster radius range [m].
        orchard_rocks: number of rocks (ground clutter).
        back_off_m: distance the base backs off from the snapshot pose (negative: forward) [m];
            the framed fruit is then ≈ 0.42 m + this from the camera.
        side_step_m: sideways offset of the base [m].
        base_yaw_deg: heading offset of the base [deg].
        shoulder_yaw_deg: offset of the Spot arm's shoulder yaw (``arm_sh0``) [deg].
        wrist_pitch_deg: offset of the wrist pitch (``arm_wr0``) [deg].
        wrist_roll_deg: offset of the wrist roll (``arm_wr1``) [deg].
        view_attempts: viewpoints tried (each with half the previous offsets) until the framed
            fruit shows at least ``min_instance_px`` pixels.
    """

    val_fraction: float = 0.15
    min_instance_px: int = 30
    min_component_px: int = 8
    polygon_tolerance_px: float = 0.7
    ambient: tuple[float, float] = (0.15, 0.5)
    sun_intensity: tuple[float, float] = (0.3, 1.0)
    sun_elevation_deg: tuple[float, float] = (20.0, 85.0)
    fruit_length_m: tuple[float, float] = (0.07, 0.11)
    fruit_length_spread_m: float = 0.03
    colour_jitter: float = 0.35
    lab_fruits: tuple[int, int] = (1, 3)
    lab_clutter: tuple[int, int] = (3, 12)
    orchard_fruits_per_tree: tuple[int, int] = (2, 6)
    orchard_leaf_clusters: tuple[int, int] = (3, 8)
    orchard_leaf_radius_m: tuple[float, float] = (0.08, 0.18)
    orchard_rocks: tuple[int, int] = (10, 40)
    back_off_m: tuple[float, float] = (-0.12, 0.55)
    side_step_m: tuple[float, float] = (-0.15, 0.15)
    base_yaw_deg: tuple[float, float] = (-8.0, 8.0)
    shoulder_yaw_deg: tuple[float, float] = (-20.0, 20.0)
    wrist_pitch_deg: tuple[float, float] = (-15.0, 15.0)
    wrist_roll_deg: tuple[float, float] = (-25.0, 25.0)
    view_attempts: int = 3

    def __post_init__(self) -> None:
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.min_instance_px < 1 or self.view_attempts < 1:
            raise ValueError("min_instance_px and view_attempts must be >= 1")


@dataclass(frozen=True)
class DatasetSummary:
    """What :func:`generate_dataset` wrote.

    Attributes:
        out: dataset root.
        data_yaml: the ultralytics dataset file.
        images: number of images per split.
        instances: number of labelled fruit per split.
        seconds: wall time [s].
    """

    out: Path
    data_yaml: Path
    images: dict[str, int] = field(default_factory=dict)
    instances: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0


# --------------------------------------------------------------------------- polygons
def trace_boundary(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Outer boundary of the (single, 8-connected) foreground region of ``mask``.

    Moore-neighbour tracing with Freeman chain codes: start at the top-most, left-most pixel,
    walk the boundary keeping the background on the right-hand side and stop when the first
    move repeats from the start pixel (Jacob's criterion, so one-pixel-wide parts are walked
    both ways).

    Args:
        mask: (H, W) bool; only the component containing the first foreground pixel in raster
            order is traced.

    Returns:
        (n, 2) int pixel coordinates (x, y) of the boundary pixels, in order; (1, 2) for a
        single pixel, (0, 2) for an empty mask.
    """
    m = np.pad(np.asarray(mask, dtype=bool), 1)
    ys, xs = np.nonzero(m)
    if ys.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    # np.nonzero is in raster order: the first pixel is top-most, then left-most.
    start = (int(xs[0]), int(ys[0]))
    rows = m.tolist()  # list lookups are much faster than NumPy scalar indexing here

    def next_move(x: int, y: int, direction: int) -> int:
        first = (direction + 7) % 8 if direction % 2 == 0 else (direction + 6) % 8
        for k in range(8):
            d = (first + k) % 8
            dx, dy = _DIRECTIONS[d]
            if rows[y + dy][x + dx]:
                return d
        return -1

    # Pretend we arrived moving south-east (7): the search then starts at W-ish neighbours,
    # which are background for the top-left pixel.
    first_move = next_move(start[0], start[1], 7)
    if first_move < 0:
        return np.array([[start[0] - 1, start[1] - 1]], dtype=np.int64)
    points = [start]
    x, y, direction = start[0], start[1], first_move
    x, y = x + _DIRECTIONS[direction][0], y + _DIRECTIONS[direction][1]
    limit = 4 * m.size
    while len(points) < limit:
        move = next_move(x, y, direction)
        if (x, y) == start and move == first_move:
            break
        points.append((x, y))
        direction = move
        x, y = x + _DIRECTIONS[direction][0], y + _DIRECTIONS[direction][1]
    return np.asarray(points, dtype=np.int64) - 1  # undo the padding


def simplify_polygon(points: NDArray[np.floating], tolerance_px: float) -> NDArray[np.float64]:
    """Douglas–Peucker simplification of a closed polygon.

    The polygon is split at its first point and at the point farthest from it; each open half
    is simplified recursively, keeping every vertex farther than ``tolerance_px`` from the
    chord of its span.

    Args:
        points: (n, 2) vertices [px], in order, not repeating the first at the end.
        tolerance_px: largest allowed deviation [px].

    Returns:
        (k, 2) kept vertices [px], k <= n, in the original order.
    """
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    if n < 4 or tolerance_px <= 0:
        return p
    far = int(np.argmax(np.sum((p - p[0]) ** 2, axis=1)))
    keep = np.zeros(n, dtype=bool)
    keep[[0, far]] = True
    # Closed polygon: the two halves are [0, far] and [far, n] (index n == 0).
    closed = np.vstack([p, p[:1]])
    stack = [(0, far), (far, n)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        a, b = closed[i], closed[j]
        seg = closed[i + 1 : j]
        ab = b - a
        length = math.hypot(ab[0], ab[1])
        if length < 1e-12:
            dist = np.hypot(seg[:, 0] - a[0], seg[:, 1] - a[1])
        else:
            dist = np.abs(ab[0] * (seg[:, 1] - a[1]) - ab[1] * (seg[:, 0] - a[0])) / length
        k = int(np.argmax(dist))
        if dist[k] > tolerance_px:
            mid = i + 1 + k
            keep[mid % n] = True
            stack += [(i, mid), (mid, j)]
    return p[keep]


def _bridge(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Join two closed polygons at their nearest vertices by a zero-width bridge."""
    d2 = np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=2)  # (na, nb)
    i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
    return np.vstack([a[: i + 1], b[j:], b[: j + 1], a[i:]])


def mask_to_polygon(
    mask: NDArray[np.bool_], min_component_px: int = 8, tolerance_px: float = 0.7
) -> NDArray[np.float64]:
    """One polygon covering an instance mask, for a YOLO segmentation label.

    Args:
        mask: (H, W) bool instance mask.
        min_component_px: 8-connected components smaller than this are dropped [px].
        tolerance_px: Douglas–Peucker tolerance [px].

    Returns:
        (n, 2) vertices (x, y) in pixel coordinates [px] (pixel centres at integers), or (0, 2)
        if no component is large enough. Several components are joined largest first.
    """
    labels, count = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    if count == 0:
        return np.zeros((0, 2))
    sizes = np.bincount(labels.ravel(), minlength=count + 1)[1:]
    boxes = ndimage.find_objects(labels)
    polygon: NDArray[np.float64] | None = None
    for index in np.argsort(-sizes, kind="stable"):
        if sizes[index] < min_component_px:
            break
        sl = boxes[index]
        piece = labels[sl] == index + 1
        boundary = trace_boundary(piece).astype(np.float64)
        boundary += (sl[1].start, sl[0].start)
        boundary = simplify_polygon(boundary, tolerance_px)
        polygon = boundary if polygon is None else _bridge(polygon, boundary)
    return np.zeros((0, 2)) if polygon is None else polygon


# --------------------------------------------------------------------------- rendering
def _scene_overrides(name: str, rng: np.random.Generator, cfg: RandomizationConfig) -> dict:
    """Overrides of the scene file for one image (lighting, fruit, leaves, clutter)."""
    base = load_scene(name)
    colours = []
    for c in base.fruit.colour_rgba:
        jitter = 1.0 + cfg.colour_jitter * rng.uniform(-1.0, 1.0, size=3)
        colours.append([*np.clip(np.asarray(c[:3]) * jitter, 0.0, 1.0).tolist(), 1.0])
    low = float(rng.uniform(*cfg.fruit_length_m))
    overrides: dict[str, Any] = {
        "lighting": {
            "ambient": list(cfg.ambient),
            "sun_intensity": list(cfg.sun_intensity),
            "sun_elevation_deg": list(cfg.sun_elevation_deg),
        },
        "fruit": {
            "length_m": [low, low + cfg.fruit_length_spread_m],
            "colour_rgba": colours,
        },
    }
    if base.frame is not None:
        overrides["frame"] = {"fruits": int(rng.integers(cfg.lab_fruits[0], cfg.lab_fruits[1] + 1))}
    if base.room is not None:
        clutter = int(rng.integers(cfg.lab_clutter[0], cfg.lab_clutter[1] + 1))
        overrides["room"] = {"clutter": clutter}
    if base.trees is not None:
        lo, hi = cfg.orchard_fruits_per_tree
        per_tree = int(rng.integers(lo, hi + 1))
        clusters = int(rng.integers(cfg.orchard_leaf_clusters[0], cfg.orchard_leaf_clusters[1] + 1))
        overrides["trees"] = {
            "fruits_per_tree": [per_tree, per_tree],
            "leaf_clusters_per_branch": [clusters, clusters],
            "leaf_cluster_radius_m": list(cfg.orchard_leaf_radius_m),
        }
        rocks = int(rng.integers(cfg.orchard_rocks[0], cfg.orchard_rocks[1] + 1))
        overrides["rocks"] = rocks
    return overrides


def _perturb_view(
    sim: Simulator, rng: np.random.Generator, cfg: RandomizationConfig, scale: float
) -> None:
    """Back the base off, step aside, turn it, and offset the arm's yaw, pitch and roll."""
    d, m = sim.data, sim.model
    pose = sim.base.pose
    back = float(rng.uniform(*cfg.back_off_m))
    side = scale * float(rng.uniform(*cfg.side_step_m))
    dyaw = scale * math.radians(float(rng.uniform(*cfg.base_yaw_deg)))
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    sim.base.teleport(pose.x - back * c - side * s, pose.y - back * s + side * c, pose.yaw + dyaw)
    sim.base.apply(d)
    offsets = {
        "arm_sh0": cfg.shoulder_yaw_deg,
        "arm_wr0": cfg.wrist_pitch_deg,
        "arm_wr1": cfg.wrist_roll_deg,
    }
    limits = {j.name: (j.lower, j.upper) for j in sc.ARM_JOINTS}
    for name, (lo, hi) in offsets.items():
        adr = m.joint(name).qposadr[0]
        delta = scale * math.radians(float(rng.uniform(lo, hi)))
        d.qpos[adr] = float(np.clip(d.qpos[adr] + delta, *limits[name]))
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)


def _instances(
    frame: RgbdFrame, sim: Simulator, cfg: RandomizationConfig
) -> tuple[list[str], list[dict[str, Any]]]:
    """YOLO label lines and per-fruit metadata of a rendered frame."""
    h, w = frame.segmentation.shape
    X_CW = np.linalg.inv(frame.X_W_color)
    lines: list[str] = []
    meta: list[dict[str, Any]] = []
    ids, counts = np.unique(frame.segmentation, return_counts=True)
    for inst, count in zip(ids.tolist(), counts.tolist()):
        if inst == 0 or count < cfg.min_instance_px:
            continue
        mask = frame.segmentation == inst
        polygon = mask_to_polygon(mask, cfg.min_component_px, cfg.polygon_tolerance_px)
        if len(polygon) < 3:
            continue
        fruit = sim.world.fruits[inst - 1]
        centre_W = sim.data.body(fruit.body).xipos  # centre of mass ≈ fruit centre [m]
        centre_C = X_CW[:3, :3] @ centre_W + X_CW[:3, 3]
        # The planner's fruit centre (midpoint of the long axis) and the long axis: what the
        # pose pipeline is scored against.
        mid_W, axis_W = fruit_center_and_axis(sim.data, fruit)
        mid_C = X_CW[:3, :3] @ mid_W + X_CW[:3, 3]
        axis_C = X_CW[:3, :3] @ axis_W
        norm = polygon / np.array([w, h], dtype=np.float64)
        lines.append("0 " + " ".join(f"{v:.5f}" for v in norm.ravel()))
        ys, xs = np.nonzero(mask)
        meta.append(
            {
                "instance": int(inst),
                "fruit": int(inst - 1),
                "class": 0,
                "pixels": int(count),
                "box_xyxy_px": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
                "truncated": bool(
                    xs.min() == 0 or ys.min() == 0 or xs.max() == w - 1 or ys.max() == h - 1
                ),
                "centre_in_color_m": [float(v) for v in centre_C],
                "center_mid_color_m": [float(v) for v in mid_C],
                "axis_color": [float(v) for v in axis_C],
                "distance_m": float(np.linalg.norm(centre_C)),
                "length_m": float(fruit.length_m),
                "width_m": float(fruit.width_m),
            }
        )
    return lines, meta


def render_sample(
    scene: str, seed: int, index: int, cfg: RandomizationConfig | None = None
) -> tuple[RgbdFrame, list[str], dict[str, Any]]:
    """Render image ``index`` of the dataset with ``seed`` (a pure function of its arguments).

    Args:
        scene: built-in scene name or YAML path.
        seed: dataset seed (>= 0).
        index: image index (>= 0).
        cfg: randomisation; default :class:`RandomizationConfig`.

    Returns:
        The frame, its YOLO label lines and the ``camera.json`` content (camera_json plus the
        scene, seeds, framed fruit and per-fruit metadata).
    """
    cfg = cfg or RandomizationConfig()
    rng = np.random.default_rng([seed, index])
    overrides = _scene_overrides(scene, rng, cfg)
    world_seed = int(rng.integers(2**31 - 1))
    world = build_world(load_scene(scene, overrides), world_seed)
    sim = Simulator(world)
    target = int(rng.integers(len(world.fruits)))
    with RgbdCamera(sim.model, world.scene.camera, world.instance_of_geom) as camera:
        frame_fruit(sim, target)
        qpos, base_pose = sim.data.qpos.copy(), sim.base.pose
        scale = 1.0
        for _ in range(cfg.view_attempts):
            _perturb_view(sim, rng, cfg, scale)
            seg = camera.render_segmentation(sim.data)
            if np.count_nonzero(seg == target + 1) >= cfg.min_instance_px:
                break
            sim.data.qpos[:] = qpos
            sim.base.teleport(base_pose.x, base_pose.y, base_pose.yaw)
            scale *= 0.5
        frame = camera.render(sim.data, rng)
    lines, meta = _instances(frame, sim, cfg)
    info = frame.camera_json()
    info.update(
        {
            "scene": world.scene.name,
            "dataset_seed": seed,
            "index": index,
            "world_seed": world_seed,
            "framed_fruit_instance": target + 1,
            "fruit_count": len(world.fruits),
            "instances": meta,
        }
    )
    return frame, lines, info


@dataclass(frozen=True)
class _Task:
    scene: str
    seed: int
    index: int
    split: str
    out: str
    cfg: RandomizationConfig


def _run_task(task: _Task) -> tuple[str, int]:
    frame, lines, info = render_sample(task.scene, task.seed, task.index, task.cfg)
    root, stem = Path(task.out), f"{task.index:06d}"
    Image.fromarray(frame.rgb).save(root / "images" / task.split / f"{stem}.png")
    (root / "labels" / task.split / f"{stem}.txt").write_text("".join(f"{ln}\n" for ln in lines))
    np.save(root / "depth" / task.split / f"{stem}.npy", frame.depth.astype(np.float32))
    seg = np.clip(frame.segmentation, 0, 255).astype(np.uint8)
    Image.fromarray(seg).save(root / "masks" / task.split / f"{stem}.png")
    (root / "camera" / task.split / f"{stem}.json").write_text(json.dumps(info, indent=1))
    return task.split, len(lines)


def split_of(images: int, seed: int, val_fraction: float) -> list[str]:
    """The split (``train`` or ``val``) of every image of a dataset, deterministic in ``seed``.

    Args:
        images: number of images.
        seed: dataset seed.
        val_fraction: share of ``val`` images [-].
    """
    n_val = round(images * val_fraction)
    order = np.random.default_rng([seed, 2**31]).permutation(images)
    splits = ["train"] * images
    for i in order[:n_val]:
        splits[int(i)] = "val"
    return splits


def generate_dataset(
    scenes: Sequence[str] = ("orchard", "lab"),
    images: int = 100,
    seed: int = 0,
    out: str | Path = "dataset",
    workers: int = 2,
    progress: ProgressCallback | None = None,
    config: RandomizationConfig | None = None,
) -> DatasetSummary:
    """Render a YOLO instance-segmentation dataset of the twin's wrist camera.

    Image ``i`` shows scene ``scenes[i % len(scenes)]`` and is a pure function of ``(seed, i)``
    (module docstring), so the output does not depend on ``workers``.

    Args:
        scenes: built-in scene names (or YAML paths) to draw from, in turn.
        images: number of images (>= 1).
        seed: dataset seed (>= 0); held-out sets use seeds never used for training.
        out: output directory (created; existing files of the same names are overwritten).
        workers: worker processes (``spawn`` context, each builds its own worlds); 1 renders
            in this process.
        progress: called as ``progress(done, total)`` after every image.
        config: randomisation and labelling settings.

    Returns:
        What was written.

    Raises:
        ValueError: ``images`` < 1, ``seed`` < 0 or ``workers`` < 1.
        UnknownNameError: a scene is neither built in nor a file.
    """
    if images < 1 or seed < 0 or workers < 1:
        raise ValueError(
            f"need images >= 1, seed >= 0, workers >= 1; got {images}, {seed}, {workers}"
        )
    if not scenes:
        raise ValueError(f"no scenes given; available: {', '.join(available_scenes())}")
    cfg = config or RandomizationConfig()
    for scene in scenes:
        load_scene(scene)  # fail early, with the valid names, on a typo
    t0 = time.perf_counter()
    root = Path(out).resolve()
    for kind in ("images", "labels", "depth", "masks", "camera"):
        for split in SPLITS:
            (root / kind / split).mkdir(parents=True, exist_ok=True)
    splits = split_of(images, seed, cfg.val_fraction)
    tasks = [
        _Task(scenes[i % len(scenes)], seed, i, splits[i], str(root), cfg) for i in range(images)
    ]
    counts = {s: 0 for s in SPLITS}
    instances = {s: 0 for s in SPLITS}

    def record(done: int, result: tuple[str, int]) -> None:
        counts[result[0]] += 1
        instances[result[0]] += result[1]
        if progress is not None:
            progress(done, images)

    if workers == 1:
        for k, task in enumerate(tasks, start=1):
            record(k, _run_task(task))
    else:
        # Spawned workers inherit the environment at start-up and import MuJoCo then: offer
        # EGL (CPU rendering) unless the caller chose a backend; restore ours afterwards.
        previous = os.environ.get("MUJOCO_GL")
        os.environ.setdefault("MUJOCO_GL", "egl")
        try:
            with mp.get_context("spawn").Pool(min(workers, images)) as pool:
                for k, result in enumerate(pool.imap_unordered(_run_task, tasks), start=1):
                    record(k, result)
        finally:
            if previous is None:
                os.environ.pop("MUJOCO_GL", None)
    data_yaml = root / "dataset.yaml"
    data = {
        "path": str(root),
        "train": "images/train",
        "val": "images/val",
        "names": dict(enumerate(CLASS_NAMES)),
        "locoharv": {"scenes": list(scenes), "images": images, "seed": seed},
    }
    data_yaml.write_text(yaml.safe_dump(data, sort_keys=False))
    seconds = time.perf_counter() - t0
    logger.info(
        "wrote %d images (%d train, %d val; %d fruit labelled) to %s in %.1f s",
        images, counts["train"], counts["val"], sum(instances.values()), root, seconds,
    )  # fmt: skip
    return DatasetSummary(root, data_yaml, counts, instances, seconds)
