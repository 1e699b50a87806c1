"""One harvest trial in the twin: world, robot, locator, planner, operator, mission, truth.

:func:`run_trial` is what ``locoharv harvest`` runs per trial (paper sec. VI):

1. the world is drawn from ``(scene, world seed)``, the world seed derived from the
   experiment's seed and the trial index (:func:`trial_seeds`), and settles for a moment;
2. the robot is :class:`~locoharv.sim.backend.SimRobot`; the fruit's pose comes from a
   :class:`MocapLocator` (the lab: motion capture on the fruit with noise) or a
   :class:`~locoharv.mission.locator.CameraLocator` (the shipped ONNX detector, or the twin's
   oracle masks when no model is shipped, with a warning);
3. the scripted operator localises with KISS-ICP LiDAR odometry over ``robot.lidar_scan()`` and
   walks to a stand-off pose in front of the target fruit (orchard); in the lab the robot starts
   in front of the rig;
4. the mission (``mission.state_machine``) harvests one target;
5. the twin's truth decides the outcome (:func:`truth_outcome`): the detachment monitor's events
   and where the fruit ended up.

The whole trial is a pure function of ``(config, seed, trial)``: every random draw comes from
generators seeded from them, and the planner's OMPL seed is fixed.

A 10 Hz recording of the three end-effector poses (positions and ZYX Euler angles), the target's
pose, the base and every joint (:class:`TrialRecording`) is what the report plots as the paper's
Fig. 8.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import UnknownNameError
from locoharv.experiments.eval_perception import OracleDetector
from locoharv.mapping.odometry import LidarOdometry
from locoharv.mission.locator import CameraLocator, FruitEstimate, FruitLocator
from locoharv.mission.operator import ScriptedOperator, TargetHint, standoff_goal
from locoharv.mission.outcomes import Outcome
from locoharv.mission.state_machine import (
    HarvestPlanner,
    Mission,
    MissionConfig,
    MissionResult,
    MissionState,
)
from locoharv.perception.detector import DEFAULT_MODEL, Detector, OnnxSegmenter
from locoharv.planning.planner import FruitBodies, PlannerConfig, TriManualPlanner
from locoharv.planning.sequence import HARVEST_PHASE
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.arms import ARMS, arm_chain, arm_joints
from locoharv.robot.interface import Robot
from locoharv.sim.backend import SimRobot
from locoharv.sim.base import base_qpos_address
from locoharv.sim.fruit import FruitHandle, FruitState, fruit_center_and_axis
from locoharv.sim.leg_odometry import LegOdometry
from locoharv.sim.mocap import MotionCapture
from locoharv.sim.scene import load_scene
from locoharv.sim.simulator import Simulator
from locoharv.sim.world import World, build_world

__all__ = [
    "FruitAssociator",
    "MocapLocator",
    "TrialConfig",
    "TrialRecording",
    "TrialResult",
    "choose_target",
    "run_trial",
    "survey_pose",
    "trial_seeds",
    "truth_outcome",
]

logger = logging.getLogger(__name__)

PERCEPTION_CHOICES = ("mocap", "camera")
# The fruit is in the cage when its centre is this close to the cage's tool point: inside the
# ring (radius dac.CAGE_RING_RADIUS_M) plus the fingers' reach above it [m].
IN_CAGE_DISTANCE_M = dac.CAGE_RING_RADIUS_M + dac.CAGE_FINGER_LENGTH_M
# Recorded end-effector frames: the Spot arm's hand (the dual-arm mount), pincher, cage.
_RECORDED_SITES = {"spot_hand": "hand", "left_ee": "left_ee", "right_ee": "right_ee"}
# Every recorded pose (the end-effectors, the target fruit, the base).
POSES = (*_RECORDED_SITES, "target", "base")
# The survey view: the camera about 0.5 m from the fruit (the D435i needs more than 0.28 m,
# REFERENCE.md; the fruit then fills a good part of the image) [m], and the wrist pitch kept
# clear of the forearm (it hits the wrist roll link beyond about 100°) [rad].
SURVEY_DISTANCE_M = 0.5
SURVEY_MAX_WRIST_RAD = math.radians(70.0)
# Mission outcomes that mean the whole sequence ran and the grasp was checked.
_SEQUENCE_RAN = (Outcome.SUCCESS, Outcome.SLIP, Outcome.DETACH_FAILURE)


@dataclass(frozen=True)
class TrialConfig:
    """One trial's set-up.

    Attributes:
        scene: scene name (``lab``, ``orchard``).
        perception: where the fruit's pose comes from: ``mocap`` (the lab's motion capture)
            or ``camera`` (detector + RGB-D pipeline on the wrist camera).
        attempts: attempts per fruit (1 = the paper's single attempt).
        mission: the mission's settings (``attempts`` overrides ``attempts_per_fruit``).
        planner: the planner's settings.
        settle_s: physics time before the trial starts (the fruit settles on its stem) [s].
        standoff_m: horizontal distance from the base to the target fruit the scripted
            operator walks to [m] (the fruit then lies in front of the Spot arm's ready pose).
        reposition_error_m: the scripted operator's 1-σ repositioning error per axis [m].
        record_rate_hz: recording rate [Hz].
        detector_model: ONNX model for ``camera`` perception; None: the shipped one.
        overrides: nested scene overrides merged over the scene file (``load_scene``), e.g.
            ``{"wind": {"gust_speed_m_s": 4.0}}`` for the sensitivity sweeps.
    """

    scene: str = "lab"
    perception: Literal["mocap", "camera"] = "mocap"
    attempts: int = 1
    mission: MissionConfig = field(default_factory=MissionConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    settle_s: float = 0.5
    standoff_m: float = 1.15
    reposition_error_m: float = 0.02
    record_rate_hz: float = 10.0
    detector_model: str | None = None
    overrides: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.perception not in PERCEPTION_CHOICES:
            raise UnknownNameError("perception", self.perception, PERCEPTION_CHOICES)
        if self.attempts < 1:
            raise ValueError(f"attempts must be >= 1, got {self.attempts}")


@dataclass
class TrialRecording:
    """Time series of one trial at a fixed rate (the report's Fig. 8).

    Attributes:
        times: simulation time of each sample, (n,) [s].
        series: named arrays, each (n, k):
            ``<pose>_position`` (k = 3) [m] and ``<pose>_euler_zyx`` (k = 3: yaw, pitch, roll
            of R = Rz(yaw)·Ry(pitch)·Rx(roll)) [rad] for ``spot_hand`` (the Spot arm's
            end-effector, the dual-arm mount), ``left_ee`` (pincher), ``right_ee`` (cage),
            ``target`` (the fruit's centre and body frame, z along its axis) and ``base``
            (truth); ``<arm>_q`` joint values [rad] for
            ``spot_arm``, ``left_arm``, ``right_arm``; ``end_effectors`` (pincher [m], cage
            finger [rad], roll [rad]) joint values.
        columns: column names per series.
        states: the mission state at each sample, (n,).
    """

    times: NDArray[np.float64]
    series: dict[str, NDArray[np.float64]]
    columns: dict[str, tuple[str, ...]]
    states: list[str]

    def __len__(self) -> int:
        return len(self.times)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary in the layout ``experiments.recording`` writes to MCAP:
        ``t``; per pose ``{"position", "euler_zyx"}``; ``joints`` per arm (and
        ``end_effectors``); ``states``; ``columns``."""
        out: dict[str, Any] = {"t": self.times.tolist()}
        for name in POSES:
            out[name] = {
                "position": self.series[f"{name}_position"].tolist(),
                "euler_zyx": self.series[f"{name}_euler_zyx"].tolist(),
            }
        joints = {arm: self.series[f"{arm}_q"].tolist() for arm in ARMS}
        joints["end_effectors"] = self.series["end_effectors"].tolist()
        out["joints"] = joints
        out["states"] = list(self.states)
        out["columns"] = {k: list(v) for k, v in self.columns.items()}
        return out


@dataclass
class TrialResult:
    """What one trial produced.

    Attributes:
        trial: trial index.
        seed: the experiment's seed.
        world_seed: the seed the world was drawn with.
        scene: scene name.
        perception: ``mocap`` or ``camera``.
        outcome: the outcome by the twin's truth (:func:`truth_outcome`).
        mission_outcome: what the mission concluded from its sensors.
        success: ``outcome`` is success.
        attempts: attempts made at the target.
        cycle_time_s: simulated time from the start of the (last) view to the fruit held with
            the arms folded [s]; None unless successful.
        sim_time_s: simulated time of the whole trial [s].
        wall_time_s: wall time of the whole trial [s].
        log: the mission's log (state transitions and messages) plus the trial's own entries.
        recording: the 10 Hz time series.
        target_fruit: index of the fruit the mission went for (None if none).
        events: the twin's detachment events, as dicts.
        prompts: operator prompts during the trial.
    """

    trial: int
    seed: int
    world_seed: int
    scene: str
    perception: str
    outcome: Outcome
    mission_outcome: Outcome
    success: bool
    attempts: int
    cycle_time_s: float | None
    sim_time_s: float
    wall_time_s: float
    log: list[dict[str, Any]]
    recording: TrialRecording
    target_fruit: int | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    prompts: int = 0

    def to_dict(self, recording: bool = True) -> dict[str, Any]:
        """JSON-ready dictionary, with the recording unless ``recording`` is False."""
        out: dict[str, Any] = {
            "trial": self.trial,
            "seed": self.seed,
            "world_seed": self.world_seed,
            "scene": self.scene,
            "perception": self.perception,
            "outcome": self.outcome.value,
            "mission_outcome": self.mission_outcome.value,
            "success": self.success,
            "attempts": self.attempts,
            "cycle_time_s": self.cycle_time_s,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "target_fruit": self.target_fruit,
            "events": self.events,
            "prompts": self.prompts,
            "log": self.log,
        }
        if recording:
            out["recording"] = self.recording.to_dict()
        return out


def trial_seeds(seed: int, trial: int) -> tuple[int, np.random.SeedSequence]:
    """The world seed and the seed sequence of the trial's generators for ``(seed, trial)``:
    independent streams per trial, the same for the same pair whatever runs it."""
    sequence = np.random.SeedSequence([seed, trial])
    world_seed = int(sequence.generate_state(1)[0] & 0x7FFFFFFF)
    return world_seed, sequence


# ------------------------------------------------------------------------------ recording


def _euler_zyx(R: NDArray[np.float64]) -> tuple[float, float, float]:
    """(yaw, pitch, roll) [rad] of R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    pitch = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    return math.atan2(R[1, 0], R[0, 0]), pitch, math.atan2(R[2, 1], R[2, 2])


class _RecordingSimulator(Simulator):
    """The simulator, sampling the Fig. 8 signals every ``1 / rate_hz`` of simulated time."""

    def __init__(self, world: World, target: FruitHandle, rate_hz: float) -> None:
        super().__init__(world)
        self._fruit = target
        self._period = 1.0 / rate_hz
        self._next = 0.0
        self._rows: dict[str, list[list[float]]] = {}
        self._times: list[float] = []
        self._states: list[str] = []
        self.state_of: Any = None  # () -> str, the mission's state
        m = self.model
        self._ee_qadr = [
            int(m.joint(name).qposadr[0])
            for name in ("left_pincher", "right_finger0", "right_roll")
        ]
        self._arm_qadr = {
            arm: [int(m.joint(n).qposadr[0]) for n in arm_joints(arm)] for arm in ARMS
        }

    def retarget(self, target: FruitHandle) -> None:
        """Record ``target`` as the fruit from now on."""
        self._fruit = target

    def step(self, duration: float | None = None) -> list[Any]:
        dt = self.model.opt.timestep
        n = 1 if duration is None else max(1, round(duration / dt))
        events: list[Any] = []
        while n > 0:
            if self.time + 1e-9 >= self._next:
                self._sample()
                self._next += self._period
            k = max(1, min(n, round((self._next - self.time) / dt)))
            events += super().step(k * dt)
            n -= k
        return events

    def _add(self, name: str, values: Any) -> None:
        self._rows.setdefault(name, []).append([float(v) for v in values])

    def _sample(self) -> None:
        d = self.data
        self._times.append(self.time)
        self._states.append(self.state_of() if self.state_of is not None else "")
        for name, site in _RECORDED_SITES.items():
            X = self.site_pose(site)
            self._add(f"{name}_position", X[:3, 3])
            self._add(f"{name}_euler_zyx", _euler_zyx(X[:3, :3]))
        centre, _ = fruit_center_and_axis(d, self._fruit)
        self._add("target_position", centre)
        self._add("target_euler_zyx", _euler_zyx(d.body(self._fruit.body).xmat.reshape(3, 3)))
        X_WB = self.body_pose("body")
        self._add("base_position", X_WB[:3, 3])
        self._add("base_euler_zyx", _euler_zyx(X_WB[:3, :3]))
        for arm, adr in self._arm_qadr.items():
            self._add(f"{arm}_q", d.qpos[adr])
        self._add("end_effectors", d.qpos[self._ee_qadr])

    def recording(self) -> TrialRecording:
        """The samples so far."""
        columns: dict[str, tuple[str, ...]] = {}
        for name in POSES:
            columns[f"{name}_position"] = ("x", "y", "z")
            columns[f"{name}_euler_zyx"] = ("yaw", "pitch", "roll")
        for arm in ARMS:
            columns[f"{arm}_q"] = arm_joints(arm)
        columns["end_effectors"] = ("left_pincher", "right_finger0", "right_roll")
        series = {k: np.asarray(v, dtype=float) for k, v in self._rows.items()}
        return TrialRecording(np.asarray(self._times), series, columns, list(self._states))


# ------------------------------------------------------------------------------- locators


class MocapLocator:
    """The lab's motion capture on every fruit (twin only): the tracked body is the fruit,
    whose frame origin is its abscission point (the top), z along its axis; the centre is the
    measured pose minus half the fruit's length along that axis.

    Args:
        sim: the simulator (its data is what the cameras of the mocap system see).
        rng: the measurement noise's generator.
    """

    def __init__(self, sim: Simulator, rng: np.random.Generator) -> None:
        config = sim.world.scene.mocap
        self._sim = sim
        self._rng = rng
        self._trackers = [
            (handle, MotionCapture(sim.model, handle.body, config) if config else None)
            for handle in sim.world.fruits
        ]
        if config is None:
            logger.warning(
                "scene %r has no motion capture; mocap uses default noise", sim.world.scene.name
            )
            self._trackers = [(h, MotionCapture(sim.model, h.body)) for h in sim.world.fruits]

    def locate(self, robot: Robot) -> list[FruitEstimate]:
        """Every tracked fruit's latest pose, in the world."""
        out = []
        for handle, mocap in self._trackers:
            assert mocap is not None
            sample = mocap.poll(self._sim.data, self._rng) or mocap.latest()
            if sample is None:
                continue
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, sample.quat)
            axis = R.reshape(3, 3)[:, 2].copy()
            centre = sample.position - axis * 0.5 * handle.length_m
            out.append(FruitEstimate(centre, axis, handle.length_m, 1.0, "mocap", sample.time))
        return out


def _camera_locator(config: TrialConfig, log: list[dict[str, Any]]) -> CameraLocator:
    model = config.detector_model or DEFAULT_MODEL
    detector: Detector
    try:
        detector = OnnxSegmenter(model)
        return CameraLocator(detector)
    except Exception as exc:  # no shipped model, or not loadable: fall back, loudly
        message = f"detector model {model} unavailable ({exc}); using the twin's oracle masks"
        logger.warning(message)
        log.append({"time": 0.0, "state": "setup", "event": "warning", "message": message})
    oracle = OracleDetector()

    def prepare(frame: Any) -> None:
        oracle.segmentation = frame.segmentation

    return CameraLocator(oracle, prepare=prepare)


# ---------------------------------------------------------------------------- the trial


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


def survey_pose(
    fruit_B: NDArray[np.float64], is_valid: Callable[[NDArray[np.float64]], bool] | None = None
) -> NDArray[np.float64]:
    """Spot arm joints that point the wrist camera at ``fruit_B`` (in B, [m]), as an operator
    aims the camera before the framework starts: over a grid of shoulder and elbow pitches,
    the hand pitched at the fruit, the first valid pose (``is_valid``, e.g. the collision
    checker) whose hand is ``SURVEY_DISTANCE_M`` from the fruit and whose wrist stays within
    ``SURVEY_MAX_WRIST_RAD``; the most distant feasible one otherwise."""
    chain = arm_chain("spot_arm")
    best: tuple[float, NDArray[np.float64]] | None = None
    for sh1 in np.radians(np.arange(-130.0, -50.0, 10.0)):
        for el0 in np.radians(np.arange(60.0, 160.0, 10.0)):
            q = np.array([0.0, sh1, el0, 0.0, -(sh1 + el0), 0.0])
            hand = chain.fk(q)[:3, 3]
            delta = np.asarray(fruit_B, dtype=float) - hand
            q[4] -= math.atan2(float(delta[2]), float(np.hypot(delta[0], delta[1])))
            if abs(q[4]) > SURVEY_MAX_WRIST_RAD:
                continue
            distance = float(np.linalg.norm(delta))
            score = abs(distance - SURVEY_DISTANCE_M)
            if (best is None or score < best[0]) and (is_valid is None or is_valid(q)):
                best = (score, q)
    if best is None:
        raise ValueError(f"no survey pose sees a fruit at {np.round(fruit_B, 2).tolist()} m in B")
    return best[1]


class FruitAssociator:
    """``associate(center_W)``: the model fruit within 15 cm of an estimate, for the grasp ACM.

    It remembers the fruit each estimate was matched to when the mission used it
    (:meth:`matched`): the truth of a trial must judge the fruit the arms went for, and after
    the harvest that fruit is in the cage while a neighbour may hang where it hung.
    """

    def __init__(self, world: World, sim: Simulator) -> None:
        self._world = world
        self._sim = sim
        self._matched: dict[tuple[float, ...], int] = {}

    def nearest(self, center_W: ArrayLike, within_m: float = 0.15) -> FruitHandle | None:
        """The fruit whose centre is nearest ``center_W`` now, within ``within_m`` (else
        None)."""
        best, best_d = None, within_m
        for handle in self._world.fruits:
            c, _ = fruit_center_and_axis(self._sim.data, handle)
            d = float(np.linalg.norm(c - np.asarray(center_W, dtype=float)))
            if d < best_d:
                best, best_d = handle, d
        return best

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


def _lidar_localization(
    robot: SimRobot, X_map_body0: NDArray[np.float64], rng: np.random.Generator
) -> Any:
    """Base pose from KISS-ICP over the robot's LiDAR, the map frame at the start pose, with
    the twin's drifting leg odometry as the motion prior."""
    odometry = LidarOdometry(X_map_body0=X_map_body0)
    base = robot.sim.world.scene.robot
    legs = LegOdometry(
        robot.sim.body_pose("body"),
        base.odometry_drift_fraction,
        base.odometry_yaw_drift_deg_per_m,
        rng,
    )
    last = {"time": -math.inf}

    def localization() -> NDArray[np.float64]:
        now = robot.time()
        if now > last["time"]:
            scan = robot.lidar_scan()
            odometry.update(scan.points, scan.time, legs.update(robot.sim.body_pose("body")))
            last["time"] = now
        return odometry.X_map_body

    return localization


def truth_outcome(
    mission: Outcome, events: list[Any], fruit: int | None, in_cage: bool, twisted: bool = False
) -> Outcome:
    """The outcome by the twin's truth.

    - the peduncle tore off the branch: ``peduncle_damage``;
    - the fruit detached by the twist and ends in the cage, the sequence complete: ``success``;
    - detached but not in the cage at the end, whatever the last attempt's own code (a fruit
      that fell from the cage, or was knocked off, is lost): ``slip``;
    - still attached after the sequence ran, or after the last attempt's twist (``twisted``)
      whatever stopped the sequence later (the right arm, retracting the cage round a fruit
      still on its stem, stalls: the mission sees a blocked arm): ``detach_failure``;
    - otherwise the mission's own code (an abort before the twist: unreachable, planning
      failure, collision abort, target lost, ...).
    """
    mine = [e for e in events if fruit is not None and e.fruit == fruit]
    if any(e.kind is FruitState.PEDUNCLE_BROKEN for e in mine):
        return Outcome.PEDUNCLE_DAMAGE
    detached = any(e.kind is FruitState.DETACHED for e in mine)
    if detached and not in_cage:
        return Outcome.SLIP
    if mission in _SEQUENCE_RAN:
        return Outcome.SUCCESS if detached else Outcome.DETACH_FAILURE
    if twisted and not detached:
        return Outcome.DETACH_FAILURE
    return mission


def run_trial(config: TrialConfig, seed: int, trial: int) -> TrialResult:
    """Run one trial (module docstring).

    Args:
        config: the set-up.
        seed: the experiment's seed.
        trial: the trial's index.

    Returns:
        The outcome by truth and by the mission, timing, log and recording.
    """
    wall0 = time.perf_counter()
    world_seed, sequence = trial_seeds(seed, trial)
    robot_seq, mocap_seq, operator_seq, odometry_seq = sequence.spawn(4)
    scene = load_scene(config.scene, dict(config.overrides) if config.overrides else None)
    world = build_world(scene, world_seed)
    if not world.fruits:
        raise ValueError(f"scene {config.scene!r} (world seed {world_seed}) has no fruit")
    setup_log: list[dict[str, Any]] = []
    sim = _RecordingSimulator(world, world.fruits[0], config.record_rate_hz)
    robot = SimRobot(sim, np.random.default_rng(robot_seq))
    sim.step(config.settle_s)
    target_index = choose_target(world, sim)
    target = world.fruits[target_index]
    sim.retarget(target)

    locator: FruitLocator
    if config.perception == "mocap":
        locator = MocapLocator(sim, np.random.default_rng(mocap_seq))
    else:
        locator = _camera_locator(config, setup_log)
    localization = _lidar_localization(
        robot, sim.body_pose("body"), np.random.default_rng(odometry_seq)
    )
    operator = ScriptedOperator(
        localization,
        rng=np.random.default_rng(operator_seq),
        reposition_error_m=config.reposition_error_m,
    )
    planner = TriManualPlanner(world.model, config.planner)

    def sync(p: HarvestPlanner) -> None:
        d = sim.data
        assert isinstance(p, TriManualPlanner)
        p.set_state(d.qpos)

    mission_config = replace(config.mission, attempts_per_fruit=config.attempts, max_fruits=1)
    hint = None
    if config.scene != "lab":
        centre, _ = fruit_center_and_axis(sim.data, target)
        hint = TargetHint(centre, config.standoff_m, f"fruit {target_index}")
        height_B = float(centre[2] - sim.body_pose("body")[2, 3])
        # The survey pose is checked with the base where the operator will stand it (a fruit
        # beside the trunk puts the trunk or a branch in the way of some poses).
        gx, gy, yaw = standoff_goal(world.robot_start[:2], centre, config.standoff_m)
        qpos = sim.data.qpos.copy()
        base = base_qpos_address(world.model)
        qpos[base : base + 2] = gx, gy
        qpos[base + 3 : base + 7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        planner.set_state(qpos)
        fruit_B = np.array([config.standoff_m, 0.0, height_B])
        try:
            survey = survey_pose(fruit_B, planner.checker.arm_validity("spot_arm"))
        except ValueError:
            # Every pose meets the tree there: check self-collision only (at the start, clear
            # of trees), as an operator would aim the camera and then mind the branches.
            planner.set_state(sim.data.qpos)
            survey = survey_pose(fruit_B, planner.checker.arm_validity("spot_arm"))
            setup_log.append(
                {"time": 0.0, "state": "setup", "event": "survey_pose",
                 "message": "no survey pose is clear of the tree at the stand-off; "
                 "self-collision only"}
            )  # fmt: skip
        mission_config = replace(mission_config, survey_spot_arm_q=tuple(survey))
    associate = FruitAssociator(world, sim)
    mission = Mission(robot, planner, locator, operator, mission_config, associate, sync)
    sim.state_of = lambda: mission.state.value
    result: MissionResult = mission.run(hint)
    robot.close()

    mission_outcome = result.outcomes[0] if result.outcomes else Outcome.ABORTED
    chosen: int | None = target_index
    record = result.attempts[-1] if result.attempts else None
    if record is not None and record.estimate is not None:
        # The fruit the arms went for, as matched when the harvest was planned; now it may be
        # in the cage, and a neighbour where it hung.
        matched = associate.matched(record.estimate.center_W)
        if matched is None:
            nearest = associate.nearest(record.estimate.center_W)
            matched = None if nearest is None else nearest.index
        if matched is not None:
            chosen = matched
    elif result.targets:
        nearest = associate.nearest(result.targets[0].center_W, within_m=math.inf)
        chosen = target_index if nearest is None else nearest.index
    in_cage = False
    if chosen is not None:
        centre, _ = fruit_center_and_axis(sim.data, world.fruits[chosen])
        cage = sim.site_pose("right_ee")[:3, 3]
        in_cage = float(np.linalg.norm(centre - cage)) < IN_CAGE_DISTANCE_M
    # The last attempt's twist: the sequence's steps that roll the cage.
    twist = {s.name for s in HARVEST_PHASE if s.end_effector == "roll"}
    twisted = record is not None and any(
        e["event"] == "step" and e.get("step") in twist and e["time"] >= record.start_time
        for e in result.log
    )
    outcome = truth_outcome(mission_outcome, sim.events, chosen, in_cage, twisted)
    success = outcome is Outcome.SUCCESS
    cycle = record.cycle_time_s if (record is not None and success) else None
    log = setup_log + result.log
    log.append(
        {
            "time": round(sim.time, 4),
            "state": MissionState.DONE.value,
            "event": "truth",
            "message": f"{outcome.value} (mission: {mission_outcome.value}; "
            f"fruit {'in' if in_cage else 'not in'} the cage)",
        }
    )
    events = [
        {"fruit": e.fruit, "time": e.time, "kind": e.kind.value, "torsion_nm": e.torsion_nm,
         "pull_n": e.pull_n}
        for e in sim.events
    ]  # fmt: skip
    wall = time.perf_counter() - wall0
    logger.info(
        "trial %d (seed %d): %s, %d attempt(s), %.1f s simulated in %.1f s",
        trial, seed, outcome.value, len(result.attempts), sim.time, wall,
    )  # fmt: skip
    return TrialResult(
        trial=trial,
        seed=seed,
        world_seed=world_seed,
        scene=config.scene,
        perception=config.perception,
        outcome=outcome,
        mission_outcome=mission_outcome,
        success=success,
        attempts=len(result.attempts),
        cycle_time_s=cycle,
        sim_time_s=sim.time,
        wall_time_s=wall,
        log=log,
        recording=sim.recording(),
        target_fruit=chosen,
        events=events,
        prompts=sum(a.prompts for a in result.attempts),
    )
