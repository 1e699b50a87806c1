"""What every state handler works with: the robot and the mission's parts, the attempt under
way, and the moves and measurements more than one state needs.

A handler reads and changes a :class:`MissionContext` and returns a
:class:`~locoharv.mission.states.table.Transition`; it ends an attempt early by raising
:class:`AttemptFailed`. Nothing here reads the world except through the robot, the locator and
the world model.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import PathPlanningError
from locoharv.mission.config import MissionConfig
from locoharv.mission.execution import follow_arms_with_correction, follow_with_correction
from locoharv.mission.locator import FruitEstimate, FruitLocator
from locoharv.mission.operator import Operator, Prompt, TargetHint
from locoharv.mission.outcomes import Outcome
from locoharv.mission.states.table import MissionState
from locoharv.mission.world import WorldModel
from locoharv.planning.planner import ViewPlan
from locoharv.planning.scene import FruitBodies, PlanningScene
from locoharv.planning.sequence import FruitTarget, HarvestPlan, SequenceConfig, Step
from locoharv.robot.interface import ExecutionReport, Robot
from locoharv.robot.spec import HarvesterSpec
from locoharv.robot.trajectory import JointTrajectory
from locoharv.robot.transforms import inverse

__all__ = [
    "SMALL_ARMS",
    "AttemptFailed",
    "AttemptRecord",
    "HarvestPlanner",
    "MissionContext",
    "MissionResult",
]

logger = logging.getLogger("locoharv.mission.state_machine")

SMALL_ARMS = ("left_arm", "right_arm")


class HarvestPlanner(Protocol):
    """What the mission needs of a planner (:class:`~locoharv.planning.planner.TriManualPlanner`
    has it). Every call takes the world as a :class:`PlanningScene` value."""

    @property
    def sequence_config(self) -> SequenceConfig:
        """The harvest sequence's geometry (for the pinch-based re-location)."""
        ...

    @property
    def spec(self) -> HarvesterSpec:
        """The robot the planner plans for (its chains, poses and ideal fruit pose)."""
        ...

    def plan_view(
        self,
        scene: PlanningScene,
        fruit_B: ArrayLike,
        fruit_axis_B: ArrayLike | None = None,
        fruit_length_m: float | None = None,
    ) -> ViewPlan:
        """Problem (1) and the Spot arm's path to a view the pincher can harvest from."""
        ...

    def plan_harvest(
        self, scene: PlanningScene, fruit: FruitTarget, sequence: Sequence[Step] = ...
    ) -> HarvestPlan:
        """The harvest sequence (or a part of it) for ``fruit`` in M."""
        ...

    def plan_motion(
        self,
        scene: PlanningScene,
        arm: str,
        q_goal: ArrayLike,
        *,
        speed_fraction: float = 1.0,
        hold_fruit: bool = False,
    ) -> JointTrajectory:
        """One arm's collision-checked move to ``q_goal`` (survey, rest, fold, carry)."""
        ...


@dataclass
class AttemptRecord:
    """One attempt at one target.

    Attributes:
        target: index of the target in the survey's order.
        attempt: 1-based attempt number at this target.
        outcome: how it ended.
        reason: why, in words.
        start_time: robot time of the attempt's first view [s].
        nbv_start_time: robot time of the last view's start (after any re-run) [s].
        held_time: robot time the fruit was verified held, arms folded [s] (success only).
        end_time: robot time the attempt ended (after the reset) [s].
        prompts: operator prompts during the attempt.
        estimate: the target estimate the harvest was planned from (W), if it got that far.
    """

    target: int
    attempt: int
    outcome: Outcome | None = None
    reason: str = ""
    start_time: float = 0.0
    nbv_start_time: float = 0.0
    held_time: float | None = None
    end_time: float = 0.0
    prompts: int = 0
    estimate: FruitEstimate | None = None

    @property
    def cycle_time_s(self) -> float | None:
        """View start to fruit held with the arms folded [s] (success only)."""
        if self.held_time is None:
            return None
        return self.held_time - self.nbv_start_time

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {
            "target": self.target,
            "attempt": self.attempt,
            "outcome": None if self.outcome is None else self.outcome.value,
            "reason": self.reason,
            "start_time": self.start_time,
            "nbv_start_time": self.nbv_start_time,
            "held_time": self.held_time,
            "end_time": self.end_time,
            "cycle_time_s": self.cycle_time_s,
            "prompts": self.prompts,
            "estimate": None if self.estimate is None else self.estimate.to_dict(),
        }


@dataclass
class MissionResult:
    """What a mission run did.

    Attributes:
        attempts: every attempt, in order.
        outcomes: the final outcome per target (the last attempt's), in the survey's order; a
            single ``perception_failure`` when nothing was seen.
        log: every transition and message.
        targets: the surveyed targets, in harvest order.
    """

    attempts: list[AttemptRecord] = field(default_factory=list)
    outcomes: list[Outcome] = field(default_factory=list)
    log: list[dict[str, Any]] = field(default_factory=list)
    targets: list[FruitEstimate] = field(default_factory=list)

    @property
    def harvested(self) -> int:
        """Targets harvested."""
        return sum(o is Outcome.SUCCESS for o in self.outcomes)


class AttemptFailed(Exception):  # noqa: N818 (control flow, not an error of the program)
    """Raised by a handler: ends the current attempt with ``outcome``."""

    def __init__(self, outcome: Outcome, reason: str) -> None:
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason


@dataclass
class MissionContext:
    """The robot, the mission's parts and the state of the run, shared by the handlers.

    Attributes:
        robot, planner, locator, operator, config, world: as :class:`~locoharv.mission.Mission`
            takes them.
        hint: where the operator drives to for the approach (None: the robot is there).
        state: the current state.
        result: what the run has done so far (its ``log`` is the mission's log).
        target: the current target's latest estimate.
        record: the attempt under way (None between attempts).
        view: the view the Spot arm went to (None at rest).
        prompt: the prompt WAIT answers.
        replans: view re-plans since the last prompt.
        hung_W: where the target hung before the harvest (W) [m].
        target_bodies: the bodies the world model gave the target when its harvest was
            planned: the fruit the arms went for, held or touched until the reset (it has left
            the place its estimate names).
        holding: the cage holds a fruit.
        q_rest: the Spot arm's rest pose, where the approach left it [rad].
        sag: each arm's last steady-state compensation, fed forward (``execution.py``).
    """

    robot: Robot
    planner: HarvestPlanner
    locator: FruitLocator
    operator: Operator
    config: MissionConfig
    world: WorldModel
    hint: TargetHint | None = None
    state: MissionState = MissionState.APPROACH
    result: MissionResult = field(default_factory=MissionResult)
    target: FruitEstimate | None = None
    record: AttemptRecord | None = None
    view: ViewPlan | None = None
    prompt: Prompt | None = None
    replans: int = 0
    hung_W: NDArray[np.float64] | None = None
    target_bodies: FruitBodies | None = None
    holding: bool = False
    q_rest: NDArray[np.float64] | None = None
    sag: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    # ------------------------------------------------------------------ logging
    def emit(self, event: str, message: str = "", **data: Any) -> None:
        """Append an entry to the log (robot time, state, event, message, data)."""
        entry: dict[str, Any] = {
            "time": round(float(self.robot.time()), 4),
            "state": self.state.value,
            "event": event,
            "message": message,
        }
        entry.update(data)
        self.result.log.append(entry)
        logger.info("[%7.2f s] %-15s %-12s %s", entry["time"], self.state.value, event, message)

    # ------------------------------------------------------------------ attempts
    def start_attempt(self, index: int, attempt: int) -> str:
        """Begin attempt ``attempt`` at target ``index``; returns the NBV entry message."""
        c = self.config
        record = AttemptRecord(index, attempt, start_time=self.robot.time())
        self.record = record
        self.result.attempts.append(record)
        self.replans = 0
        self.target_bodies = None
        if attempt == 1:
            return f"target {index + 1}, attempt {attempt} of {c.attempts_per_fruit}"
        return f"retry: attempt {attempt} of {c.attempts_per_fruit}"

    def end_attempt(self, outcome: Outcome, reason: str) -> None:
        """Record the attempt's outcome and stop the robot (the reset follows)."""
        assert self.record is not None
        self.record.outcome, self.record.reason = outcome, reason
        self.emit("outcome", f"{outcome.value}: {reason}", outcome=outcome.value)
        self.robot.stop()

    def check_timeout(self) -> None:
        """Raises :class:`AttemptFailed` (timeout) when the attempt is over its budget."""
        record = self.record
        if record is None:
            return
        elapsed = self.robot.time() - record.start_time
        if elapsed > self.config.attempt_timeout_s:
            raise AttemptFailed(
                Outcome.TIMEOUT,
                f"attempt took {elapsed:.0f} s (budget {self.config.attempt_timeout_s:.0f} s)",
            )

    # -------------------------------------------------------------------- frames
    def X_WB(self) -> NDArray[np.float64]:
        """The body's pose, as the robot reports it."""
        return np.asarray(self.robot.body_pose(), dtype=float)

    def X_WM(self) -> NDArray[np.float64]:
        """The dual-arm mount in W, from the measured Spot arm joints."""
        q = self.robot.joint_positions("spot_arm")
        return self.X_WB() @ self.spec.chain("spot_arm").fk(q)

    def to_M(self, estimate: FruitEstimate) -> FruitTarget:
        """``estimate`` in the mount frame M."""
        X_MW = inverse(self.X_WM())
        center = X_MW[:3, :3] @ estimate.center_W + X_MW[:3, 3]
        axis = X_MW[:3, :3] @ estimate.axis_W
        return FruitTarget(center, axis / np.linalg.norm(axis), estimate.length_m)

    def cage_W(self) -> NDArray[np.float64]:
        """The cage's tool point in W, from the measured joints."""
        q = self.robot.joint_positions("right_arm")
        X = self.X_WM() @ self.spec.chain("right_arm").fk(q)
        return X[:3, 3]

    # ------------------------------------------------------------------ sensing
    def scene(self, estimate: FruitEstimate | None) -> PlanningScene:
        """The world as the robot knows it now, with ``estimate`` as the target."""
        return self.world.planning_scene(estimate)

    def locate(self) -> list[FruitEstimate]:
        """The fruit the locator sees now."""
        return list(self.locator.locate(self.robot))

    def match(
        self, estimates: list[FruitEstimate], near_W: NDArray[np.float64]
    ) -> FruitEstimate | None:
        """The estimate nearest ``near_W`` within ``match_radius_m``, or None."""
        best, best_d = None, self.config.match_radius_m
        for e in estimates:
            d = float(np.linalg.norm(e.center_W - near_W))
            if d <= best_d:
                best, best_d = e, d
        return best

    # ------------------------------------------------------------------ motions
    def follow(
        self,
        arm: str,
        trajectory: JointTrajectory,
        what: str,
        placed: bool = False,
        precise: bool = True,
    ) -> None:
        """Execute ``trajectory`` (``precise``: corrected at its end, ``mission.execution``);
        raises :class:`AttemptFailed` (collision abort) when the arm stopped far short of its
        goal (or, ``placed``, a small arm's tool did)."""
        self.follow_together(((arm, trajectory, what, placed, precise),))

    def follow_together(
        self, motions: Sequence[tuple[str, JointTrajectory, str, bool, bool]]
    ) -> None:
        """Execute several arms' motions at once, each ``(arm, trajectory, what, placed,
        precise)`` as :meth:`follow` takes them; the first arm found blocked fails the
        attempt."""
        c = self.config
        precise = any(m[4] for m in motions)
        if len(motions) > 1 and not all(m[4] == precise for m in motions):
            raise ValueError("motions run together are all precise or none")
        reports = follow_arms_with_correction(
            self.robot,
            {arm: trajectory for arm, trajectory, *_ in motions},
            c.rate_hz,
            c.correct_steady_state,
            self.sag,
            precise,
        )
        for arm, trajectory, what, placed, _ in motions:
            self._check_reached(arm, trajectory, what, placed, reports[arm])

    def _check_reached(
        self,
        arm: str,
        trajectory: JointTrajectory,
        what: str,
        placed: bool,
        report: ExecutionReport,
    ) -> None:
        c = self.config
        goal = np.asarray(trajectory.positions[-1], dtype=float)
        q = self.robot.joint_positions(arm)
        error = float(np.abs(goal - q).max())
        if error > c.blocked_error_rad:
            raise AttemptFailed(
                Outcome.COLLISION_ABORT,
                f"{what}: {arm} stopped {math.degrees(error):.1f}° short of its goal, blocked "
                f"({report.reason or 'tracking error'})",
            )
        if placed and arm in SMALL_ARMS:
            # A few degrees short on the small arms' long links can leave the tool centimetres
            # off: the cage stopped under a neighbouring fruit closes on nothing.
            chain = self.spec.chain(arm)
            distance = float(np.linalg.norm(chain.position(goal) - chain.position(q)))
            if distance > c.blocked_distance_m:
                raise AttemptFailed(
                    Outcome.COLLISION_ABORT,
                    f"{what}: {arm}'s tool stopped {distance * 1e3:.0f} mm short of its goal, "
                    f"blocked ({report.reason or 'tracking error'})",
                )

    def move(self, arm: str, q_goal: ArrayLike, what: str, *, sag: bool = True) -> bool:
        """A planned, collision-checked move of ``arm`` to ``q_goal`` (a fruit in the cage is
        carried at ``carry_speed_fraction`` and may touch the tools), streamed with correction.

        Returns False (and logs ``<what>_blocked``) when the planner finds no free motion: the
        arm then stays where it is, for the next plan to start from.
        """
        c = self.config
        fraction = c.carry_speed_fraction if self.holding else 1.0
        scene = self.scene(self.target)
        touching = self.holding or self.record is not None
        if touching and self.target_bodies is not None:
            scene = scene.with_fruit(self.target_bodies)
        try:
            trajectory = self.planner.plan_motion(
                scene, arm, q_goal, speed_fraction=fraction, hold_fruit=touching
            )
        except PathPlanningError as exc:
            self.emit(f"{what}_blocked", f"no collision-free {what} motion ({exc})")
            return False
        follow_with_correction(
            self.robot, arm, trajectory, c.rate_hz, c.correct_steady_state,
            self.sag if sag else None,
        )  # fmt: skip
        return True

    def rest_spot_arm(self) -> None:
        """The Spot arm back to its rest pose (planned; carried slowly with a fruit)."""
        if self.q_rest is None:
            return
        q_now = self.robot.joint_positions("spot_arm")
        if float(np.abs(q_now - self.q_rest).max()) < 0.01:
            return
        if self.move("spot_arm", self.q_rest, "rest", sag=False):
            self.view = None

    def sequence_config(self) -> SequenceConfig:
        """The planner's sequence geometry (for the pinch-based re-location)."""
        return self.planner.sequence_config

    @property
    def spec(self) -> HarvesterSpec:
        """The robot, as the planner's spec describes it (chains, folded poses, ideal fruit)."""
        return self.planner.spec
