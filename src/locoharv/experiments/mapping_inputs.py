"""The inputs of ``locoharv bench mapping``: LiDAR scans and wrist depth frames from the twin.

:func:`record_twin_inputs` places the robot at the scripted operator's stand-off in front of the
fruit nearest its start and takes one LiDAR scan and one wrist depth frame at the Spot arm's
ready pose and after each of a few arm poses, plus the occupancy probes the planner's collision
check sends for random arm configurations and the truth (distance of voxel centres to the
world's geoms). :mod:`locoharv.experiments.bench_octomap` compares the maps on them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.mapping.occupancy import OccupancyConfig, depth_points

__all__ = [
    "ARM_POSE_OFFSETS_RAD",
    "MappingInputs",
    "Observation",
    "depth_points",
    "record_twin_inputs",
]

logger = logging.getLogger(__name__)

# The Spot arm poses after the ready pose, as offsets from it [rad]: shoulder yaw, shoulder
# pitch, elbow, wrist pitch (joints 0, 1, 2, 4). The wrist pitches up towards the canopy
# (fruit hang 1-1.6 m up, the camera at the ready pose is 0.7 m up looking 13° down).
ARM_POSE_OFFSETS_RAD: tuple[tuple[float, float, float, float], ...] = (
    (0.0, 0.0, 0.0, -0.5),
    (0.35, -0.2, 0.0, -0.45),
    (-0.35, -0.2, 0.0, -0.45),
)


@dataclass(frozen=True)
class Observation:
    """One sensor input, the same for both maps.

    Attributes:
        kind: ``lidar`` (``points_W`` are the returns) or ``depth`` (``depth``, ``K``,
            ``X_W_depth``; ``points_W`` is :func:`depth_points` of them).
        points_W: returns in the world frame, (n, 3) [m].
        origin_W: the sensor's origin in the world frame, (3,) [m].
        max_range_m: returns farther than this only clear space up to it [m].
        depth: the z-depth image, (H, W) [m] (0: no depth), for ``depth``.
        K: its camera matrix, (3, 3) [px].
        X_W_depth: the optical frame's world pose, (4, 4) [m].
    """

    kind: Literal["lidar", "depth"]
    points_W: NDArray[np.float64]
    origin_W: NDArray[np.float64]
    max_range_m: float
    depth: NDArray[np.float32] | None = None
    K: NDArray[np.float64] | None = None
    X_W_depth: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class MappingInputs:
    """What both maps are built from and checked against.

    Attributes:
        observations: the inputs in the order inserted.
        resolution_m: voxel edge [m].
        origin: the voxel map's minimum corner, (3,) [m], a multiple of ``resolution_m``.
        size: its extent, (3,) [m].
        probe_sets: the planner's occupancy probes, one (k, 3) [m] array per configuration.
        truth: distance [m] from world points (n, 3) to the nearest world geom (not the
            robot's), capped a little above two voxels; None: no truth.
        source: how the inputs were made (scene, seed, poses), for the report.
    """

    observations: tuple[Observation, ...]
    resolution_m: float
    origin: NDArray[np.float64]
    size: NDArray[np.float64]
    probe_sets: tuple[NDArray[np.float64], ...] = ()
    truth: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None
    source: dict[str, Any] = field(default_factory=dict)


# ------------------------------------------------------------------------------- OctoMap
def record_twin_inputs(
    scene: str = "orchard",
    seed: int = 0,
    configurations: int = 50,
    arm_poses: Sequence[Sequence[float]] = ARM_POSE_OFFSETS_RAD,
    standoff_m: float = 1.15,
    reach_in_m: float = 0.5,
) -> MappingInputs:
    """Record LiDAR scans and wrist depth frames in the twin (module docstring).

    Args:
        scene: scene name; in a ``walk`` scene the robot is placed at the stand-off in front
            of the fruit nearest its start.
        seed: world seed (also the sensors' noise and the probe configurations).
        configurations: arm configurations whose occupancy probes are recorded.
        arm_poses: Spot arm offsets from its ready pose (shoulder yaw, shoulder pitch, elbow,
            wrist pitch) [rad]; a scan and a frame at the ready pose and after each.
        standoff_m: horizontal distance from the base to the fruit [m] (the trial's).
        reach_in_m: half of the probe configurations have the base this much nearer the
            fruit [m].

    Returns:
        The observations in a box of the sensed world's size around the body, the probes, and
        the truth (distance to the world's geoms at the end).
    """
    import mujoco

    from locoharv.mapping.odometry import lidar_mount_pose
    from locoharv.mission.self_filter import RobotSelfFilter, robot_qpos
    from locoharv.mission.sensed_world import SensedWorldConfig
    from locoharv.mission.world import measured_scene
    from locoharv.planning.collision import CollisionChecker
    from locoharv.robot import spot_constants as sc
    from locoharv.robot.model import robot_spec
    from locoharv.sim.backend import SimRobot
    from locoharv.sim.fruit import fruit_center_and_axis
    from locoharv.sim.lidar import VISIBLE_GEOM_GROUPS
    from locoharv.sim.scene import load_scene
    from locoharv.sim.simulator import Simulator
    from locoharv.sim.world import build_world

    sw = SensedWorldConfig()
    res = sw.resolution_m
    scene_config = load_scene(scene, {"wind": {"enabled": False}})
    world = build_world(scene_config, seed)
    sim = Simulator(world)
    if scene_config.approach == "walk" and world.fruits:
        x0, y0, _ = world.robot_start
        centres = [fruit_center_and_axis(sim.data, h)[0] for h in world.fruits]
        c = min(centres, key=lambda p: math.hypot(p[0] - x0, p[1] - y0))
        d = math.hypot(x0 - c[0], y0 - c[1]) or 1.0
        gx, gy = c[0] + standoff_m * (x0 - c[0]) / d, c[1] + standoff_m * (y0 - c[1]) / d
        sim.base.teleport(gx, gy, math.atan2(c[1] - gy, c[0] - gx))
        sim.base.apply(sim.data)
        mujoco.mj_forward(sim.model, sim.data)
    rng = np.random.default_rng(seed)
    robot = SimRobot(sim, rng)
    sim.step(0.5)

    robot_model = robot_spec().compile()
    self_filter = RobotSelfFilter(robot_model, sw.self_padding_m)
    X_WB0 = robot.body_pose()
    origin = (
        np.floor((X_WB0[:3, 3] - (sw.half_extent_m, sw.half_extent_m, sw.below_body_m)) / res) * res
    )
    size = np.array([2 * sw.half_extent_m, 2 * sw.half_extent_m, sw.below_body_m + sw.above_body_m])
    width = OccupancyConfig().depth_max_width_px

    observations: list[Observation] = []
    ready = np.array(sc.ARM_READY_Q)
    poses = [np.zeros(4), *(np.asarray(p, dtype=float) for p in arm_poses)]
    try:
        for k, offset in enumerate(poses):
            if k:
                q = ready.copy()
                q[[0, 1, 2, 4]] += offset
                sim.release_hand()
                sim.set_arm_target("spot_arm", q, 1.0)
                sim.step(1.5)
                sim.hold_hand()
            measured = measured_scene(robot)
            self_filter.set_state(measured.arms, measured.X_WB)
            scan = robot.lidar_scan()
            X = measured.X_WB @ lidar_mount_pose()
            p = np.asarray(scan.points, dtype=float).reshape(-1, 3)
            p = p[np.isfinite(p).all(axis=1)] @ X[:3, :3].T + X[:3, 3]
            p = p[~self_filter(p, sw.lidar_self_padding_m)]
            observations.append(Observation("lidar", p, X[:3, 3].copy(), sw.lidar_range_m))
            frame = robot.camera_frame()
            i = frame.depth_intrinsics
            K = np.array([[i.fx, 0.0, i.cx], [0.0, i.fy, i.cy], [0.0, 0.0, 1.0]], dtype=float)
            X_Wd = np.asarray(frame.X_W_depth, dtype=float)
            depth = np.array(frame.depth, dtype=np.float32)
            depth[~np.isfinite(depth)] = 0.0
            # Pixels on the robot get no depth, in the subsampled image both maps read.
            stride = max(1, math.ceil(depth.shape[1] / width))
            sub = depth[stride // 2 :: stride, stride // 2 :: stride]
            v, u = np.nonzero(sub > 0)
            pts = depth_points(depth, K, X_Wd, width)
            on_robot = np.asarray(self_filter(pts), dtype=bool)
            sub[v[on_robot], u[on_robot]] = 0.0
            depth[stride // 2 :: stride, stride // 2 :: stride] = sub
            observations.append(
                Observation(
                    "depth",
                    depth_points(depth, K, X_Wd, width),
                    X_Wd[:3, 3].copy(),
                    sw.depth_range_m,
                    depth,
                    K,
                    X_Wd,
                )
            )
        arms_now = measured_scene(robot).arms
        X_WB = robot.body_pose()
    finally:
        robot.close()

    # The planner's probes: what CollisionChecker sends the map for random arm configurations.
    recorder = _ProbeRecorder(res)
    checker = CollisionChecker(robot_model, occupancy=recorder)
    # Half of them with the base stepped ``reach_in_m`` towards the tree, so that some
    # configurations reach into the canopy and the maps' collision verdicts can differ.
    X_in = X_WB.copy()
    X_in[:3, 3] += reach_in_m * X_WB[:3, 0]
    probe_rng = np.random.default_rng(seed + 1)
    arms = checker.arms
    for base, count in ((X_WB, configurations - configurations // 2), (X_in, configurations)):
        checker.set_state(robot_qpos(robot_model, arms_now, base))
        tries = 0
        while len(recorder.calls) < count and tries < 50 * configurations:
            arm = arms[tries % len(arms)]
            lim = checker.joint_limits(arm)
            checker.is_valid({arm: probe_rng.uniform(lim[:, 0], lim[:, 1])})
            tries += 1

    truth = _world_distance(world, sim.data, VISIBLE_GEOM_GROUPS, 2.5 * res)
    return MappingInputs(
        observations=tuple(observations),
        resolution_m=res,
        origin=origin,
        size=size,
        probe_sets=tuple(recorder.calls),
        truth=truth,
        source={
            "scene": scene,
            "seed": seed,
            "arm_poses": len(poses),
            "body_xy_m": [float(v) for v in X_WB0[:2, 3]],
            "standoff_m": standoff_m,
            "probes_reach_in_m": reach_in_m,
            "wind": False,
        },
    )


class _ProbeRecorder:
    """An ``OccupancyQuery`` that answers "free" and keeps every batch of points asked."""

    def __init__(self, resolution_m: float) -> None:
        self.resolution_m = resolution_m
        self.calls: list[NDArray[np.float64]] = []

    def occupied(self, points_W: ArrayLike) -> NDArray[np.bool_]:
        p = np.array(points_W, dtype=np.float64).reshape(-1, 3)
        self.calls.append(p)
        return np.zeros(len(p), dtype=bool)


def _world_distance(
    world: Any, data: Any, groups: Sequence[int], cap_m: float
) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """Distance [m] from points to the nearest visible geom that is not the robot's (capped at
    ``cap_m``): ``mj_geomDistance`` from a point-sized sphere, on a copy of the world with that
    sphere added, at ``data``'s state."""
    import mujoco

    from locoharv.planning.robot_geometry import subtree_mask
    from locoharv.robot.spec import LOCOHARV3

    spec = world.spec.copy()
    body = spec.worldbody.add_body(name="bench_truth_probe", mocap=True)
    body.add_geom(
        name="bench_truth_probe",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[1e-4, 0.0, 0.0],
        contype=0,
        conaffinity=0,
        group=5,
    )
    m = spec.compile()
    d = mujoco.MjData(m)
    d.qpos[:] = data.qpos
    mujoco.mj_forward(m, d)
    probe = m.geom("bench_truth_probe").id
    robot_body = subtree_mask(m, m.body(LOCOHARV3.root_body).id)
    candidates = np.flatnonzero(~robot_body[m.geom_bodyid] & np.isin(m.geom_group, list(groups)))
    candidates = candidates[candidates != probe]
    centres = d.geom_xpos[candidates].copy()
    reach = m.geom_rbound[candidates] + cap_m
    unbounded = (m.geom_rbound[candidates] == 0) | (
        m.geom_type[candidates] == mujoco.mjtGeom.mjGEOM_HFIELD
    )

    def distance(points: NDArray[np.float64]) -> NDArray[np.float64]:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(pts), cap_m)
        fromto = np.zeros(6)
        for i, p in enumerate(pts):
            near = unbounded | (np.linalg.norm(centres - p, axis=1) <= reach)
            d.geom_xpos[probe] = p
            best = cap_m
            for g in candidates[near]:
                best = min(best, mujoco.mj_geomDistance(m, d, probe, int(g), best, fromto))
                if best <= 0.0:
                    break
            out[i] = best
        return out

    return distance


# ------------------------------------------------------------------------------ entry points
