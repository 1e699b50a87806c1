"""The console's hooks in the mission: the abort, the person at the page as the mission's
operator, and the mission's locator and planner wrapped to show on the page what they see and
plan."""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.mission.locator import FruitEstimate, FruitLocator
from locoharv.mission.operator import (
    Prompt,
    Reaction,
    ScriptedOperator,
    TargetHint,
    nearest_fruit_hint,
)
from locoharv.mission.teleop import KeyboardTeleop
from locoharv.planning.planner import TriManualPlanner, ViewPlan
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
from locoharv.robot.spec import HarvesterSpec
from locoharv.robot.trajectory import JointTrajectory
from locoharv.sim.simulator import Simulator

if TYPE_CHECKING:
    from locoharv.console.session import ConsoleSession

__all__ = [
    "ConsoleOperator",
    "ConsoleTicks",
    "MissionAbortedError",
    "RecordingPlanner",
    "SelectingLocator",
    "estimate_pose",
]


class MissionAbortedError(Exception):
    """The operator pressed abort: unwinds the running mission from inside a physics step.

    Deliberately not a ``LocoHarvError``: the mission must not catch it as a failed attempt
    and carry on with its reset.
    """


class ConsoleTicks:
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


class SelectingLocator:
    """The mission's locator, narrowed in the survey to the fruit the operator selected, and
    handing every estimate to ``on_estimates`` for the 3D view.

    Args:
        inner: the mission's own locator.
        surveying: whether the mission is in its survey now (only then is it narrowed).
        on_estimates: called with every list of estimates ``inner`` returns.
    """

    def __init__(
        self,
        inner: FruitLocator,
        surveying: Callable[[], bool],
        on_estimates: Callable[[list[FruitEstimate]], None],
    ) -> None:
        self.inner = inner
        self.surveying = surveying
        self.on_estimates = on_estimates
        self.selected_W: NDArray[np.float64] | None = None
        self.radius_m = 0.15

    def locate(self, robot: Robot) -> list[FruitEstimate]:
        estimates = list(self.inner.locate(robot))
        self.on_estimates(estimates)
        selected = self.selected_W
        if selected is not None and self.surveying():
            estimates = [
                e for e in estimates if float(np.linalg.norm(e.center_W - selected)) < self.radius_m
            ]
        return estimates


class RecordingPlanner:
    """The planner, handing every planned path to ``on_path(name, segments)`` as world-frame
    line segments, (s, 2, 3) [m], for the 3D view (``view``: the Spot arm's hand; ``harvest``:
    the dual arm's end-effectors)."""

    def __init__(
        self, inner: TriManualPlanner, on_path: Callable[[str, NDArray[np.float64]], None]
    ) -> None:
        self.inner = inner
        self.on_path = on_path

    @property
    def sequence_config(self) -> SequenceConfig:
        return self.inner.sequence_config

    @property
    def spec(self) -> HarvesterSpec:
        return self.inner.spec

    def plan_motion(
        self, scene: PlanningScene, arm: str, q_goal: ArrayLike, **options: Any
    ) -> JointTrajectory:
        return self.inner.plan_motion(scene, arm, q_goal, **options)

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
        self.on_path("view", _segments(points))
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
            self.on_path("harvest", np.concatenate(segments))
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
        self._teleop = KeyboardTeleop(session.keys, session.config.teleop, show=session.show_prompt)

    def choose(
        self, robot: Robot, estimates: Sequence[FruitEstimate], standoff_m: float
    ) -> TargetHint | None:
        """The nearest fruit the camera shows (the person picks one on the page instead)."""
        return nearest_fruit_hint(robot, estimates, standoff_m)

    def drive_to_standoff(self, robot: Robot, target_hint: TargetHint | None) -> None:
        """Walk to ``target_hint``'s stand-off pose (None: stay)."""
        ScriptedOperator(self.session.localization).drive_to_standoff(robot, target_hint)

    def on_prompt(self, robot: Robot, prompt: Prompt) -> Reaction:
        """Show the prompt; the person drives, then re-runs or gives up."""
        self.session.keys.clear()
        try:
            return self._teleop.on_prompt(robot, prompt)
        finally:
            self.session.show_prompt("")


def _segments(points: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Consecutive points as line segments, (n - 1, 2, 3)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < 2:
        return np.zeros((0, 2, 3))
    return np.stack([p[:-1], p[1:]], axis=1)


def estimate_pose(center_W: NDArray[np.float64], axis_W: NDArray[np.float64]) -> NDArray:
    """A pose with origin ``center_W`` and z along ``axis_W``, (4, 4)."""
    z = np.asarray(axis_W, dtype=float)
    z = z / max(float(np.linalg.norm(z)), 1e-9)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, 0], X[:3, 1], X[:3, 2], X[:3, 3] = x, np.cross(z, x), z, center_W
    return X
