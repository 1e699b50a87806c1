"""OctoMap against the voxel map: on a wall both mark the wall occupied and the space before it
free, and the comparison's bookkeeping (depth back-projection, confusion counts) is exact."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from locoharv.errors import MissingExtraError, UnknownNameError
from locoharv.experiments import bench_octomap as bo
from locoharv.experiments import mapping_inputs as mi
from locoharv.mapping.occupancy import VoxelOccupancy

RES = 0.02  # [m]
ORIGIN = np.array([-0.5, -1.0, -1.0])  # [m], a multiple of RES: OctoMap's voxels are the map's
SIZE = np.array([2.0, 2.0, 2.0])  # [m]
WALL_X = 1.0 + 1e-3  # [m], inside a voxel, not on its face
K = np.array([[433.0, 0.0, 319.5], [0.0, 433.0, 239.5], [0.0, 0.0, 1.0]])  # [px]
# The depth camera at the origin looking along +x (optical z), image x along -y, y along -z.
X_W_DEPTH = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


def _wall_points() -> np.ndarray:
    """LiDAR-like returns on the wall x = WALL_X, |y|, |z| < 0.5 m, on a 1 cm lattice, (n, 3)."""
    y, z = np.meshgrid(np.arange(-0.5, 0.5, 0.01), np.arange(-0.5, 0.5, 0.01))
    return np.stack([np.full(y.size, WALL_X), y.ravel(), z.ravel()], axis=1)


def _wall_depth() -> np.ndarray:
    """A 640 × 480 depth image of the same wall: z-depth WALL_X where the wall is, else 0."""
    v, u = np.mgrid[0:480, 0:640].astype(float)
    y = -(u - K[0, 2]) * WALL_X / K[0, 0]
    z = -(v - K[1, 2]) * WALL_X / K[1, 1]
    return np.where((np.abs(y) < 0.5) & (np.abs(z) < 0.5), WALL_X, 0.0).astype(np.float32)


def _inputs() -> mi.MappingInputs:
    lidar = mi.Observation("lidar", _wall_points(), np.zeros(3), 4.0)
    depth = _wall_depth()
    cam = mi.Observation(
        "depth", bo.depth_points(depth, K, X_W_DEPTH, 160), np.zeros(3), 3.0, depth, K, X_W_DEPTH
    )
    probes = (np.array([[WALL_X, 0.0, 0.0], [0.5, 0.0, 0.0]]), np.array([[0.5, 0.1, 0.1]]))
    return mi.MappingInputs((lidar, cam, lidar), RES, ORIGIN, SIZE, probes)


def test_depth_points_are_what_insert_depth_inserts() -> None:
    depth = _wall_depth()
    a = VoxelOccupancy(RES, ORIGIN, SIZE)
    a.insert_depth(depth, K, X_W_DEPTH)
    b = VoxelOccupancy(RES, ORIGIN, SIZE)
    b.insert_scan(bo.depth_points(depth, K, X_W_DEPTH, 160), np.zeros(3))
    np.testing.assert_array_equal(a.log_odds_grid, b.log_odds_grid)
    p = bo.depth_points(depth, K, X_W_DEPTH, 160)
    assert len(p) > 1000
    np.testing.assert_allclose(p[:, 0], WALL_X, atol=1e-9)


def test_both_maps_agree_on_a_wall() -> None:
    pytest.importorskip("pyoctomap")
    result = bo.compare_maps(_inputs(), package="pyoctomap", repeats=1, queries=2000)
    ag = result["agreement"]
    assert ag["voxels"] == int(np.prod(np.round(SIZE / RES)))
    assert ag["agreement_both_observed"] > 0.99
    assert ag["agreement_observed"] > 0.9
    assert ag["occupied_iou"] > 0.95
    assert ag["counts"]["free/occupied"] == 0
    # Every count is a voxel of the box.
    assert sum(ag["counts"].values()) == ag["voxels"]
    assert result["query_random"]["agreement"] > 0.99
    assert result["query_probes"]["verdict_agreement"] == 1.0
    assert result["query_probes"]["colliding_voxel_map"] == 1
    assert result["memory"]["octomap_bytes"] > 0
    assert set(result["insert"]["octomap"]) == {"lidar", "depth"}
    table = bo.format_table(result)
    assert "insert LiDAR scan" in table and "pyoctomap" in table


def test_wall_occupied_and_space_before_it_free_in_both() -> None:
    pytest.importorskip("pyoctomap")
    _, _, module = bo.import_octomap("pyoctomap")
    inputs = _inputs()
    occ = VoxelOccupancy(RES, ORIGIN, SIZE)
    tree = bo.new_octree(module, RES, occ.config)
    for obs in inputs.observations:
        bo.insert_voxels(occ, obs)
        bo.insert_octomap(tree, obs, occ.config.depth_max_width_px)
    octo = bo.OctomapQuery(tree)
    y, z = np.meshgrid(np.linspace(-0.4, 0.4, 9), np.linspace(-0.4, 0.4, 9))
    wall = np.stack([np.full(y.size, WALL_X), y.ravel(), z.ravel()], axis=1)
    assert occ.occupied(wall).all()
    assert octo.occupied(wall).all()
    for s in (0.25, 0.5, 0.9):  # on the lines of sight, up to five voxels before the wall
        front = s * wall
        assert (octo.labels(front) == bo.FREE).all()
        p = occ.probability(front)
        assert np.isfinite(p).all() and (p < 0.5).all()
    behind = wall + np.array([0.1, 0.0, 0.0])  # never observed
    assert (octo.labels(behind) == bo.UNKNOWN).all()
    assert np.isnan(occ.probability(behind)).all()
    # The dense grid from the octree holds the same verdicts as its queries.
    grid = bo.octomap_grid(tree, ORIGIN, occ.shape, RES)
    ijk, inside = occ.voxel_index(np.vstack([wall, 0.5 * wall, behind]))
    assert inside.all()
    expected = np.concatenate([np.full(81, bo.OCCUPIED), np.full(81, bo.FREE), np.full(81, -1)])
    np.testing.assert_array_equal(grid[tuple(ijk.T)], expected)


def test_confusion_counts() -> None:
    a = np.array([-1, 0, 0, 1, 1, 1], dtype=np.int8)
    b = np.array([-1, 0, 1, 1, 1, 0], dtype=np.int8)
    c = bo._confusion(a, b)
    assert c["counts"]["free/occupied"] == 1 and c["counts"]["occupied/free"] == 1
    assert c["observed_by_either"] == 5
    assert c["agreement_observed"] == pytest.approx(3 / 5)
    assert c["occupied_iou"] == pytest.approx(2 / 4)


def test_missing_or_unknown_binding(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(UnknownNameError, match="available: pyoctomap, octomap"):
        bo.import_octomap("octomap3")
    real = importlib.import_module

    def missing(name: str, package: str | None = None) -> object:
        if name in bo.OCTOMAP_PACKAGES:
            raise ImportError(name)
        return real(name, package)

    monkeypatch.setattr(bo.importlib, "import_module", missing)
    with pytest.raises(MissingExtraError, match=r"locoharv\[bench\]"):
        bo.import_octomap()


def test_cli_without_octomap_exits_with_the_extra(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from locoharv.cli import main

    def missing(package: str | None = None) -> object:
        raise MissingExtraError("pyoctomap", "bench")

    monkeypatch.setattr(bo, "import_octomap", missing)
    assert main(["bench", "mapping", "--repeats", "1"]) == 2
    err = capsys.readouterr().err
    assert "pip install 'locoharv[bench]'" in err and "Traceback" not in err
