"""The twin's side of a station: its world model, motion capture and the operator's helpers.

What here reads the simulator is the twin playing a part the real world plays: the lab's
motion-capture system (:class:`MocapLocator`), the planning world copied from the twin's state
(:class:`TwinWorld`, until the sensed world replaces it), the association of an estimate with the
model's fruit bodies (:class:`FruitAssociator`), and where a scripted operator walks.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.mission.aim import survey_pose
from locoharv.mission.locator import FruitEstimate
from locoharv.mission.operator import standoff_goal
from locoharv.mission.world import measured_scene
from locoharv.perception.detector import Detections
from locoharv.planning.planner import TriManualPlanner
from locoharv.planning.scene import FruitBodies, PlanningScene
from locoharv.robot.interface import Robot
from locoharv.robot.transforms import inverse, matrix_from_quat, rotation_angle
from locoharv.sim.base import base_qpos_address
from locoharv.sim.fruit import FruitHandle, fruit_center_and_axis
from locoharv.sim.mocap import MocapConfig, MotionCapture, calibration_error
from locoharv.sim.simulator import Simulator
from locoharv.sim.world import World

__all__ = [
    "MIN_INSTANCE_PX",
    "FruitAssociator",
    "MocapLocator",
    "OracleDetector",
    "TwinWorld",
    "choose_target",
    "fruit_bodies",
    "survey_spot_arm",
]

logger = logging.getLogger(__name__)

# Smallest instance the oracle reports, and evaluation counts, as a fruit [px].
MIN_INSTANCE_PX = 30


class MocapLocator:
    """The lab's motion capture on every fruit (twin only), as its client receives it.

    Each fruit carries markers on its skin (:class:`~locoharv.sim.mocap.MotionCapture`): the
    system exposes frames at its rate, markers the arms (or anything else) hide from the
    cameras drop out, and a frame reaches the mission ``latency_s`` after its exposure. The
    tracked body is the fruit, whose frame origin is its abscission point (the top), z along
    its axis; the centre is the measured pose minus half the fruit's length along that axis.

    The mission works in the robot's frame W (Spot's odometry). The lab registers the mocap
    frame M to it once, when the locator starts, from one reading of the robot's body in both
    frames at the same instant (markers on Spot's body; Spot's reported body pose):
    X_WM = X_W_body · δ · X_M_body⁻¹, δ the calibration's error
    (:func:`~locoharv.sim.mocap.calibration_error`), a rotation about the body's origin and a
    shift. Every pose after is mapped with that X_WM.

    A fruit whose newest received frame is a dropout is not reported: the mission sees nothing
    of it, as a client of a NatNet or VRPN stream gets no valid pose of an untracked body.

    Args:
        sim: the simulator (its data is what the cameras of the mocap system see).
        rng: the marker noise's and the calibration error's generator.
        robot: the robot whose reported body pose defines W; None: W is the mocap frame and
            the calibration exact.
    """

    def __init__(
        self, sim: Simulator, rng: np.random.Generator, robot: Robot | None = None
    ) -> None:
        config = sim.world.scene.mocap
        if config is None:
            logger.warning(
                "scene %r has no motion capture; mocap uses the default system",
                sim.world.scene.name,
            )
            config = MocapConfig()
        self.X_WM = np.eye(4)
        if robot is not None:
            X_W_body = np.asarray(robot.body_pose(), dtype=float)
            delta = calibration_error(config, rng)
            self.X_WM = X_W_body @ delta @ inverse(sim.body_pose("body"))
            logger.debug(
                "mocap registered to the robot's frame: %.1f mm, %.2f° off",
                1e3 * float(np.linalg.norm(delta[:3, 3])),
                math.degrees(float(rotation_angle(delta[:3, :3]))),
            )
        self._trackers: list[tuple[FruitHandle, MotionCapture]] = []
        for handle in sim.world.fruits:
            mocap = MotionCapture(sim.model, handle.body, config, marker_geom=handle.geoms[0])
            mocap.attach(sim, rng)
            self._trackers.append((handle, mocap))

    @property
    def dropout_fraction(self) -> float:
        """Fraction of the frames exposed so far that were dropouts, over every fruit [-]."""
        frames = sum(m.frames for _, m in self._trackers)
        return sum(m.dropouts for _, m in self._trackers) / frames if frames else 0.0

    def locate(self, robot: Robot) -> list[FruitEstimate]:
        """Every tracked fruit's pose in the newest frame received by now, in W."""
        now = robot.time()
        R_WM, p_WM = self.X_WM[:3, :3], self.X_WM[:3, 3]
        out = []
        for handle, mocap in self._trackers:
            frame = mocap.received(now)
            if frame is None or frame[1] is None:
                continue
            sample = frame[1]
            axis = R_WM @ matrix_from_quat(sample.quat)[:, 2]
            centre = R_WM @ sample.position + p_WM - axis * 0.5 * handle.length_m
            out.append(FruitEstimate(centre, axis, handle.length_m, 1.0, "mocap", sample.time))
        return out


def choose_target(world: World, sim: Simulator) -> int:
    """The fruit a trial goes for: in the lab the one on the rig; in the orchard the fruit
    facing the robot's start whose tree is nearest, lowest first among near ties (the one an
    operator would walk to)."""
    if len(world.fruits) == 1:
        return 0
    x0, y0, _ = world.robot_start
    best, best_key = 0, (math.inf, math.inf)
    for handle in world.fruits:
        centre, _ = fruit_center_and_axis(sim.data, handle)
        d = math.hypot(centre[0] - x0, centre[1] - y0)
        key = (round(d, 1), float(centre[2]))
        if key < best_key:
            best, best_key = handle.index, key
    return best


def survey_spot_arm(
    sim: Simulator,
    planner: TriManualPlanner,
    target: FruitHandle,
    standoff_m: float,
    from_xy: ArrayLike,
) -> tuple[NDArray[np.float64], str]:
    """The Spot arm pose the operator aims the camera with (:func:`survey_pose`), checked with
    the base where the operator will stand it: ``standoff_m`` [m] from ``target``, coming from
    ``from_xy`` (x, y in the world [m]; a fruit beside the trunk puts the trunk or a branch in
    the way of some poses); and a log message when no pose is clear of the tree there."""
    world = sim.world
    centre, _ = fruit_center_and_axis(sim.data, target)
    height_B = float(centre[2] - sim.body_pose("body")[2, 3])
    gx, gy, yaw = standoff_goal(from_xy, centre, standoff_m)
    qpos = sim.data.qpos.copy()
    base = base_qpos_address(world.model)
    qpos[base : base + 2] = gx, gy
    qpos[base + 3 : base + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    fruit_B = np.array([standoff_m, 0.0, height_B])
    at_standoff = PlanningScene(arms={}, X_WB=sim.body_pose("body"), world_qpos=qpos)
    try:
        return survey_pose(fruit_B, planner.arm_validity(at_standoff, "spot_arm")), ""
    except ValueError:
        # Every pose meets the tree there: check self-collision only (at the start, clear
        # of trees), as an operator would aim the camera and then mind the branches.
        here = PlanningScene(arms={}, X_WB=sim.body_pose("body"), world_qpos=sim.data.qpos)
        survey = survey_pose(fruit_B, planner.arm_validity(here, "spot_arm"))
        return survey, "no survey pose is clear of the tree at the stand-off; self-collision only"


class FruitAssociator:
    """``associate(center_W)``: the model fruit within 15 cm of an estimate, for the grasp ACM.

    It remembers the fruit each estimate was matched to when the mission used it
    (:meth:`matched`): the truth of a trial must judge the fruit the arms went for, and after
    the harvest that fruit is in the cage while a neighbour may hang where it hung. A world
    model that never asks (the sensed world) leaves that to :meth:`nearest` at the estimate's
    own time, from the fruit centres it records every ``HISTORY_PERIOD_S`` (:meth:`record`).
    """

    HISTORY_PERIOD_S = 0.1
    HISTORY_LENGTH = 6000  # 10 min at 10 Hz: a trial fits, a console session keeps the last

    def __init__(
        self,
        world: World,
        sim: Simulator,
        to_world: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
    ) -> None:
        self._world = world
        self._sim = sim
        self._to_world = to_world
        self._matched: dict[tuple[float, ...], int] = {}
        self._history: deque[tuple[float, NDArray[np.float64]]] = deque(maxlen=self.HISTORY_LENGTH)

    def record(self) -> None:
        """Record every fruit's centre from now on, every ``HISTORY_PERIOD_S`` of sim time."""
        self._snapshot()
        self._sim.add_observer(self._snapshot, self.HISTORY_PERIOD_S)

    def _snapshot(self) -> None:
        self._history.append((float(self._sim.time), self._centres_now()))

    def _centres_now(self) -> NDArray[np.float64]:
        data = self._sim.data
        return np.array([fruit_center_and_axis(data, h)[0] for h in self._world.fruits])

    def _centres_at(self, time: float | None) -> NDArray[np.float64]:
        """The centres at the last record at or before ``time`` (None, or nothing recorded
        then: now)."""
        if time is not None:
            for t, centres in reversed(self._history):
                if t <= time + 1e-9:
                    return centres
        return self._centres_now()

    def nearest(
        self, center_W: ArrayLike, within_m: float = 0.15, time: float | None = None
    ) -> FruitHandle | None:
        """The fruit whose centre was nearest ``center_W`` at ``time`` (None: now; from the
        record, :meth:`record`), within ``within_m`` (else None). ``center_W`` is in the
        robot's frame; ``to_world`` (if given) maps it into the twin's world (the robot's
        odometry drift undone)."""
        point = np.asarray(center_W, dtype=float)
        if self._to_world is not None:
            point = self._to_world(point)
        centres = self._centres_at(time)
        if not len(centres):
            return None
        d = np.linalg.norm(centres - point, axis=1)
        i = int(np.argmin(d))
        return self._world.fruits[i] if float(d[i]) < within_m else None

    def __call__(self, center_W: NDArray[np.float64]) -> FruitBodies | None:
        best = self.nearest(center_W)
        if best is None:
            return None
        self._matched.setdefault(_key(center_W), best.index)
        return fruit_bodies(self._world, best)

    def matched(self, center_W: ArrayLike) -> int | None:
        """Index of the fruit ``center_W`` was first matched to, or None if never asked."""
        return self._matched.get(_key(center_W))


def _key(center_W: ArrayLike) -> tuple[float, ...]:
    return tuple(float(v) for v in np.asarray(center_W, dtype=float).ravel())


def fruit_bodies(world: World, target: FruitHandle) -> FruitBodies:
    """The target's bodies for the planner, every other fruit and stem as a neighbour."""
    others = [h for h in world.fruits if h is not target]
    neighbours = tuple(b for h in others for b in (h.body, *h.peduncle_bodies))
    return FruitBodies(target.body, target.peduncle_bodies, neighbours)


class TwinWorld:
    """The planning world copied from the twin's state: the robot as measured, every body of
    the world where the twin has it, the target's bodies by association.

    Args:
        sim: the twin.
        robot: the robot (its measured joints and body pose).
        associate: the estimate's bodies in the model (:class:`FruitAssociator`).
    """

    def __init__(
        self,
        sim: Simulator,
        robot: Robot,
        associate: Callable[[NDArray[np.float64]], FruitBodies | None],
    ) -> None:
        self._sim = sim
        self._robot = robot
        self._associate = associate

    def planning_scene(self, target: FruitEstimate | None) -> PlanningScene:
        """The scene now, with ``target``'s bodies allowed for the grasp."""
        bodies = None if target is None else self._associate(target.center_W)
        return replace(
            measured_scene(self._robot),
            world_qpos=self._sim.data.qpos,
            fruit=bodies if bodies is not None else FruitBodies(),
        )


class OracleDetector:
    """A 'detector' that returns the twin's true instance masks (score 1): evaluates the pose
    pipeline on its own, with perfect segmentation. For evaluation only."""

    def __init__(self) -> None:
        self.segmentation: NDArray[np.int32] | None = None

    def __call__(self, rgb: NDArray[np.uint8]) -> Detections:
        seg = self.segmentation
        h, w = rgb.shape[:2]
        if seg is None:
            return Detections.empty(h, w)
        ids = [
            int(i)
            for i in np.unique(seg)
            if i > 0 and np.count_nonzero(seg == i) >= MIN_INSTANCE_PX
        ]
        masks = np.stack([seg == i for i in ids]) if ids else np.zeros((0, h, w), bool)
        boxes = np.zeros((len(ids), 4), np.float32)
        for n, m in enumerate(masks):
            ys, xs = np.nonzero(m)
            boxes[n] = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        return Detections(boxes, np.ones(len(ids), np.float32), np.zeros(len(ids), np.int64), masks)
