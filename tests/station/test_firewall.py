"""The truth firewall (issue 17, part 1): behind it the robot's parts hold nothing of the twin,
and what the sensors cannot have seen does not reach the planner's scene."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
import pytest

from locoharv.mission.sensed_world import SensedWorld
from locoharv.robot.interface import Robot
from locoharv.robot.model import robot_spec
from locoharv.sim import Simulator, build_world, load_scene
from locoharv.sim.backend import SimRobot
from locoharv.station.firewall import RobotPort, truth_reachable
from locoharv.station.station import Station, StationConfig, TwinBackend, build_station

ORCHARD_SEED = 4


def _parts(station: Station) -> list[tuple[str, Any]]:
    return [
        ("mission", station.mission),
        ("planner", station.planner),
        ("world", station.world),
        ("locator", station.locator),
        ("operator", station.operator),
    ]


def test_the_port_is_the_robot_protocol_and_nothing_more() -> None:
    def public(cls: type) -> set[str]:
        return {n for n in dir(cls) if not n.startswith("_")}

    assert public(RobotPort) == public(Robot)
    port = RobotPort(object())  # type: ignore[arg-type]
    with pytest.raises(AttributeError):  # slots: nothing can be hung on it
        port.sim = None  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def backend() -> TwinBackend:
    sim = Simulator(build_world(load_scene("orchard"), seed=ORCHARD_SEED))
    return TwinBackend(sim, SimRobot(sim, np.random.default_rng(0)), 1, 2)


def test_camera_frames_through_the_port_carry_no_true_masks(backend: TwinBackend) -> None:
    frame = RobotPort(backend.robot).camera_frame()
    assert frame.rgb.any() and not frame.segmentation.any()
    assert not frame.depth_segmentation.any()
    assert RobotPort(backend.robot, true_masks=True).camera_frame().segmentation.any()


def test_a_camera_station_holds_nothing_of_the_twin(backend: TwinBackend) -> None:
    station = build_station(StationConfig(perception="camera"), backend)
    assert isinstance(station.robot, RobotPort)
    assert isinstance(station.world, SensedWorld)
    assert truth_reachable(_parts(station), forbidden=[backend.sim.model]) == []
    # The audit finds the twin where it is: the twin world and the lab's motion capture.
    twin = build_station(StationConfig(perception="camera", world="twin"), backend)
    found = truth_reachable(_parts(twin), forbidden=[backend.sim.model])
    assert any("Simulator" in p for p in found)
    mocap = build_station(StationConfig(perception="mocap", world="sensed"), backend)
    found = truth_reachable(_parts(mocap), forbidden=[backend.sim.model])
    assert any(p.startswith("locator") for p in found)


def _sense(move: tuple[int, np.ndarray] | None) -> tuple[Any, Any, Any]:
    """The raw LiDAR points and depth image, and the sensed scene, with the robot 1.3 m in
    front of the middle tree and geom ``move[0]`` shifted by ``move[1]`` [m]."""
    world = build_world(load_scene("orchard"), seed=ORCHARD_SEED)
    if move is not None:
        world.model.geom_pos[move[0]] += move[1]
    sim = Simulator(world)
    tree = min(world.trees, key=lambda t: abs(float(t.base[1])))
    sim.base.teleport(float(tree.base[0]) - 1.3, float(tree.base[1]), 0.0)
    sim.base.apply(sim.data)
    mujoco.mj_forward(sim.model, sim.data)
    port = RobotPort(SimRobot(sim, np.random.default_rng(7)))
    scan, frame = port.lidar_scan(), port.camera_frame()
    sensed = SensedWorld(port, robot_spec().compile())
    sensed.observe_scan(scan)
    sensed.observe_frame(frame)
    return scan.points, frame.depth, sensed.planning_scene(None)


def _tree_geoms(behind: bool) -> list[int]:
    """The middle tree's geoms: the ones behind its trunk (seen from the robot), farthest
    first, or the trunk's."""
    world = build_world(load_scene("orchard"), seed=ORCHARD_SEED)
    m = world.model
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    tree = min(world.trees, key=lambda t: abs(float(t.base[1])))
    bodies = {m.body(tree.name).id} | {m.body(b).id for b in tree.leaf_bodies}
    geoms = [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in bodies]
    if not behind:
        return [g for g in geoms if int(m.geom_bodyid[g]) == m.body(tree.name).id][:1]
    x0 = float(tree.base[0])
    far = [g for g in geoms if float(data.geom_xpos[g][0]) > x0 + 0.25]
    return sorted(far, key=lambda g: -float(data.geom_xpos[g][0]))


def test_what_the_sensors_cannot_see_leaves_the_planners_scene_unchanged() -> None:
    points0, depth0, scene0 = _sense(None)
    # A branch or leaf cluster behind the tree, moved 5 cm further back: the first whose move
    # leaves every LiDAR return and depth pixel as it was (nothing saw it).
    for geom in _tree_geoms(behind=True)[:6]:
        points, depth, scene = _sense((geom, np.array([0.05, 0.0, 0.0])))
        if np.array_equal(points, points0) and np.array_equal(depth, depth0):
            break
    else:
        pytest.fail("every geom behind the tree is in view of the LiDAR or the camera")
    assert np.array_equal(scene.occupancy.grid, scene0.occupancy.grid)
    np.testing.assert_array_equal(scene.world_qpos, scene0.world_qpos)
    np.testing.assert_array_equal(scene.X_WB, scene0.X_WB)
    # The trunk in front, moved as far: the sensors see it and so does the scene.
    trunk = _tree_geoms(behind=False)[0]
    points, _, scene = _sense((trunk, np.array([-0.05, 0.0, 0.0])))
    assert not np.array_equal(points, points0)
    assert not np.array_equal(scene.occupancy.grid, scene0.occupancy.grid)
    assert math.isfinite(float(scene.X_WB[0, 3]))
