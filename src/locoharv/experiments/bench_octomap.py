"""``locoharv bench mapping``: OctoMap from PyPI against the project's dense voxel map.

Issue 17 part 2 asks whether the sensed world should keep its dense log-odds grid
(:class:`~locoharv.mapping.occupancy.VoxelOccupancy`) or use OctoMap (Hornung et al.,
Autonomous Robots 2013) through one of its PyPI bindings: ``pyoctomap`` (imported as
``pyoctomap``, bundled shared libraries) or ``octomap-python`` (imported as ``octomap``). Both
maps get the same inputs, at the same resolution, with the same sensor model (p_hit 0.7, p_miss
0.4, clamping 0.12 / 0.97, occupied above 0.5) and range limits, and are measured on

- insert time per LiDAR scan and per depth frame (the frame back-projected with its intrinsics
  and ``X_W_depth`` at the voxel map's subsampling, :func:`depth_points`, inside the timing);
- query time: occupancy of random points in the map's box, and of the probe points the planner's
  collision check sends the map for random arm configurations (recorded from
  :class:`~locoharv.planning.collision.CollisionChecker` itself);
- memory: the bytes of the map (OctoMap's own ``memoryUsage()``), and the time to turn the octree
  into the dense grid the planner's :class:`~locoharv.mapping.snapshot.OccupancySnapshot` holds;
- agreement: every voxel of the box as unknown / free / occupied in both maps (confusion counts);
  and, on the twin, how many occupied voxels have their centre within one voxel of a world geom
  (``mujoco.mj_geomDistance`` against a point probe), the truth.

The inputs (:func:`record_twin_inputs`) come from the twin: the robot placed at the scripted
operator's stand-off in front of the fruit nearest its start, one LiDAR scan and one wrist depth
frame at the Spot arm's ready pose and after each of a few arm poses. Returns the robot's self
filter attributes to the robot are dropped from both maps' inputs (OctoMap's batch insert has no
per-ray "clear only" flag); the wind is off so that the truth at the end holds for every scan.
The voxel map's origin is snapped to a multiple of the resolution so that its voxels are
OctoMap's (OctoMap's keys are ``floor(x / resolution)``).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import logging
import math
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import MissingExtraError, UnknownNameError
from locoharv.experiments.mapping_inputs import (
    MappingInputs,
    Observation,
    depth_points,
    record_twin_inputs,
)
from locoharv.mapping.occupancy import OccupancyConfig, VoxelOccupancy

__all__ = [
    "OCTOMAP_PACKAGES",
    "MappingInputs",
    "Observation",
    "OctomapQuery",
    "benchmark_mapping",
    "compare_maps",
    "depth_points",
    "format_table",
    "import_octomap",
    "octomap_grid",
    "octree_of_voxels",
    "record_twin_inputs",
]

logger = logging.getLogger(__name__)

# Import name -> PyPI distribution, in the order tried.
OCTOMAP_PACKAGES: dict[str, str] = {"pyoctomap": "pyoctomap", "octomap": "octomap-python"}

UNKNOWN, FREE, OCCUPIED = -1, 0, 1
_STATES = ("unknown", "free", "occupied")


def import_octomap(package: str | None = None) -> tuple[str, str, Any]:
    """The OctoMap binding: (import name, version, module).

    Args:
        package: ``pyoctomap`` or ``octomap`` (``octomap-python``); None: the first installed.

    Raises:
        UnknownNameError: ``package`` is neither.
        MissingExtraError: it (or, with None, every binding) is not installed (the ``bench``
            extra).
    """
    if package is not None and package not in OCTOMAP_PACKAGES:
        raise UnknownNameError("octomap package", package, tuple(OCTOMAP_PACKAGES))
    names = (package,) if package is not None else tuple(OCTOMAP_PACKAGES)
    for name in names:
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        if not hasattr(module, "OcTree"):  # another package of the same name
            continue
        return name, importlib.metadata.version(OCTOMAP_PACKAGES[name]), module
    raise MissingExtraError(OCTOMAP_PACKAGES[names[0]], "bench")


def new_octree(module: Any, resolution_m: float, config: OccupancyConfig) -> Any:
    """An empty ``OcTree`` with ``config``'s sensor model (OctoMap's defaults clamp at
    0.1192 / 0.971, the voxel map at 0.12 / 0.97)."""
    tree = module.OcTree(float(resolution_m))
    tree.setProbHit(config.p_hit)
    tree.setProbMiss(config.p_miss)
    tree.setClampingThresMin(config.p_min)
    tree.setClampingThresMax(config.p_max)
    tree.setOccupancyThres(config.p_occupied)
    return tree


def insert_octomap(tree: Any, obs: Observation, max_width_px: int) -> None:
    """Insert one observation into an octree (a depth frame is back-projected first)."""
    if obs.kind == "depth":
        assert obs.depth is not None and obs.K is not None and obs.X_W_depth is not None
        points = depth_points(obs.depth, obs.K, obs.X_W_depth, max_width_px)
    else:
        points = obs.points_W
    if len(points):
        # Positional: the bindings name the range argument differently (max_range, maxrange).
        tree.insertPointCloud(
            np.ascontiguousarray(points, dtype=np.float64),
            np.ascontiguousarray(obs.origin_W, dtype=np.float64),
            float(obs.max_range_m),
        )


class OctomapQuery:
    """An octree behind planning's ``OccupancyQuery`` (``resolution_m``, ``occupied``):
    unknown is free, as the sensed world's voxel map."""

    def __init__(self, tree: Any) -> None:
        self.tree = tree
        self.resolution_m = float(tree.getResolution())

    def labels(self, points_W: ArrayLike) -> NDArray[np.int32]:
        """-1 unknown, 0 free, 1 occupied at world points (n, 3) [m]."""
        p = np.ascontiguousarray(np.asarray(points_W, dtype=np.float64).reshape(-1, 3))
        return np.asarray(self.tree.getLabels(p), dtype=np.int32)

    def occupied(self, points_W: ArrayLike) -> NDArray[np.bool_]:
        """Whether the voxels holding world points (n, 3) [m] are occupied, (n,) bool."""
        return self.labels(points_W) == OCCUPIED


def octomap_grid(
    tree: Any, origin: ArrayLike, shape: Sequence[int], resolution_m: float
) -> NDArray[np.int8]:
    """The octree's state at every voxel centre of a box: -1 unknown, 0 free, 1 occupied.

    The dense grid the planner's snapshot holds, asked of the octree one x-slab of voxel
    centres at a time (the binding's ``getLabels``; iterating its leaves from Python is slower
    where free space is not pruned).
    """
    o = np.asarray(origin, dtype=np.float64)
    nx, ny, nz = (int(k) for k in shape)
    grid = np.empty((nx, ny, nz), dtype=np.int8)
    jk = np.stack(np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij"), axis=-1)
    slab = np.zeros((ny * nz, 3))
    slab[:, 1:] = o[1:] + (jk.reshape(-1, 2) + 0.5) * resolution_m
    for i in range(nx):
        slab[:, 0] = o[0] + (i + 0.5) * resolution_m
        grid[i] = np.asarray(tree.getLabels(slab), dtype=np.int8).reshape(ny, nz)
    return grid


def octree_of_voxels(module: Any, occ: VoxelOccupancy, config: OccupancyConfig) -> Any:
    """An octree holding exactly the voxel map's observed voxels and their log-odds (for the
    memory OctoMap needs for the box's content alone; its own map also keeps what the sensors
    saw outside the box)."""
    tree = new_octree(module, occ.resolution_m, config)
    lo = occ.log_odds_grid
    known = np.argwhere(lo != 0.0)
    values = lo[tuple(known.T)]
    centres = occ.voxel_centers(known)
    for value in np.unique(values):
        tree.updateNodes(centres[values == value], float(value))
    return tree


# ------------------------------------------------------------------------------ voxel map
def insert_voxels(occ: VoxelOccupancy, obs: Observation) -> None:
    """Insert one observation into the voxel map, as the sensed world does."""
    if obs.kind == "depth":
        assert obs.depth is not None and obs.K is not None and obs.X_W_depth is not None
        occ.insert_depth(obs.depth, obs.K, obs.X_W_depth, max_range_m=obs.max_range_m)
    else:
        occ.insert_scan(obs.points_W, obs.origin_W, max_range_m=obs.max_range_m)


def voxel_states(occ: VoxelOccupancy) -> NDArray[np.int8]:
    """The voxel map's grid as -1 unknown, 0 free, 1 occupied."""
    lo = occ.log_odds_grid
    p = occ.config.p_occupied
    out = np.where(lo > np.float32(math.log(p / (1.0 - p))), OCCUPIED, FREE).astype(np.int8)
    out[lo == 0.0] = UNKNOWN
    return out


def sensed_extent(
    observations: Sequence[Observation], resolution_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The box (origin, size) [m] holding every sensor origin and every ray up to its range:
    what OctoMap, which has no box, maps from these observations."""
    pts = []
    for o in observations:
        d = o.points_W - o.origin_W
        length = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        pts.append(o.origin_W + d * np.minimum(1.0, o.max_range_m / length)[:, None])
        pts.append(o.origin_W[None, :])
    allp = np.vstack(pts)
    lo = np.floor(allp.min(axis=0) / resolution_m) * resolution_m
    hi = np.ceil(allp.max(axis=0) / resolution_m) * resolution_m + resolution_m
    return lo, hi - lo


# ------------------------------------------------------------------------------ comparison
def _ms(seconds: Sequence[float]) -> dict[str, float]:
    values = [1e3 * s for s in seconds]
    return {
        "median_ms": statistics.median(values),
        "mean_ms": statistics.fmean(values),
        "max_ms": max(values),
        "n": len(values),
    }


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[float, Any]:
    """(wall time [s], result) of ``fn(*args)``."""
    t0 = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t0, out


def _confusion(a: NDArray[np.int8], b: NDArray[np.int8]) -> dict[str, Any]:
    """Counts of (voxel map's state, OctoMap's state) and the agreement over the voxels either
    map observed."""
    counts = np.zeros((3, 3), dtype=np.int64)
    idx = (a.astype(np.int64) + 1) * 3 + (b.astype(np.int64) + 1)
    counts.ravel()[:] = np.bincount(idx.ravel(), minlength=9)
    known_either = int(counts.sum() - counts[0, 0])
    agree_known = int(counts[1, 1] + counts[2, 2])
    occ_a = int(counts[2].sum())
    occ_b = int(counts[:, 2].sum())
    union = occ_a + occ_b - int(counts[2, 2])
    both = int(counts[1:, 1:].sum())
    return {
        "agreement_both_observed": agree_known / both if both else 1.0,
        "counts": {
            f"{_STATES[i]}/{_STATES[j]}": int(counts[i, j]) for i in range(3) for j in range(3)
        },
        "voxels": int(counts.sum()),
        "observed_by_either": known_either,
        "agreement_observed": agree_known / known_either if known_either else 1.0,
        "agreement_all": float(np.trace(counts) / counts.sum()),
        "occupied_voxel_map": occ_a,
        "occupied_octomap": occ_b,
        "occupied_iou": int(counts[2, 2]) / union if union else 1.0,
    }


def _truth_summary(
    truth: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    centres: NDArray[np.float64],
    resolution_m: float,
) -> dict[str, Any]:
    d = truth(centres) if len(centres) else np.zeros(0)
    n = len(d)
    return {
        "occupied": n,
        "within_1_voxel": float(np.mean(d <= resolution_m)) if n else 1.0,
        "within_2_voxels": float(np.mean(d <= 2 * resolution_m)) if n else 1.0,
    }


def compare_maps(
    inputs: MappingInputs,
    package: str | None = None,
    repeats: int = 3,
    queries: int = 10_000,
    seed: int = 0,
    config: OccupancyConfig | None = None,
) -> dict[str, Any]:
    """Build both maps from ``inputs`` and measure them (module docstring).

    Args:
        inputs: the observations, box and probes (:func:`record_twin_inputs` or synthetic).
        package: the OctoMap binding (:func:`import_octomap`); None: the first installed.
        repeats: how often each whole insert sequence is timed (fresh maps each time).
        queries: random points per query timing.
        seed: the random query points' seed.
        config: the sensor model of both maps; default ``OccupancyConfig()``.

    Returns:
        ``octomap`` (binding, version), ``insert`` (per kind and map: median/mean/max ms),
        ``query_random`` and ``query_probes`` (ms per call, agreement of the answers),
        ``memory`` (bytes), ``to_dense_ms``, ``agreement`` (confusion counts, fractions) and,
        with a truth, ``truth`` per map.

    Raises:
        MissingExtraError: no OctoMap binding is installed.
    """
    name, version, module = import_octomap(package)
    config = config or OccupancyConfig()
    res = inputs.resolution_m
    width = config.depth_max_width_px

    times: dict[str, dict[str, list[float]]] = {
        "voxel_map": {"lidar": [], "depth": []},
        "octomap": {"lidar": [], "depth": []},
    }
    # The voxel map over everything the rays reach, as OctoMap maps it (the same ray work).
    ext_origin, ext_size = sensed_extent(inputs.observations, res)
    times["voxel_map_extent"] = {"lidar": [], "depth": []}
    occ = VoxelOccupancy(res, inputs.origin, inputs.size, config)
    tree = new_octree(module, res, config)
    ext_bytes = 0
    for r in range(max(1, repeats)):
        occ = VoxelOccupancy(res, inputs.origin, inputs.size, config)
        ext = VoxelOccupancy(res, ext_origin, ext_size, config)
        ext_bytes = int(ext.log_odds_grid.nbytes)
        tree = new_octree(module, res, config)
        for obs in inputs.observations:
            times["voxel_map"][obs.kind].append(_timed(insert_voxels, occ, obs)[0])
            times["voxel_map_extent"][obs.kind].append(_timed(insert_voxels, ext, obs)[0])
            times["octomap"][obs.kind].append(_timed(insert_octomap, tree, obs, width)[0])
        del ext
        logger.debug("insert sequence %d of %d timed", r + 1, repeats)
    insert = {m: {k: _ms(v) for k, v in per.items() if v} for m, per in times.items()}
    rays = {
        kind: statistics.fmean([len(o.points_W) for o in inputs.observations if o.kind == kind])
        for kind in ("lidar", "depth")
        if any(o.kind == kind for o in inputs.observations)
    }
    query = OctomapQuery(tree)

    # Queries: random points in the box, then the planner's probes (one call a configuration).
    rng = np.random.default_rng(seed)
    pts = inputs.origin + rng.uniform(0.0, 1.0, size=(queries, 3)) * np.asarray(occ.size_m)
    t_vox = [_timed(occ.occupied, pts)[0] for _ in range(5)]
    t_oct = [_timed(query.occupied, pts)[0] for _ in range(5)]
    random_agree = float(np.mean(occ.occupied(pts) == query.occupied(pts)))
    query_random = {
        "points": queries,
        "voxel_map": _ms(t_vox),
        "octomap": _ms(t_oct),
        "agreement": random_agree,
    }
    query_probes: dict[str, Any] = {"configurations": len(inputs.probe_sets)}
    if inputs.probe_sets:
        tv, to, verdicts, probe_agree = [], [], [], []
        for probes in inputs.probe_sets:
            dv, hv = _timed(occ.occupied, probes)
            do, ho = _timed(query.occupied, probes)
            tv.append(dv)
            to.append(do)
            verdicts.append(bool(hv.any()) == bool(ho.any()))
            probe_agree.append(float(np.mean(hv == ho)))
        query_probes.update(
            {
                "probes_per_configuration": statistics.fmean(len(p) for p in inputs.probe_sets),
                "voxel_map": _ms(tv),
                "octomap": _ms(to),
                "verdict_agreement": float(np.mean(verdicts)),
                "probe_agreement": statistics.fmean(probe_agree),
                "colliding_voxel_map": int(
                    sum(bool(occ.occupied(p).any()) for p in inputs.probe_sets)
                ),
                "colliding_octomap": int(
                    sum(bool(query.occupied(p).any()) for p in inputs.probe_sets)
                ),
            }
        )

    dt_dense, grid_oct = _timed(octomap_grid, tree, occ.origin, occ.shape, res)
    dt_snap, _ = _timed(occ.snapshot)
    grid_vox = voxel_states(occ)
    box_tree = octree_of_voxels(module, occ, config)
    agreement = _confusion(grid_vox, grid_oct)
    memory = {
        "voxel_map_bytes": int(occ.log_odds_grid.nbytes),
        "voxel_map_voxels": int(np.prod(occ.shape)),
        "snapshot_bytes": int(np.prod(occ.shape)),  # one bool a voxel
        "octomap_bytes": int(tree.memoryUsage()),
        "octomap_nodes": int(tree.size()),
        "octomap_leaves": int(tree.getNumLeafNodes()),
        "octomap_full_grid_bytes": int(tree.memoryFullGrid()),
        "octomap_box_only_bytes": int(box_tree.memoryUsage()),
        "octomap_box_only_leaves": int(box_tree.getNumLeafNodes()),
        "voxel_map_extent_bytes": ext_bytes,
        "extent_m": np.asarray(ext_size).tolist(),
        "octomap_extent_m": [
            float(b - a) for a, b in zip(tree.getMetricMin(), tree.getMetricMax())
        ],
    }
    out: dict[str, Any] = {
        "octomap": {"package": name, "distribution": OCTOMAP_PACKAGES[name], "version": version},
        "resolution_m": res,
        "box": {
            "origin": inputs.origin.tolist(),
            "size": np.asarray(occ.size_m).tolist(),
            "shape": list(occ.shape),
        },
        "observations": {k: sum(o.kind == k for o in inputs.observations) for k in rays},
        "rays_per_observation": rays,
        "repeats": repeats,
        "insert": insert,
        "query_random": query_random,
        "query_probes": query_probes,
        "memory": memory,
        "to_dense_ms": 1e3 * dt_dense,
        "voxel_snapshot_ms": 1e3 * dt_snap,
        "agreement": agreement,
        "source": dict(inputs.source),
    }
    if inputs.truth is not None:
        centres_vox = occ.voxel_centers(np.argwhere(grid_vox == OCCUPIED))
        centres_oct = occ.voxel_centers(np.argwhere(grid_oct == OCCUPIED))
        out["truth"] = {
            "voxel_map": _truth_summary(inputs.truth, centres_vox, res),
            "octomap": _truth_summary(inputs.truth, centres_oct, res),
        }
        # Who is right where they disagree on occupancy (voxel map's state first).
        for a, b in ((OCCUPIED, FREE), (FREE, OCCUPIED), (OCCUPIED, UNKNOWN), (UNKNOWN, OCCUPIED)):
            ijk = np.argwhere((grid_vox == a) & (grid_oct == b))
            key = f"{_STATES[a + 1]}/{_STATES[b + 1]}"
            out["truth"][key] = _truth_summary(inputs.truth, occ.voxel_centers(ijk), res)
    return out


# ------------------------------------------------------------------------------ the twin
def benchmark_mapping(
    scene: str = "orchard",
    seed: int = 0,
    package: str | None = None,
    repeats: int = 3,
    queries: int = 10_000,
    configurations: int = 50,
) -> dict[str, Any]:
    """Record the twin's inputs (:func:`record_twin_inputs`) and compare both maps on them
    (:func:`compare_maps`); the result also holds the recording's wall time."""
    import_octomap(package)  # fail before the twin is built
    t_rec, inputs = _timed(record_twin_inputs, scene, seed, configurations)
    result = compare_maps(inputs, package=package, repeats=repeats, queries=queries, seed=seed)
    result["record_s"] = t_rec
    return result


def table_rows(result: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(metric, voxel map, OctoMap) rows of a :func:`compare_maps` result."""
    ins, qr, qp = result["insert"], result["query_random"], result["query_probes"]
    mem = result["memory"]
    rays = result["rays_per_observation"]
    rows: list[tuple[str, str, str]] = []
    for kind, label in (("lidar", "LiDAR scan"), ("depth", "depth frame")):
        if kind in ins["voxel_map"]:
            rows.append(
                (
                    f"insert {label} ({rays[kind]:.0f} rays) [ms]",
                    f"{ins['voxel_map'][kind]['median_ms']:.1f} "
                    f"({ins['voxel_map_extent'][kind]['median_ms']:.1f} over OctoMap's extent)",
                    f"{ins['octomap'][kind]['median_ms']:.1f}",
                )
            )
    rows.append(
        (
            f"query {qr['points']} random points [ms]",
            f"{qr['voxel_map']['median_ms']:.2f}",
            f"{qr['octomap']['median_ms']:.2f}",
        )
    )
    if qp.get("configurations"):
        rows.append(
            (
                f"query one configuration's {qp['probes_per_configuration']:.0f} probes [ms]",
                f"{qp['voxel_map']['median_ms']:.3f}",
                f"{qp['octomap']['median_ms']:.3f}",
            )
        )
    rows.append(
        (
            "dense grid for the planner's snapshot [ms]",
            f"{result['voxel_snapshot_ms']:.0f}",
            f"{result['to_dense_ms']:.0f}",
        )
    )
    rows.append(
        (
            "memory [MB]",
            f"{mem['voxel_map_bytes'] / 1e6:.1f} "
            f"({mem['voxel_map_extent_bytes'] / 1e6:.1f} over OctoMap's extent)",
            f"{mem['octomap_bytes'] / 1e6:.1f} ({mem['octomap_box_only_bytes'] / 1e6:.1f} for"
            " the box's voxels alone)",
        )
    )
    ag = result["agreement"]
    rows.append(
        (
            "occupied voxels in the box",
            f"{ag['occupied_voxel_map']}",
            f"{ag['occupied_octomap']}",
        )
    )
    if "truth" in result:
        t = result["truth"]
        rows.append(
            (
                "occupied within 1 voxel of a world geom",
                f"{100 * t['voxel_map']['within_1_voxel']:.1f} %",
                f"{100 * t['octomap']['within_1_voxel']:.1f} %",
            )
        )
    return rows


def format_table(result: dict[str, Any]) -> str:
    """A Markdown table of a :func:`compare_maps` result, with the agreement beneath."""
    o = result["octomap"]
    lines = [
        f"| metric | voxel map | OctoMap ({o['distribution']} {o['version']}) |",
        "|---|---|---|",
    ]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in table_rows(result)]
    ag = result["agreement"]
    c = ag["counts"]
    lines.append("")
    lines.append(
        f"Agreement over the {ag['observed_by_either']} voxels either map observed: "
        f"{100 * ag['agreement_observed']:.2f} % (occupied IoU {ag['occupied_iou']:.3f}); "
        f"voxel map/OctoMap: free/free {c['free/free']}, occupied/occupied "
        f"{c['occupied/occupied']}, free/occupied {c['free/occupied']}, occupied/free "
        f"{c['occupied/free']}, unknown/free {c['unknown/free']}, free/unknown "
        f"{c['free/unknown']}, unknown/occupied {c['unknown/occupied']}, occupied/unknown "
        f"{c['occupied/unknown']}."
    )
    qp = result["query_probes"]
    if qp.get("configurations"):
        lines.append(
            f"Planner probes: {qp['configurations']} configurations, the collision verdict "
            f"agrees in {100 * qp['verdict_agreement']:.0f} % (in collision: voxel map "
            f"{qp['colliding_voxel_map']}, OctoMap {qp['colliding_octomap']})."
        )
    return "\n".join(lines)
