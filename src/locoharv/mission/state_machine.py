"""The semi-autonomous harvesting mission of the paper's Fig. 7, as an explicit state machine.

States and transitions (:data:`TRANSITIONS` is the whole table; any other transition raises)::

    APPROACH -> SURVEY -> NBV -> PERCEIVE -> WORKSPACE_CHECK -> HARVEST -> VERIFY -> RESET
    SURVEY -> DONE                       (nothing visible)
    NBV -> WAIT                          (out of the Spot arm's reach: prompt)
    WORKSPACE_CHECK -> NBV               (re-plan the view from the refined estimate)
    WORKSPACE_CHECK -> WAIT              (outside the workspace: prompt)
    WAIT -> NBV                          (repositioned or re-run)
    NBV | PERCEIVE | WORKSPACE_CHECK | WAIT | HARVEST -> RESET   (the attempt failed)
    RESET -> NBV                         (retry)
    RESET -> NEXT -> NBV                 (next target)
    RESET | NEXT -> DONE

- APPROACH: the operator drives the base to a stand-off pose (teleoperation; base velocity
  commands through the ``Robot``).
- SURVEY: the locator lists the visible fruit; they are ordered (nearest or lowest first) and
  become the targets, harvested in turn.
- NBV: Problem (1) for the target and the Spot arm's path to it, streamed at 10 Hz. No view
  within tolerance (out of the Spot arm's reach) prompts the operator (WAIT).
- PERCEIVE: the locator re-localises the target from the view (nearest estimate to the last
  one, within ``match_radius_m``); nothing there: ``target_lost``.
- WORKSPACE_CHECK: the target in the mount frame M against the ideal target
  ``dual_arm_constants.IDEAL_FRUIT_IN_MOUNT_M``. Within ``workspace_tolerance_m``, and every
  target of the sequence within the small arms' inverse kinematics (``check_reach``): HARVEST.
  Otherwise the view is first re-planned from the refined estimate (``nbv_replans`` times),
  then the operator is prompted with a concrete message ("target 0.31 m left of the dual-arm
  workspace: reposition the robot") and the mission WAITs for the reaction.
- WAIT: the Spot arm returns to its rest pose and the operator reacts: repositioned or rerun
  (back to NBV), or gave up (``out_of_workspace``).
- HARVEST: the pinch phase of the sequence (``PINCH_PHASE``) planned and executed step by step;
  then the fruit is re-located (it hangs from the pinch now) and the rest (``HARVEST_PHASE``) is
  re-planned from the new estimate and executed. Arm steps stream with steady-state correction
  (``follow_with_correction``); end-effector steps are timed commands. An arm that stops far
  short of its goal was blocked: ``collision_abort``. A re-localisation that finds nothing:
  ``target_lost``.
- VERIFY: is the fruit held? The cage's measured closure (fingers stopped short of fully closed
  means something is inside, which settles it) and, where the locator sees it, the fruit near
  the cage and not where it hung.
- RESET: re-initialise the joints: after a failure the pincher and cage open and both small arms
  fold (collision-checked paths, straight joint moves if none exists); the Spot arm goes back to
  its rest pose along the reverse of its view path. Then a retry (attempts left), the next
  target (NEXT), or DONE.

Every transition and message is appended to :attr:`Mission.log` (dicts with ``time``, ``state``,
``event``, ``message``) and every attempt ends with an :class:`~locoharv.mission.outcomes.Outcome`.
The mission talks to the ``Robot`` protocol only: it never asks which backend it drives.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from locoharv.errors import (
    LocoHarvError,
    NbvInfeasibleError,
    PathPlanningError,
    SequenceStepError,
)
from locoharv.mission.execution import follow_with_correction
from locoharv.mission.locator import FruitEstimate, FruitLocator
from locoharv.mission.operator import Operator, Prompt, Reaction, TargetHint
from locoharv.mission.outcomes import Outcome
from locoharv.mission.world import RobotOnlyWorld, WorldModel
from locoharv.planning.paths import arm_limits
from locoharv.planning.planner import ViewPlan
from locoharv.planning.scene import PlanningScene
from locoharv.planning.sequence import (
    HARVEST_PHASE,
    PINCH_PHASE,
    FruitTarget,
    HarvestPlan,
    SequenceConfig,
    Step,
    fruit_below_pinch,
    reach_problem,
)
from locoharv.robot import dual_arm_constants as dac
from locoharv.robot.arms import arm_chain, arm_joints
from locoharv.robot.interface import Robot
from locoharv.robot.trajectory import JointTrajectory, time_parameterize
from locoharv.robot.transforms import inverse

__all__ = [
    "TRANSITIONS",
    "AttemptRecord",
    "HarvestPlanner",
    "IllegalTransitionError",
    "Mission",
    "MissionConfig",
    "MissionResult",
    "MissionState",
    "workspace_message",
]

logger = logging.getLogger(__name__)

SMALL_ARMS = ("left_arm", "right_arm")
ALL_ARMS = ("spot_arm", "left_arm", "right_arm")
_IDEAL_M = np.array(dac.IDEAL_FRUIT_IN_MOUNT_M)
# Outcomes after which a target is not attempted again.
_FINAL = (Outcome.SUCCESS, Outcome.SLIP, Outcome.OUT_OF_WORKSPACE, Outcome.ABORTED)

# The reset's fold steps, planned collision-checked by the planner like the sequence's own.
# After a missed pinch: open, and back off to the pre-grasp the way the jaws came.
_PINCH_BACK_OFF: tuple[Step, ...] = (
    Step("open_pincher", end_effector="pincher", value=0.0),
    Step(
        "pinch_back_off",
        arm="left_arm",
        target="pregrasp",
        allow=("pincher_peduncle", "pincher_fruit"),
    ),
)

_RESET_FOLD: tuple[Step, ...] = (
    Step("reset_fold_left", arm="left_arm", target="folded"),
    Step("reset_fold_right", arm="right_arm", target="folded"),
)


class MissionState(enum.StrEnum):
    """The states of the mission (module docstring)."""

    APPROACH = "approach"
    SURVEY = "survey"
    NBV = "nbv"
    PERCEIVE = "perceive"
    WORKSPACE_CHECK = "workspace_check"
    WAIT = "wait"
    HARVEST = "harvest"
    VERIFY = "verify"
    RESET = "reset"
    NEXT = "next"
    DONE = "done"


S = MissionState
TRANSITIONS: Mapping[MissionState, frozenset[MissionState]] = {
    S.APPROACH: frozenset({S.SURVEY}),
    S.SURVEY: frozenset({S.NBV, S.DONE}),
    S.NBV: frozenset({S.PERCEIVE, S.WAIT, S.RESET}),
    S.PERCEIVE: frozenset({S.WORKSPACE_CHECK, S.RESET}),
    S.WORKSPACE_CHECK: frozenset({S.HARVEST, S.NBV, S.WAIT, S.RESET}),
    S.WAIT: frozenset({S.NBV, S.RESET}),
    S.HARVEST: frozenset({S.VERIFY, S.RESET}),
    S.VERIFY: frozenset({S.RESET}),
    S.RESET: frozenset({S.NBV, S.NEXT, S.DONE}),
    S.NEXT: frozenset({S.NBV, S.DONE}),
    S.DONE: frozenset(),
}


class IllegalTransitionError(LocoHarvError):
    """The mission tried a transition that :data:`TRANSITIONS` does not allow (a bug)."""


@dataclass(frozen=True)
class MissionConfig:
    """Settings of the mission (loadable with ``config.from_dict``).

    Attributes:
        attempts_per_fruit: attempts at each target before moving on (1 = the paper's single
            attempt); a prompt answered by repositioning does not use one up, and a fruit that
            slipped (gone from its stem, not in the cage) is not tried again [-].
        max_fruits: targets to harvest from the stand-off pose, at most [-].
        order: how the visible fruit are ordered: ``nearest`` (horizontal distance from the
            base), ``lowest`` (height) or ``confidence``.
        workspace_tolerance_m: largest distance of the target from the ideal target in M that
            the sequence accepts [m]. The sequence's targets follow the fruit, so this is the
            region where both small arms reach and the cage stays near level (docs/mission.md).
        nbv_replans: times the view is re-planned from the refined estimate before the
            operator is prompted [-].
        max_prompts: prompts per target; one more is answered as a give-up [-].
        match_radius_m: an estimate is the target when it lies this close to the last
            estimate [m] (the lab fruit swings ±5 cm on its cord; camera estimates from the
            stand-off are a few centimetres off).
        refresh_after_s: a target estimate older than this is refreshed before the view [s].
        relocate: after the pinch, the right arm's fruit target comes from the locator
            (``locator``) or from the measured pincher position (``pinch``: the fruit hanging
            plumb below the pinch point, by the planned grasp height); the locator must see
            the fruit either way. In three traced orchard trials the locator's estimate after
            the pinch was within 2 mm of the fruit, while the fruit hung 14-16 mm beside the
            pinch point (the stiff pedicel below the jaws is not plumb).
        relocate_retries: times the fruit is located again, ``settle_s`` later, when the
            fruit hanging from the pinch is out of the right arm's reach (the wind swings it on
            its pedicel: in the orchard with gusts up to 4 Hz, 2 cm swings left the cage's
            target a few millimetres out of reach) [-].
        rate_hz: arm command rate [Hz] (the paper: 10 Hz).
        correct_steady_state: apply the executor's steady-state compensation.
        blocked_error_rad: an arm this far from its goal after a motion was blocked [rad]
            (servo sag is a few degrees; ``follow_with_correction`` caps its correction at
            0.06 rad).
        blocked_distance_m: the cage whose tool point ends this far from where its encircling
            goal puts it was blocked too [m] (the twin: stopped under a neighbour's fruit): the
            cage's 12 mm clearance around the widest fruit and the pincher's ±19 mm pads take
            a few millimetres of servo sag, not centimetres.
        settle_s: stand still this long after the view before perceiving (the arm's motion
            swings the fruit and shakes the camera) [s].
        verify_settle_s: wait this long before checking the grasp [s].
        held_closure_max: a cage commanded closed that measures less than this close fraction
            holds something [-] (fully closed = 1): the empty cage's fingertips meet at 0.87,
            a held fruit stops them at 0.3-0.65 (the twin).
        held_distance_m: a located fruit this close to the cage's tool point moves with it [m].
        on_tree_distance_m: a located fruit this close to where it hung before the harvest is
            still on its stem [m].
        attempt_timeout_s: time budget of one attempt, from its view [s].
        standoff_fruit_B_m: where a prompt for reach puts the fruit relative to the base,
            (x forward, y left) [m] (in front of the Spot arm's ready pose, with the mount
            0.30 m short of it).
        release_between_fruits: open the cage over the robot before the next target (the
            fruit is dropped into the bin) [-].
        end_effector_time_s: duration of the reset's end-effector commands [s].
        carry_speed_fraction: fraction of the Spot arm's velocity and acceleration limits its
            return to rest uses while the cage holds a fruit (the twin showed the full-speed
            return shaking a fruit out of the cage) [-].
        survey_spot_arm_q: Spot arm joints the survey looks from [rad] (the operator points
            the wrist camera at the canopy); None: where the approach left the arm.
        pinch_closure_max: a pincher commanded closed that measures more than this close
            fraction closed on nothing: the twin's 7 mm pedicel stops the jaws at 0.974 (the
            pads give), empty jaws close to 1.000 [-].
        pinch_retries: times a missed pinch is tried again, from a fresh estimate, before
            the attempt ends as a detach failure [-].
        check_reach: the workspace check also asks the arms' inverse kinematics whether
            every target of the sequence is reachable (``planning.sequence.reach_problem``):
            the common workspace is far narrower than ``workspace_tolerance_m`` along some
            directions (docs/planning.md has the map) [-].
    """

    attempts_per_fruit: int = 1
    max_fruits: int = 1
    order: Literal["nearest", "lowest", "confidence"] = "nearest"
    workspace_tolerance_m: float = 0.05
    nbv_replans: int = 1
    max_prompts: int = 3
    match_radius_m: float = 0.15
    refresh_after_s: float = 2.0
    relocate: Literal["locator", "pinch"] = "locator"
    relocate_retries: int = 2
    rate_hz: float = 10.0
    correct_steady_state: bool = True
    blocked_error_rad: float = 0.15
    blocked_distance_m: float = 0.02
    settle_s: float = 0.5
    verify_settle_s: float = 0.3
    held_closure_max: float = 0.8
    held_distance_m: float = 0.1
    on_tree_distance_m: float = 0.05
    attempt_timeout_s: float = 180.0
    standoff_fruit_B_m: tuple[float, float] = (1.15, 0.0)
    release_between_fruits: bool = True
    end_effector_time_s: float = 0.8
    carry_speed_fraction: float = 0.2
    survey_spot_arm_q: tuple[float, ...] | None = None
    pinch_closure_max: float = 0.99
    pinch_retries: int = 1
    check_reach: bool = True

    def __post_init__(self) -> None:
        if self.attempts_per_fruit < 1:
            raise ValueError(f"attempts_per_fruit must be >= 1, got {self.attempts_per_fruit}")
        if self.max_fruits < 1:
            raise ValueError(f"max_fruits must be >= 1, got {self.max_fruits}")
        if self.order not in ("nearest", "lowest", "confidence"):
            raise ValueError(
                f"unknown order {self.order!r}; available: nearest, lowest, confidence"
            )
        if self.relocate not in ("locator", "pinch"):
            raise ValueError(f"unknown relocate {self.relocate!r}; available: locator, pinch")
        for name in (
            "workspace_tolerance_m",
            "match_radius_m",
            "rate_hz",
            "attempt_timeout_s",
            "blocked_distance_m",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.pinch_retries < 0:
            raise ValueError(f"pinch_retries must be >= 0, got {self.pinch_retries}")
        if self.relocate_retries < 0:
            raise ValueError(f"relocate_retries must be >= 0, got {self.relocate_retries}")
        if not 0 < self.carry_speed_fraction <= 1:
            raise ValueError(
                f"carry_speed_fraction must be in (0, 1], got {self.carry_speed_fraction}"
            )


class HarvestPlanner(Protocol):
    """What the mission needs of a planner (:class:`~locoharv.planning.planner.TriManualPlanner`
    has it). Every call takes the world as a :class:`PlanningScene` value."""

    @property
    def sequence_config(self) -> SequenceConfig:
        """The harvest sequence's geometry (for the pinch-based re-location)."""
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


class _AttemptFailedError(Exception):
    """Internal: ends the current attempt with an outcome."""

    def __init__(self, outcome: Outcome, reason: str) -> None:
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason


_DIRECTIONS = (
    (0, "in front of", "short of"),
    (1, "left of", "right of"),
    (2, "above", "below"),
)


def workspace_message(offset_B: ArrayLike) -> str:
    """The operator's message for a target ``offset_B`` (body frame, [m]) away from the ideal:
    its largest component in words, e.g. "target 0.31 m left of the dual-arm workspace:
    reposition the robot"."""
    offset = np.asarray(offset_B, dtype=float)
    axis = int(np.argmax(np.abs(offset)))
    _, plus, minus = _DIRECTIONS[axis]
    word = plus if offset[axis] >= 0 else minus
    return f"target {abs(offset[axis]):.2f} m {word} the dual-arm workspace: reposition the robot"


class Mission:
    """The harvesting mission over one robot (module docstring).

    Args:
        robot: the backend (sim or hardware).
        planner: the tri-manual planner (NBV and the dual-arm sequence).
        locator: where the fruit are (camera or motion capture).
        operator: the person in the loop (or a script playing one).
        config: mission settings.
        world: what the robot knows of the world, as a planning scene for a target
            (:class:`~locoharv.mission.world.WorldModel`); default: the robot alone, from its
            measured joints and body pose (:class:`~locoharv.mission.world.RobotOnlyWorld`).
    """

    def __init__(
        self,
        robot: Robot,
        planner: HarvestPlanner,
        locator: FruitLocator,
        operator: Operator,
        config: MissionConfig | None = None,
        world: WorldModel | None = None,
    ) -> None:
        self.robot = robot
        self.planner = planner
        self.locator = locator
        self.operator = operator
        self.config = config or MissionConfig()
        self.world = world if world is not None else RobotOnlyWorld(robot)
        self.state = MissionState.APPROACH
        self.log: list[dict[str, Any]] = []
        self._q_rest: NDArray[np.float64] | None = None
        self._view: ViewPlan | None = None
        self._record: AttemptRecord | None = None
        self._target: FruitEstimate | None = None
        self._hung_W: NDArray[np.float64] | None = None
        self._holding = False
        # Each arm's last steady-state compensation, fed forward (execution.py).
        self._sag: dict[str, NDArray[np.float64]] = {}

    # ------------------------------------------------------------------ logging
    def _emit(self, event: str, message: str = "", **data: Any) -> None:
        entry: dict[str, Any] = {
            "time": round(float(self.robot.time()), 4),
            "state": self.state.value,
            "event": event,
            "message": message,
        }
        entry.update(data)
        self.log.append(entry)
        logger.info("[%7.2f s] %-15s %-12s %s", entry["time"], self.state.value, event, message)

    def _goto(self, state: MissionState, message: str = "") -> None:
        if state not in TRANSITIONS[self.state]:
            raise IllegalTransitionError(
                f"transition {self.state.value} -> {state.value} is not allowed; allowed: "
                f"{', '.join(sorted(s.value for s in TRANSITIONS[self.state])) or 'none'}"
            )
        previous = self.state
        self.state = state
        self._emit("enter", message, previous=previous.value)

    # -------------------------------------------------------------------- frames
    def _X_WB(self) -> NDArray[np.float64]:
        return np.asarray(self.robot.body_pose(), dtype=float)

    def _X_WM(self) -> NDArray[np.float64]:
        """The dual-arm mount in W, from the measured Spot arm joints."""
        q = self.robot.joint_positions("spot_arm")
        return self._X_WB() @ arm_chain("spot_arm").fk(q)

    def _to_M(self, estimate: FruitEstimate) -> FruitTarget:
        X_MW = inverse(self._X_WM())
        center = X_MW[:3, :3] @ estimate.center_W + X_MW[:3, 3]
        axis = X_MW[:3, :3] @ estimate.axis_W
        return FruitTarget(center, axis / np.linalg.norm(axis), estimate.length_m)

    def _cage_W(self) -> NDArray[np.float64]:
        q = self.robot.joint_positions("right_arm")
        X = self._X_WM() @ arm_chain("right_arm").fk(q)
        return X[:3, 3]

    # ------------------------------------------------------------------ helpers
    def _scene(self, estimate: FruitEstimate | None) -> PlanningScene:
        """The world as the robot knows it now, with ``estimate`` as the target."""
        return self.world.planning_scene(estimate)

    def _order(self, estimates: list[FruitEstimate]) -> list[FruitEstimate]:
        order = self.config.order
        if order == "confidence":
            return sorted(estimates, key=lambda e: -e.confidence)
        if order == "lowest":
            return sorted(estimates, key=lambda e: float(e.center_W[2]))
        p = self._X_WB()[:2, 3]
        return sorted(estimates, key=lambda e: float(np.linalg.norm(e.center_W[:2] - p)))

    def _match(
        self, estimates: list[FruitEstimate], near_W: NDArray[np.float64]
    ) -> FruitEstimate | None:
        best, best_d = None, self.config.match_radius_m
        for e in estimates:
            d = float(np.linalg.norm(e.center_W - near_W))
            if d <= best_d:
                best, best_d = e, d
        return best

    def _check_timeout(self) -> None:
        record = self._record
        if record is None:
            return
        elapsed = self.robot.time() - record.start_time
        if elapsed > self.config.attempt_timeout_s:
            raise _AttemptFailedError(
                Outcome.TIMEOUT,
                f"attempt took {elapsed:.0f} s (budget {self.config.attempt_timeout_s:.0f} s)",
            )

    def _follow(
        self, arm: str, trajectory: JointTrajectory, what: str, placed: bool = False
    ) -> None:
        c = self.config
        report = follow_with_correction(
            self.robot, arm, trajectory, c.rate_hz, c.correct_steady_state, self._sag
        )
        goal = np.asarray(trajectory.positions[-1], dtype=float)
        q = self.robot.joint_positions(arm)
        error = float(np.abs(goal - q).max())
        if error > c.blocked_error_rad:
            raise _AttemptFailedError(
                Outcome.COLLISION_ABORT,
                f"{what}: {arm} stopped {math.degrees(error):.1f}° short of its goal, blocked "
                f"({report.reason or 'tracking error'})",
            )
        if placed and arm in SMALL_ARMS:
            # A few degrees short on the small arms' long links can leave the tool centimetres
            # off: the cage stopped under a neighbouring fruit closes on nothing.
            chain = arm_chain(arm)
            distance = float(np.linalg.norm(chain.position(goal) - chain.position(q)))
            if distance > c.blocked_distance_m:
                raise _AttemptFailedError(
                    Outcome.COLLISION_ABORT,
                    f"{what}: {arm}'s tool stopped {distance * 1e3:.0f} mm short of its goal, "
                    f"blocked ({report.reason or 'tracking error'})",
                )

    def _straight(self, arm: str, q_goal: ArrayLike) -> JointTrajectory:
        vel, acc = arm_limits(arm)
        path = np.stack([self.robot.joint_positions(arm), np.asarray(q_goal, dtype=float)])
        return time_parameterize(path, vel, acc, joint_names=arm_joints(arm))

    # ------------------------------------------------------------------- states
    def _approach(self, hint: TargetHint | None) -> None:
        self._emit(
            "operator", "operator drives to the stand-off pose" if hint else "stand-off pose given"
        )
        self.operator.drive_to_standoff(self.robot, hint)
        self.robot.command_base(0.0, 0.0, 0.0)
        self._q_rest = self.robot.joint_positions("spot_arm").copy()

    def _survey(self) -> list[FruitEstimate]:
        q_survey = self.config.survey_spot_arm_q
        if q_survey is not None:
            traj = self._straight("spot_arm", q_survey)
            follow_with_correction(self.robot, "spot_arm", traj, self.config.rate_hz)
            self.robot.wait(self.config.settle_s)
            self._emit("survey_pose", "wrist camera pointed at the canopy")
        estimates = self._order(list(self.locator.locate(self.robot)))[: self.config.max_fruits]
        self._emit(
            "survey",
            f"{len(estimates)} target(s) visible" if estimates else "no fruit visible",
            targets=[e.to_dict() for e in estimates],
        )
        return estimates

    def _nbv(self) -> Prompt | None:
        """View of the target; returns a prompt when the target is out of the arm's reach."""
        assert self._target is not None and self._record is not None
        robot = self.robot
        self._record.nbv_start_time = robot.time()
        if robot.time() - self._target.time > self.config.refresh_after_s:
            fresh = self._match(list(self.locator.locate(robot)), self._target.center_W)
            if fresh is not None:
                self._target = fresh
                self._emit("refresh", "target estimate refreshed", estimate=fresh.to_dict())
        X_WB = self._X_WB()
        R, p = X_WB[:3, :3], X_WB[:3, 3]
        fruit_B = R.T @ (self._target.center_W - p)
        axis_B = R.T @ self._target.axis_W
        scene = self._scene(self._target)
        try:
            view = self.planner.plan_view(scene, fruit_B, axis_B, self._target.length_m)
        except NbvInfeasibleError as exc:
            target = np.array([*self.config.standoff_fruit_B_m, fruit_B[2]])
            offset = fruit_B - target
            suggested = (float(offset[0]), float(offset[1]), math.atan2(fruit_B[1], fruit_B[0]))
            d = float(np.hypot(fruit_B[0], fruit_B[1]))
            message = (
                f"target {d:.2f} m away is out of the Spot arm's reach ({exc.reason}): "
                "reposition the robot"
            )
            self._emit("nbv_infeasible", str(exc))
            return Prompt("reach", message, offset, suggested, robot.time())
        except PathPlanningError as exc:
            raise _AttemptFailedError(
                Outcome.PLANNING_FAILURE, f"Spot arm path to the view: {exc}"
            ) from exc
        self._view = view
        self._emit(
            "nbv_planned",
            f"view {view.nbv.position_error_m * 1e3:.1f} mm / "
            f"{math.degrees(view.nbv.orientation_error_rad):.2f}° from the goal, "
            f"{view.trajectory.duration:.1f} s motion",
            exact=bool(view.nbv.exact),
            planning_s=round(view.planning_time_s, 3),
        )
        self._follow("spot_arm", view.trajectory, "view")
        robot.wait(self.config.settle_s)
        return None

    def _perceive(self) -> None:
        assert self._target is not None
        estimates = list(self.locator.locate(self.robot))
        match = self._match(estimates, self._target.center_W)
        if match is None:
            raise _AttemptFailedError(
                Outcome.TARGET_LOST,
                f"target not found again from the view ({len(estimates)} fruit seen, none within "
                f"{self.config.match_radius_m:.2f} m)",
            )
        moved = float(np.linalg.norm(match.center_W - self._target.center_W))
        self._target = match
        self._emit(
            "relocalised",
            f"target re-localised ({moved * 1e3:.0f} mm from the last estimate)",
            estimate=match.to_dict(),
        )

    def _workspace_check(self) -> tuple[Prompt, str] | None:
        """None when the target is in the dual arm's workspace; else the operator's prompt,
        with why (too far from the ideal pose, or a target out of the arms' reach)."""
        assert self._target is not None
        c = self.config
        fruit_M = self._to_M(self._target)
        X_BM = inverse(self._X_WB()) @ self._X_WM()
        offset = X_BM[:3, :3] @ (fruit_M.center_M - _IDEAL_M)
        distance = float(np.linalg.norm(offset))
        message = workspace_message(offset)
        if distance > c.workspace_tolerance_m:
            reason = f"{distance * 1e3:.0f} mm from the ideal pose"
        else:
            problem = reach_problem(fruit_M, self._sequence_config()) if c.check_reach else None
            if problem is None:
                self._emit("in_workspace", f"target {distance * 1e3:.0f} mm from the ideal pose")
                return None
            reason = f"out of the arms' reach ({problem})"
            message += f" (target {reason})"
        suggested = (float(offset[0]), float(offset[1]), 0.0)
        prompt = Prompt("workspace", message, offset, suggested, self.robot.time())
        return prompt, reason

    def _wait(self, prompt: Prompt) -> Reaction:
        assert self._record is not None
        self._record.prompts += 1
        self._rest_spot_arm()
        self._emit("prompt", prompt.message, offset_B=[round(float(v), 4) for v in prompt.offset_B])
        if self._record.prompts > self.config.max_prompts:
            reaction = Reaction.give_up()
            self._emit("reaction", f"prompt limit ({self.config.max_prompts}) reached: giving up")
            return reaction
        reaction = self.operator.on_prompt(self.robot, prompt)
        self.robot.command_base(0.0, 0.0, 0.0)
        self._emit(
            "reaction",
            reaction.kind
            if reaction.kind != "reposition"
            else f"repositioned by ({reaction.dx:.2f} m, {reaction.dy:.2f} m, "
            f"{math.degrees(reaction.dyaw):.0f}°)",
        )
        return reaction

    def _execute(self, plan: HarvestPlan, phase: str) -> None:
        robot = self.robot
        for planned in plan.steps:
            self._check_timeout()
            step = planned.step
            if planned.trajectory is not None and step.arm is not None:
                # The cage closes where it stands (a missed pinch is caught by the pincher).
                self._follow(step.arm, planned.trajectory, step.name, step.target == "cage")
            elif step.end_effector is not None and planned.end_effector_value is not None:
                robot.command_end_effector(
                    step.end_effector, planned.end_effector_value, planned.duration_s
                )
            self._emit("step", f"{phase}: {step.name} done", step=step.name)

    def _plan(
        self, target: FruitTarget, estimate: FruitEstimate, sequence: tuple[Step, ...], phase: str
    ) -> HarvestPlan:
        try:
            plan = self.planner.plan_harvest(self._scene(estimate), target, sequence)
        except SequenceStepError as exc:
            # No path to a goal the arm reaches is a planning failure; no goal, unreachable.
            outcome = Outcome.PLANNING_FAILURE if exc.stage == "path" else Outcome.UNREACHABLE
            raise _AttemptFailedError(outcome, f"{phase}: {exc}") from exc
        self._emit(
            "planned",
            f"{phase}: {len(plan.steps)} steps, {plan.duration_s:.1f} s",
            planning_s=round(plan.planning_time_s, 3),
        )
        return plan

    def _harvest(self) -> None:
        assert self._target is not None and self._record is not None
        estimate = self._target
        self._record.estimate = estimate
        self._hung_W = estimate.center_W.copy()
        c = self.config
        for tries in range(c.pinch_retries + 1):
            plan = self._plan(self._to_M(estimate), estimate, PINCH_PHASE, "pinch phase")
            self._execute(plan, "pinch phase")
            # The LX-16A reports its position: jaws that closed all the way hold nothing.
            closure = float(self.robot.end_effector_position("pincher"))
            if closure <= c.pinch_closure_max:
                break
            message = f"the pincher closed on nothing (closure {closure:.2f})"
            if tries == c.pinch_retries:
                raise _AttemptFailedError(
                    Outcome.DETACH_FAILURE, f"{message}; the stem was never pinched"
                )
            self._emit("pinch_missed", f"{message}: pinching again")
            # Open and back off along the approach (the jaws may touch the stem or the fruit
            # as they start), then aim at where the fruit is now: the first pinch may have
            # swung it.
            back = self._plan(self._to_M(estimate), estimate, _PINCH_BACK_OFF, "pinch back-off")
            self._execute(back, "pinch back-off")
            self.robot.wait(c.settle_s)
            fresh = self._match(list(self.locator.locate(self.robot)), estimate.center_W)
            if fresh is not None:
                estimate = fresh
        # The fruit hangs from the pinch now: find it again and re-plan the right arm. A fruit
        # the wind has swung out of the right arm's reach is looked for again once it may have
        # swung back.
        for tries in range(c.relocate_retries + 1):
            estimates = list(self.locator.locate(self.robot))
            match = self._match(estimates, estimate.center_W)
            if match is None:
                raise _AttemptFailedError(
                    Outcome.TARGET_LOST,
                    f"target lost after the pinch ({len(estimates)} fruit seen)",
                )
            if self.config.relocate == "pinch":
                q_left = self.robot.joint_positions("left_arm")
                pincher_M = arm_chain("left_arm").position(q_left)
                up_M = inverse(self._X_WM())[:3, :3] @ np.array([0.0, 0.0, 1.0])
                target = fruit_below_pinch(pincher_M, up_M, match.length_m, self._sequence_config())
            else:
                target = self._to_M(match)
            moved = float(np.linalg.norm(match.center_W - estimate.center_W))
            self._emit(
                "relocated",
                f"fruit re-located after the pinch ({moved * 1e3:.0f} mm from before)",
                estimate=match.to_dict(),
            )
            self._target = match
            try:
                plan = self._plan(target, match, HARVEST_PHASE, "harvest phase")
                break
            except _AttemptFailedError as exc:
                if exc.outcome is not Outcome.UNREACHABLE or tries == c.relocate_retries:
                    raise
                self._emit(
                    "relocate_unreachable",
                    f"{exc.reason}; looking again in {c.settle_s:.1f} s",
                )
                self.robot.wait(c.settle_s)
        self._execute(plan, "harvest phase")
        self._holding = True

    def _sequence_config(self) -> SequenceConfig:
        """The planner's sequence geometry (for the pinch-based re-location)."""
        return self.planner.sequence_config

    def _verify(self) -> tuple[Outcome, str]:
        c = self.config
        self.robot.wait(c.verify_settle_s)
        closure = float(self.robot.end_effector_position("cage"))
        inside = closure < c.held_closure_max
        estimates = list(self.locator.locate(self.robot))
        cage = self._cage_W()
        near_cage = any(
            float(np.linalg.norm(e.center_W - cage)) < c.held_distance_m for e in estimates
        )
        hung = self._hung_W
        on_tree = hung is not None and any(
            float(np.linalg.norm(e.center_W - hung)) < c.on_tree_distance_m for e in estimates
        )
        evidence = (
            f"cage closure {closure:.2f}"
            + (", fruit seen with the cage" if near_cage else "")
            + (", fruit still where it hung" if on_tree else "")
        )
        self._emit(
            "grasp_check", evidence, closure=round(closure, 4), near_cage=near_cage, on_tree=on_tree
        )
        # The cage's fingers, stopped on something after a fold that an attached fruit would
        # have blocked, outweigh a fruit seen where the target hung: in a cluster that is a
        # neighbour, and retrying with the harvested fruit in the cage would lose it.
        if inside:
            return Outcome.SUCCESS, f"fruit held ({evidence})"
        if on_tree:
            return Outcome.DETACH_FAILURE, f"the fruit did not come off ({evidence})"
        if near_cage:
            return Outcome.SUCCESS, f"fruit held ({evidence}; the cage closed far)"
        self._holding = False
        return Outcome.SLIP, f"the cage is empty and the fruit is gone from its stem ({evidence})"

    def _rest_spot_arm(self) -> None:
        if self._q_rest is None:
            return
        q_now = self.robot.joint_positions("spot_arm")
        if float(np.abs(q_now - self._q_rest).max()) < 0.01:
            return
        if self._view is not None:
            # Back along the view path, which was collision-checked.
            waypoints = [
                q_now,
                *np.asarray(self._view.trajectory.positions)[::-1][1:-1],
                self._q_rest,
            ]
            vel, acc = arm_limits("spot_arm")
            if self._holding:
                f = self.config.carry_speed_fraction
                vel, acc = f * vel, f * acc
            traj = time_parameterize(
                np.stack(waypoints), vel, acc, joint_names=arm_joints("spot_arm")
            )
        else:
            traj = self._straight("spot_arm", self._q_rest)
        follow_with_correction(
            self.robot, "spot_arm", traj, self.config.rate_hz, self.config.correct_steady_state
        )
        self._view = None

    def _reset(self, outcome: Outcome) -> None:
        """Re-initialise the joints (module docstring)."""
        robot = self.robot
        c = self.config
        folded = {
            "left_arm": np.array(dac.LEFT_ARM.folded),
            "right_arm": np.array(dac.RIGHT_ARM.folded),
        }
        if outcome is not Outcome.SUCCESS:
            robot.command_end_effector("pincher", 0.0, c.end_effector_time_s)
            robot.command_end_effector("cage", 0.0, c.end_effector_time_s)
            self._holding = False
            away = any(
                float(np.abs(robot.joint_positions(a) - folded[a]).max()) > 0.02 for a in SMALL_ARMS
            )
            if away:
                self._fold_small_arms()
            robot.command_end_effector("roll", dac.CAGE_FOLDED_ROLL_RAD, c.end_effector_time_s)
        self._rest_spot_arm()
        self._emit("reset", "joints re-initialised: arms folded, Spot arm at rest")

    def _fold_small_arms(self) -> None:
        target = self._target
        fruit = self._to_M(target) if target is not None else FruitTarget.hanging(_IDEAL_M, 0.1)
        try:
            plan = self.planner.plan_harvest(self._scene(target), fruit, _RESET_FOLD)
            for planned in plan.steps:
                if planned.trajectory is not None and planned.step.arm is not None:
                    follow_with_correction(
                        self.robot,
                        planned.step.arm,
                        planned.trajectory,
                        self.config.rate_hz,
                        sag=self._sag,
                    )
            return
        except LocoHarvError as exc:
            self._emit(
                "reset_fallback", f"no checked fold path ({exc}); folding with straight joint moves"
            )
        for arm, q in (("left_arm", dac.LEFT_ARM.folded), ("right_arm", dac.RIGHT_ARM.folded)):
            follow_with_correction(
                self.robot, arm, self._straight(arm, q), self.config.rate_hz, sag=self._sag
            )

    def _release(self) -> None:
        """Drop the held fruit into the bin before the next target."""
        self.robot.command_end_effector("cage", 0.0, self.config.end_effector_time_s)
        self._holding = False
        self._emit("release", "fruit released into the bin")

    # --------------------------------------------------------------------- run
    def run(self, hint: TargetHint | None = None) -> MissionResult:
        """Run the mission: approach, survey, and harvest the targets in turn.

        Args:
            hint: where the operator should drive to (None: the robot is already there).

        Returns:
            Every attempt, the outcome per target, and the log.
        """
        c = self.config
        result = MissionResult(log=self.log)
        self.state = MissionState.APPROACH
        self._emit("start", "mission started")
        self._approach(hint)
        self._goto(MissionState.SURVEY)
        targets = self._survey()
        result.targets = list(targets)
        if not targets:
            result.outcomes.append(Outcome.PERCEPTION_FAILURE)
            self._goto(MissionState.DONE, "nothing to harvest")
            return result
        for index, initial in enumerate(targets):
            if index > 0:
                self._goto(MissionState.NEXT, f"target {index + 1} of {len(targets)}")
                if self._holding and c.release_between_fruits:
                    self._release()
            self._target = initial
            outcome = Outcome.ABORTED
            for attempt in range(1, c.attempts_per_fruit + 1):
                record = AttemptRecord(index, attempt, start_time=self.robot.time())
                self._record = record
                result.attempts.append(record)
                entry = (
                    f"target {index + 1}, attempt {attempt} of {c.attempts_per_fruit}"
                    if attempt == 1
                    else f"retry: attempt {attempt} of {c.attempts_per_fruit}"
                )
                outcome = self._attempt(record, entry)
                record.end_time = self.robot.time()
                # A slipped fruit is gone from its stem: nothing is left to try again.
                if outcome in _FINAL:
                    break
            result.outcomes.append(outcome)
            self._record = None
        self._goto(MissionState.DONE, f"{result.harvested} of {len(targets)} target(s) harvested")
        return result

    def _attempt(self, record: AttemptRecord, entry: str) -> Outcome:
        """One attempt from the view to the reset; returns its outcome."""
        c = self.config
        self._goto(MissionState.NBV, entry)
        replans = 0
        outcome: Outcome
        reason: str
        try:
            while True:
                self._check_timeout()
                prompt = self._nbv()
                if prompt is None:
                    self._goto(MissionState.PERCEIVE)
                    self._perceive()
                    self._goto(MissionState.WORKSPACE_CHECK)
                    outside = self._workspace_check()
                    if outside is None:
                        break
                    prompt, reason = outside
                    if replans < c.nbv_replans:
                        replans += 1
                        self._goto(MissionState.NBV, f"target {reason}: re-planning the view")
                        continue
                self._goto(MissionState.WAIT, prompt.message)
                reaction = self._wait(prompt)
                if reaction.kind == "give_up":
                    raise _AttemptFailedError(
                        Outcome.OUT_OF_WORKSPACE, f"operator gave up: {prompt.message}"
                    )
                replans = 0
                self._goto(MissionState.NBV, f"re-run after the operator's {reaction.kind}")
            self._goto(MissionState.HARVEST)
            self._harvest()
            self._goto(MissionState.VERIFY)
            outcome, reason = self._verify()
            if outcome is Outcome.SUCCESS:
                record.held_time = self.robot.time()
        except _AttemptFailedError as end:
            outcome, reason = end.outcome, end.reason
            self._emit("abort", f"{outcome.value}: {reason}")
        except LocoHarvError as exc:
            outcome, reason = Outcome.ABORTED, f"unexpected error: {exc}"
            logger.exception("mission: unexpected error")
            self._emit("abort", f"{outcome.value}: {reason}")
        record.outcome, record.reason = outcome, reason
        self._emit("outcome", f"{outcome.value}: {reason}", outcome=outcome.value)
        self.robot.stop()
        self._goto(MissionState.RESET)
        self._reset(outcome)
        return outcome
