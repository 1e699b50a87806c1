"""One operator-console session: the twin, its robot, the mission, and what the page shows.

A :class:`ConsoleSession` owns one world and one background thread, the *sim thread*, which is
the only thread that steps the physics, renders the camera or runs the mission:

- after start and after *reset* the twin waits at its start (t = ``settle_s``, paused) until
  the operator drives or harvests, so a harvest pressed then always begins from the same state;
- idle, it plays the teleop loop of :class:`~locoharv.mission.teleop.KeyboardTeleop`: each
  control period it takes the last drive key from the page (``w/s/a/d/q/e``, space to stop),
  commands the base and advances the twin by one period, paced to wall time. A drive button
  latches its motion until *stop*; a keyboard key drives while held (:class:`_KeyQueue`);
- on *harvest* it runs :class:`~locoharv.mission.state_machine.Mission`, built as
  ``locoharv harvest`` builds it (:mod:`locoharv.experiments.trial`): the same ``SimRobot``,
  locator, planner and LiDAR localisation. The :class:`ConsoleOperator` walks to the selected
  fruit's stand-off pose (as the scripted operator does) and answers prompts from the page:
  the person drives with the same keys, then re-runs (``h``) or gives up (``g``);
- *abort* stops a running mission at the next physics step (:class:`MissionAbortedError`
  unwinds it; the robot stops), *reset* puts the twin back to t = 0.

Every ``period_s`` of simulated time the sim thread publishes a :class:`Snapshot` (body poses,
localisation, the latest camera image with detection overlays, the LiDAR map and occupancy
voxels, planned paths, detected fruit, the mission's state and log). The web server only reads
snapshots and posts commands: the browser is only a client.

Reproducibility: everything the mission sees is a function of simulated time and the seed. The
robot's generator (LiDAR and depth noise, the motion-capture locator's noise) is re-seeded from
``seed`` at every (re)start; the camera panel renders on simulated time through its own robot
view and generator, so the page never changes what the mission draws. Same seed, *reset*, then
the same inputs give the same mission, step for step.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import UnknownNameError
from locoharv.mapping.occupancy import VoxelOccupancy
from locoharv.mapping.odometry import LidarOdometry
from locoharv.mission.locator import (
    FruitEstimate,
    FruitLocator,
    camera_model_of_frame,
)
from locoharv.mission.operator import Prompt, Reaction, ScriptedOperator, TargetHint
from locoharv.mission.state_machine import (
    Mission,
    MissionConfig,
    MissionState,
)
from locoharv.mission.teleop import KEY_MOTION, KeyboardTeleop, TeleopConfig
from locoharv.perception.detector import Detector
from locoharv.perception.overlay import draw_overlay
from locoharv.perception.pipeline import FruitPerception
from locoharv.planning.planner import PlannerConfig, TriManualPlanner, ViewPlan
from locoharv.planning.scene import PlanningScene
from locoharv.planning.sequence import (
    HARVEST_SEQUENCE,
    FruitTarget,
    HarvestPlan,
    SequenceConfig,
    Step,
)
from locoharv.robot.arms import arm_chain
from locoharv.robot.interface import Robot
from locoharv.sim.backend import SimRobot
from locoharv.sim.fruit import fruit_center_and_axis
from locoharv.sim.leg_odometry import LegOdometry
from locoharv.sim.scene import load_scene
from locoharv.sim.simulator import Simulator
from locoharv.sim.world import build_world
from locoharv.station.station import StationConfig, TwinBackend, build_station, load_detector
from locoharv.station.twin import OracleDetector, choose_target, survey_pose

__all__ = [
    "ConsoleConfig",
    "ConsoleOperator",
    "ConsoleSession",
    "MissionAbortedError",
    "Snapshot",
]

logger = logging.getLogger(__name__)

PERCEPTION_CHOICES = ("mocap", "camera")
# The drive buttons are the keyboard teleop's keys.
_MOTION = KEY_MOTION
DRIVE_KEYS = frozenset(_MOTION)
_PROMPT_KEYS = frozenset({"h", "g"})
# Log entries the page shows, newest last [-].
_LOG_TAIL = 12


class MissionAbortedError(Exception):
    """The operator pressed abort: unwinds the running mission from inside a physics step.

    Deliberately not a ``LocoHarvError``: the mission must not catch it as a failed attempt
    and carry on with its reset.
    """


@dataclass(frozen=True)
class ConsoleConfig:
    """Settings of a console session.

    Attributes:
        scene: scene name (``lab``, ``orchard``).
        seed: world seed.
        perception: where the mission's fruit poses come from (``mocap`` or ``camera``);
            None: ``mocap`` in the lab, ``camera`` elsewhere (as ``locoharv harvest``).
        period_s: control and snapshot period in simulated time [s] (10 Hz, the LiDAR's rate).
        camera_period_s: the camera panel is re-rendered this often, simulated time [s].
        map_period_s: occupancy voxels are updated this often, simulated time [s].
        realtime: pace the idle teleop loop to wall time (tests may run faster).
        hold_timeout_s: a held key not refreshed by the page for this long counts as released,
            wall time [s] (the page refreshes held keys every 0.25 s).
        standoff_m: distance from the selected fruit the approach walks to [m].
        settle_s: physics time before the session starts (fruit settle on their stems) [s].
        teleop: drive speeds of the page's drive keys.
        mission: the mission's settings.
        occupancy_resolution_m: voxel edge of the console's occupancy map [m].
        occupancy_half_extent_m: the map spans this far around the start, x and y [m].
    """

    scene: str = "orchard"
    seed: int = 0
    perception: str | None = None
    period_s: float = 0.1
    camera_period_s: float = 0.5
    map_period_s: float = 1.0
    realtime: bool = True
    hold_timeout_s: float = 2.0
    standoff_m: float = 1.15
    settle_s: float = 0.5
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    occupancy_resolution_m: float = 0.1
    occupancy_half_extent_m: float = 6.0

    def __post_init__(self) -> None:
        if self.perception is not None and self.perception not in PERCEPTION_CHOICES:
            raise UnknownNameError("perception", self.perception, PERCEPTION_CHOICES)
        if not self.period_s > 0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")

    @property
    def resolved_perception(self) -> str:
        """``perception`` with its default applied."""
        if self.perception is not None:
            return self.perception
        return load_scene(self.scene).perception


@dataclass(frozen=True, eq=False)
class Snapshot:
    """What the page shows, published by the sim thread every ``period_s``.

    Attributes:
        time: simulated time [s].
        body_pos: world position of every body, (nbody, 3) [m].
        body_quat: world orientation of every body, (nbody, 4) wxyz.
        X_WB: the base's true pose, (4, 4) [m].
        X_map_B: the base pose by LiDAR odometry, map frame = world, (4, 4) [m].
        fruit_W: true fruit centres, (n, 3) [m].
        camera: the latest wrist colour image with detection overlays, (H, W, 3) uint8.
        camera_time: simulated time of that image [s].
        detected_W: detected fruit poses, each (4, 4) (z along the fruit axis) [m].
        map_points: LiDAR map points, (k, 3) [m].
        voxels: occupied voxel centres, (v, 3) [m].
        paths: planned end-effector paths as line segments, (s, 2, 3) [m].
        status: ``paused`` (at the start, until the first drive or harvest), ``idle``,
            ``running``, ``prompt``, ``finished``, ``aborted`` or ``error``.
        state: the mission's state (``-`` before the first harvest).
        prompt: the open operator prompt's message ("" if none).
        outcome: the last mission's outcome and reason ("" if none).
        log: the last mission log entries (dicts with time, state, event, message).
        version: increases with every snapshot.
    """

    time: float
    body_pos: NDArray[np.float64]
    body_quat: NDArray[np.float64]
    X_WB: NDArray[np.float64]
    X_map_B: NDArray[np.float64]
    fruit_W: NDArray[np.float64]
    camera: NDArray[np.uint8] | None
    camera_time: float
    detected_W: tuple[NDArray[np.float64], ...]
    map_points: NDArray[np.float64]
    voxels: NDArray[np.float64]
    paths: NDArray[np.float64]
    status: str
    state: str
    prompt: str
    outcome: str
    log: tuple[dict[str, Any], ...]
    version: int


class _KeyQueue:
    """The page's keys as a teleop key source, ``keys(timeout_s) -> key | None``.

    Two kinds of input reach it. A *press* (a drive button, h, g, space) is one key event, so
    a button's motion stays latched until stop, as in :class:`KeyboardTeleop`. A *hold* (a
    W/A/S/D/Q/E key on the keyboard) drives while held: :meth:`down` latches its motion,
    :meth:`up` falls back to the most recent key still held, or stops. A held key the page has
    not refreshed for ``hold_timeout_s`` of wall time counts as released, so a lost key-up
    (tab closed, network gone) stops the robot.

    Waiting for a key is also what paces the sim thread to wall time.
    """

    def __init__(self, realtime: bool, hold_timeout_s: float = 2.0) -> None:
        self._queue: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.realtime = realtime
        self.hold_timeout_s = hold_timeout_s
        # Held key -> wall time of its last refresh [s]; insertion order is press order.
        self._held: dict[str, float] = {}
        self._lock = threading.Lock()

    def put(self, key: str) -> None:
        self._queue.put(key)

    def down(self, key: str) -> None:
        """``key`` pressed (or still held: a refresh)."""
        with self._lock:
            new = key not in self._held
            self._held[key] = time.monotonic()
        if new:
            self._queue.put(key)

    def up(self, key: str) -> None:
        """``key`` released: the most recent key still held drives, else stop."""
        with self._lock:
            follow = self._release(key)
        if follow is not None:
            self._queue.put(follow)

    def release_all(self) -> None:
        """Every held key released (stop if any was held)."""
        with self._lock:
            held = bool(self._held)
            self._held.clear()
        if held:
            self._queue.put(" ")

    def _release(self, key: str) -> str | None:
        """Drop ``key`` (lock held); the key to latch now, None if nothing changes."""
        if key not in self._held:
            return None
        latest = next(reversed(self._held))
        del self._held[key]
        if key != latest:
            return None
        return next(reversed(self._held)) if self._held else " "

    def _expire(self) -> None:
        now = time.monotonic()
        with self._lock:
            stale = [k for k, t in self._held.items() if now - t > self.hold_timeout_s]
            follows = [self._release(k) for k in stale]
        for follow in follows:
            if follow is not None:
                logger.warning("console: no key-up from the page; the held key is released")
                self._queue.put(follow)

    def __call__(self, timeout_s: float) -> str | None:
        self._expire()
        try:
            if self.realtime:
                return self._queue.get(timeout=max(0.0, timeout_s))
            return self._queue.get_nowait()
        except queue.Empty:
            return None

    def clear(self) -> None:
        """Forget queued and held keys."""
        with self._lock:
            self._held.clear()
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                return


# Put into the key queue to wake the sim thread; not a key (every key source ignores it).
_WAKE = ""


class _ConsoleTicks:
    """The console's observer on the simulator: ``on_tick`` every ``period`` of simulated
    time, and :class:`MissionAbortedError` at the next tick once ``abort`` is set (while
    ``abortable``)."""

    def __init__(self, sim: Simulator, period: float) -> None:
        self.on_tick: Any = None  # () -> None, runs in the sim thread
        self.abort = threading.Event()
        self.abortable = False
        sim.add_observer(self, period)

    def __call__(self) -> None:
        if self.abortable and self.abort.is_set():
            raise MissionAbortedError("aborted by the operator")
        if self.on_tick is not None:
            self.on_tick()


class _SelectingLocator:
    """The mission's locator, narrowed in the survey to the fruit the operator selected, and
    remembering the last estimates for the 3D view."""

    def __init__(self, inner: FruitLocator, session: ConsoleSession) -> None:
        self.inner = inner
        self.session = session
        self.selected_W: NDArray[np.float64] | None = None
        self.radius_m = 0.15

    def locate(self, robot: Robot) -> list[FruitEstimate]:
        estimates = list(self.inner.locate(robot))
        self.session._detected = [_estimate_pose(e.center_W, e.axis_W) for e in estimates]
        mission = self.session.mission
        selected = self.selected_W
        if selected is not None and mission is not None and mission.state is MissionState.SURVEY:
            estimates = [
                e for e in estimates if float(np.linalg.norm(e.center_W - selected)) < self.radius_m
            ]
        return estimates


class _RecordingPlanner:
    """The planner, recording every planned path as world-frame segments for the 3D view."""

    def __init__(self, inner: TriManualPlanner, session: ConsoleSession) -> None:
        self.inner = inner
        self.session = session

    @property
    def sequence_config(self) -> SequenceConfig:
        return self.inner.sequence_config

    def plan_view(
        self,
        scene: PlanningScene,
        fruit_B: ArrayLike,
        fruit_axis_B: ArrayLike | None = None,
        fruit_length_m: float | None = None,
    ) -> ViewPlan:
        plan = self.inner.plan_view(scene, fruit_B, fruit_axis_B, fruit_length_m)
        chain = arm_chain("spot_arm")
        points = [(scene.X_WB @ chain.fk(q))[:3, 3] for q in np.asarray(plan.trajectory.positions)]
        self.session._paths["view"] = _segments(points)
        return plan

    def plan_harvest(
        self, scene: PlanningScene, fruit: FruitTarget, sequence: Sequence[Step] = HARVEST_SEQUENCE
    ) -> HarvestPlan:
        plan = self.inner.plan_harvest(scene, fruit, sequence)
        X_WM = scene.X_WB @ arm_chain("spot_arm").fk(scene.arm("spot_arm"))
        segments = []
        for planned in plan.steps:
            if planned.trajectory is None or planned.step.arm is None:
                continue
            chain = arm_chain(planned.step.arm)
            points = [(X_WM @ chain.fk(q))[:3, 3] for q in np.asarray(planned.trajectory.positions)]
            segments.append(_segments(points))
        if segments:
            self.session._paths["harvest"] = np.concatenate(segments)
        return plan


class ConsoleOperator:
    """The person at the console, as the mission's :class:`~locoharv.mission.operator.Operator`.

    The approach walks to the stand-off pose in front of the selected fruit on the LiDAR
    localisation (the scripted operator's driving: the console's *harvest* means "go and
    harvest this one"); a prompt is shown on the page and the person drives with the page's
    keys until re-run (``h``) or give up (``g``), exactly as with :class:`KeyboardTeleop`.
    """

    def __init__(self, session: ConsoleSession) -> None:
        self.session = session
        self._teleop = KeyboardTeleop(session.keys, session.config.teleop, show=self._show)

    def _show(self, message: str) -> None:
        self.session._prompt = message

    def drive_to_standoff(self, robot: Robot, target_hint: TargetHint | None) -> None:
        """Walk to ``target_hint``'s stand-off pose (None: stay)."""
        ScriptedOperator(self.session.localization).drive_to_standoff(robot, target_hint)

    def on_prompt(self, robot: Robot, prompt: Prompt) -> Reaction:
        """Show the prompt; the person drives, then re-runs or gives up."""
        self.session.keys.clear()
        try:
            return self._teleop.on_prompt(robot, prompt)
        finally:
            self.session._prompt = ""


def _segments(points: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Consecutive points as line segments, (n - 1, 2, 3)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < 2:
        return np.zeros((0, 2, 3))
    return np.stack([p[:-1], p[1:]], axis=1)


def _estimate_pose(center_W: NDArray[np.float64], axis_W: NDArray[np.float64]) -> NDArray:
    """A pose with origin ``center_W`` and z along ``axis_W``, (4, 4)."""
    z = np.asarray(axis_W, dtype=float)
    z = z / max(float(np.linalg.norm(z)), 1e-9)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, 0], X[:3, 1], X[:3, 2], X[:3, 3] = x, np.cross(z, x), z, center_W
    return X


class ConsoleSession:
    """The twin behind one console (module docstring).

    Args:
        config: the session's settings.
    """

    def __init__(self, config: ConsoleConfig | None = None) -> None:
        self.config = c = config or ConsoleConfig()
        self.world = world = build_world(load_scene(c.scene), c.seed)
        self.sim = Simulator(world)
        self.ticks = _ConsoleTicks(self.sim, c.period_s)
        self._rng = np.random.default_rng(self._seed_sequence())
        self.robot = SimRobot(self.sim, self._rng)
        # The camera panel renders through its own robot view and generator: showing the page
        # never changes the noise the mission draws.
        self._panel_rng = np.random.default_rng(self._seed_sequence(panel=True))
        self._panel_robot = SimRobot(self.sim, self._panel_rng)
        self.keys = _KeyQueue(c.realtime, c.hold_timeout_s)
        self.mission: Mission | None = None
        self._lock = threading.Lock()
        self._commands: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self._planner: TriManualPlanner | None = None
        self._detector: Detector | None = None
        self._snapshot: Snapshot | None = None
        self._version = 0
        self._ready = threading.Event()

    # ---------------------------------------------------------------- set-up
    def _seed_sequence(self, panel: bool = False) -> np.random.SeedSequence:
        return np.random.SeedSequence([self.config.seed, 6, *([1] if panel else [])])

    def _start(self) -> None:
        """(Re)start the twin at t = 0: settle, localisation and maps from scratch, the robot's
        generator re-seeded; the twin then waits there (paused) for the first command."""
        c = self.config
        sim = self.sim
        # In place: the robots hold these generators.
        for rng, panel in ((self._rng, False), (self._panel_rng, True)):
            fresh = np.random.default_rng(self._seed_sequence(panel))
            rng.bit_generator.state = fresh.bit_generator.state
        self.ticks.abortable = False
        self.ticks.on_tick = None
        sim.reset()
        sim.step(c.settle_s)
        X_WB0 = sim.body_pose("body")
        self.odometry = LidarOdometry(X_map_body0=X_WB0)
        base = sim.world.scene.robot
        self.legs = LegOdometry(
            X_WB0,
            base.odometry_drift_fraction,
            base.odometry_yaw_drift_deg_per_m,
            np.random.default_rng(np.random.SeedSequence([c.seed, 6, 2])),
        )
        h = c.occupancy_half_extent_m
        origin = (X_WB0[0, 3] - h, X_WB0[1, 3] - h, X_WB0[2, 3] - 1.0)
        self.occupancy = VoxelOccupancy(c.occupancy_resolution_m, origin, (2 * h, 2 * h, 4.0))
        self._last_scan_time = -math.inf
        self._last_map_time = -math.inf
        self._voxels = np.zeros((0, 3))
        self._last_camera_time = -math.inf
        self._camera: NDArray[np.uint8] | None = None
        self._camera_time = 0.0
        self._detected: list[NDArray[np.float64]] = []
        self._paths: dict[str, NDArray[np.float64]] = {}
        self._status = "paused"
        self._prompt = ""
        self._outcome = ""
        self._drive = (0.0, 0.0, 0.0)
        self.mission = None
        self.keys.clear()
        self.ticks.on_tick = self._tick
        self._tick()

    def localization(self) -> NDArray[np.float64]:
        """The base pose by LiDAR odometry, map frame = world at the start, (4, 4) [m]; the
        scan is taken at most once per simulated instant."""
        now = self.robot.time()
        if now > self._last_scan_time:
            scan = self.robot.lidar_scan()
            self.odometry.update(
                scan.points, scan.time, self.legs.update(self.sim.body_pose("body"))
            )
            self._last_scan_time = now
            if now - self._last_map_time >= self.config.map_period_s:
                X = self.odometry.X_map_sensor
                points = np.asarray(scan.points, dtype=float)
                points_W = points @ X[:3, :3].T + X[:3, 3]
                self.occupancy.insert_scan(points_W, X[:3, 3])
                self._voxels = self.occupancy.occupied_voxels()
                self._last_map_time = now
        return self.odometry.X_map_body

    @property
    def fruit_names(self) -> list[str]:
        """One label per fruit, ``fruit <index>``, in index order."""
        return [f"fruit {h.index}" for h in self.world.fruits]

    def default_fruit(self) -> int:
        """The fruit ``locoharv harvest`` would go for."""
        return choose_target(self.world, self.sim)

    # ------------------------------------------------------------- commands
    def start(self) -> None:
        """Start the sim thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="locoharv-sim", daemon=True)
            self._thread.start()

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the sim thread (aborting a running mission) and release the renderer."""
        self._closed.set()
        self.ticks.abort.set()
        self.keys.put(_WAKE)
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def key(self, key: str) -> bool:
        """A key press from the page (a button): ``w/s/a/d/q/e`` drive until stopped, space
        stops, ``h`` re-runs and ``g`` gives up at a prompt.

        Returns:
            False for a key that means nothing here (ignored).
        """
        key = key.lower()
        if key not in DRIVE_KEYS and key not in _PROMPT_KEYS:
            return False
        self.keys.put(key)
        return True

    def key_down(self, key: str) -> bool:
        """A keyboard key went down (or is still held): ``w/s/a/d/q/e`` drive while held;
        space, ``h`` and ``g`` act as presses.

        Returns:
            False for a key that means nothing here (ignored).
        """
        key = key.lower()
        if key in DRIVE_KEYS and key != " ":
            self.keys.down(key)
            return True
        if key == " ":
            self.keys.release_all()
        return self.key(key)

    def key_up(self, key: str) -> bool:
        """A keyboard key went up: a held drive key stops driving (the most recent key still
        held takes over).

        Returns:
            False for a key that means nothing here (ignored).
        """
        key = key.lower()
        if key in DRIVE_KEYS and key != " ":
            self.keys.up(key)
            return True
        return key in DRIVE_KEYS or key in _PROMPT_KEYS

    def release_keys(self) -> None:
        """Every held keyboard key released (the page lost focus)."""
        self.keys.release_all()

    def harvest(self, fruit: int) -> None:
        """Run the mission for fruit ``fruit`` (ignored while a mission runs).

        Raises:
            ValueError: no such fruit.
        """
        if not 0 <= fruit < len(self.world.fruits):
            raise ValueError(f"unknown fruit {fruit}; available: 0..{len(self.world.fruits) - 1}")
        if self._status in ("running", "prompt"):
            logger.info("console: a mission is running; harvest ignored (abort it first)")
            return
        self._commands.put(("harvest", fruit))
        self.keys.put(_WAKE)

    def abort(self) -> None:
        """Stop a running mission now (the robot stops where it is)."""
        if self._status in ("running", "prompt"):
            self.ticks.abort.set()
        self.keys.put(" ")

    def reset(self) -> None:
        """Abort any mission and put the twin back to its start."""
        self.ticks.abort.set()
        self._commands.put(("reset", None))
        self.keys.put(_WAKE)

    def snapshot(self) -> Snapshot | None:
        """The latest snapshot (None before the first)."""
        with self._lock:
            return self._snapshot

    # ------------------------------------------------------------ sim thread
    def wait_ready(self, timeout_s: float = 60.0) -> bool:
        """Wait until the sim thread has published its first snapshot."""
        return self._ready.wait(timeout_s)

    def _run(self) -> None:
        # The renderer's GL context belongs to the thread that first renders: this one.
        self._start()
        self._ready.set()
        while not self._closed.is_set():
            try:
                command, arg = self._commands.get_nowait()
            except queue.Empty:
                command, arg = "", None
            try:
                if command == "harvest":
                    self._run_mission(int(arg))
                elif command == "reset":
                    self._start()
                    self.ticks.abort.clear()
                else:
                    self._teleop_step()
            except Exception:
                logger.exception("console: the sim thread failed")
                self._status = "error"
                self._outcome = "error: see the server log"
                self._publish()
                time.sleep(self.config.period_s)
        self.robot.close()
        self._panel_robot.close()

    def _teleop_step(self) -> None:
        c = self.config.teleop
        period = self.config.period_s
        key = self.keys(period)
        if key is not None and key in DRIVE_KEYS:
            ux, uy, uw = _MOTION[key]
            self._drive = (ux * c.speed_m_s, uy * c.speed_m_s, uw * c.yaw_rate_rad_s)
            if self._status == "paused" and key != " ":
                self._status = "idle"
                self._publish()
        if self._status == "paused":
            if not self.keys.realtime:
                time.sleep(period)  # keys() did not wait
            return
        self.robot.command_base(*self._drive)
        self.robot.wait(period)

    def _mission_parts(self, fruit: int) -> tuple[Mission, TargetHint | None]:
        """The mission as :func:`~locoharv.experiments.trial.run_trial` builds it (the same
        station), with the console's operator and its watching locator and planner."""
        c, world, sim = self.config, self.world, self.sim
        if self._planner is None:
            self._planner = TriManualPlanner(world.model, PlannerConfig())
        planner = self._planner
        mission_config = replace(c.mission, max_fruits=1)
        centre, _ = fruit_center_and_axis(sim.data, world.fruits[fruit])
        hint = None
        if world.scene.approach == "walk":
            hint = TargetHint(centre, c.standoff_m, f"fruit {fruit}")
            height_B = float(centre[2] - sim.body_pose("body")[2, 3])
            here = PlanningScene(arms={}, X_WB=sim.body_pose("body"), world_qpos=sim.data.qpos)
            valid = planner.arm_validity(here, "spot_arm")
            survey = survey_pose(np.array([c.standoff_m, 0.0, height_B]), valid)
            mission_config = replace(mission_config, survey_spot_arm_q=tuple(survey))
        selecting: list[_SelectingLocator] = []

        def select(inner: FruitLocator) -> FruitLocator:
            selecting.append(_SelectingLocator(inner, self))
            selecting[0].selected_W = centre.copy()
            return selecting[0]

        perception = c.resolved_perception
        # The mocap's noise from the robot's generator, as before the station (camera: none).
        mocap_seed = int(self._rng.integers(2**31)) if perception == "mocap" else 0
        backend = TwinBackend(sim, self.robot, mocap_seed, 0, 0)
        station = build_station(
            StationConfig(
                perception="mocap" if perception == "mocap" else "camera",
                mission=mission_config,
                planner=planner.config,
            ),
            backend,
            operator=ConsoleOperator(self),
            planner=planner,
            detector=self._detector_or_oracle() if perception == "camera" else None,
            wrap_locator=select,
            wrap_planner=lambda p: _RecordingPlanner(p, self),
        )
        return station.mission, hint

    def _run_mission(self, fruit: int) -> None:
        self.ticks.abort.clear()
        self._paths = {}
        self._outcome = ""
        self._status = "running"
        self.keys.clear()
        self._drive = (0.0, 0.0, 0.0)
        mission, hint = self._mission_parts(fruit)
        self.mission = mission
        self._publish()
        self.ticks.abortable = True
        try:
            result = mission.run(hint)
            outcome = result.outcomes[0].value if result.outcomes else "aborted"
            reason = result.attempts[-1].reason if result.attempts else "nothing to harvest"
            self._outcome = f"{outcome}: {reason}"
            self._status = "finished"
        except MissionAbortedError:
            self._outcome = "aborted by the operator"
            self._status = "aborted"
        finally:
            self.ticks.abortable = False
            self.ticks.abort.clear()
            self._prompt = ""
        self.robot.stop()
        self._publish()

    def _detector_or_oracle(self) -> Detector:
        if self._detector is None:
            self._detector = load_detector()
        return self._detector

    def _render_camera(self) -> None:
        frame = self._panel_robot.camera_frame()
        detector = self._detector_or_oracle()
        if isinstance(detector, OracleDetector):
            detector.segmentation = frame.segmentation
        camera = camera_model_of_frame(frame)
        out = FruitPerception(detector, camera)(
            frame.rgb, frame.depth, np.asarray(frame.X_W_color, dtype=float)
        )
        image = draw_overlay(frame.rgb, out.detections, out.result, camera.color)
        self._camera = np.asarray(image, dtype=np.uint8)
        self._camera_time = float(frame.time)
        if self.mission is None or self._status != "running":
            self._detected = [
                _estimate_pose(np.asarray(f.position_corrected_W), np.asarray(f.axis_corrected_W))
                for f in out.result.fruits
                if f.position_corrected_W is not None and f.axis_corrected_W is not None
            ]

    def _tick(self) -> None:
        """Every ``period_s`` of simulated time, in the sim thread: localise, render the camera
        when due, publish a snapshot."""
        self.localization()
        if self._status in ("running", "prompt"):
            waiting = self.mission is not None and self.mission.state is MissionState.WAIT
            self._status = "prompt" if waiting and self._prompt else "running"
        now = self.sim.time
        if now - self._last_camera_time >= self.config.camera_period_s - 1e-9:
            self._last_camera_time = now
            self._render_camera()
        self._publish()

    def _publish(self) -> None:
        d, sim = self.sim.data, self.sim
        fruit_W = np.array(
            [fruit_center_and_axis(d, h)[0] for h in self.world.fruits], dtype=float
        ).reshape(-1, 3)
        map_points = (
            np.asarray(self.odometry.map.points, dtype=float)
            if self.odometry.map is not None
            else np.zeros((0, 3))
        )
        paths = np.concatenate(list(self._paths.values())) if self._paths else np.zeros((0, 2, 3))
        mission = self.mission
        self._version += 1
        snapshot = Snapshot(
            time=sim.time,
            body_pos=d.xpos.copy(),
            body_quat=d.xquat.copy(),
            X_WB=sim.body_pose("body"),
            X_map_B=self.odometry.X_map_body.copy(),
            fruit_W=fruit_W,
            camera=self._camera,
            camera_time=self._camera_time,
            detected_W=tuple(self._detected),
            map_points=map_points,
            voxels=self._voxels,
            paths=paths,
            status=self._status,
            state="-" if mission is None else mission.state.value,
            prompt=self._prompt,
            outcome=self._outcome,
            log=tuple(dict(e) for e in (mission.log[-_LOG_TAIL:] if mission is not None else [])),
            version=self._version,
        )
        with self._lock:
            self._snapshot = snapshot
