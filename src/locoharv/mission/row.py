"""A whole tree, then the row: the mission run stance after stance (``harvest --fruits all``).

At each *stance* the operator looks, chooses a fruit and walks to its stand-off, and the
mission (:class:`~locoharv.mission.state_machine.Mission`) harvests every target its survey
lists from there (``MissionConfig.max_fruits`` of them, in ``MissionConfig.order``, the fruit
the operator chose first), the cage releasing each fruit into the bin before the next
(``release_between_fruits``). Then the next stance: the operator backs off to
:attr:`RowConfig.row_standoff_m` from the tree it stood at and looks again, as at the start
(the look point that far ahead, panned to the sides where the next trees stand,
``look_yaws_deg``, and a second look closer when the first shows nothing), and goes for the
nearest fruit it has not tried: the same tree's while it has some, then the next tree's. The
run ends when a look shows no fruit left to try, or after :attr:`RowConfig.max_stances`
stances.

The look is not made from the stand-off itself: there the camera, aimed 0.5 m from a point
of the canopy (``mission.aim``), reaches into the leaves, and in the first traced orchard
run the sensed map then held the Spot arm "in collision" at its look pose, which no planned
move leaves (every later look, survey and rest was refused).

What the robot remembers of the fruit it tried is their estimates (:class:`TriedFruit`): the
locator and the operator's choice both leave out an estimate within
:attr:`RowConfig.tried_radius_m` of one (a fruit harvested is gone; one that failed is not
tried again), and the operator leaves out fruit below the body (fallen to the ground). Nothing
here reads the world but through the robot, the locator and the operator.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from locoharv.errors import PathPlanningError
from locoharv.mission.config import MissionConfig
from locoharv.mission.execution import follow_with_correction
from locoharv.mission.locator import FruitEstimate, FruitLocator
from locoharv.mission.operator import Operator, Prompt, Reaction, TargetHint
from locoharv.mission.outcomes import Outcome
from locoharv.mission.state_machine import Mission
from locoharv.mission.states import HarvestPlanner, MissionResult
from locoharv.mission.world import WorldModel
from locoharv.robot.interface import Robot

__all__ = [
    "LOOKS",
    "ExcludingLocator",
    "RowConfig",
    "RowOperator",
    "RowResult",
    "TriedFruit",
    "harvest_row",
    "stance_config",
]

logger = logging.getLogger(__name__)

# The looks a stance starts with (module docstring): from the start (the mission's own
# ``look_at_B_m``), or along the row from the pose backed off from the last tree.
LOOKS = ("start", "row")


@dataclass(frozen=True)
class RowConfig:
    """How the row is walked (module docstring).

    Attributes:
        max_stances: stances (the operator's looks, each followed by the mission) per run, at
            most [-]; the bound on a run's length.
        max_fruits: targets the mission harvests from one stance, at most [-]
            (``MissionConfig.max_fruits``).
        tried_radius_m: an estimate this close to a fruit tried before is that fruit [m]:
            under the orchard's 0.18 m least spacing of fruit anchors, above the camera
            estimate's few centimetres and the wind's swing.
        min_above_body_m: the operator leaves out estimates lower than this above the body
            [m]: fruit hang 0.5-1 m above it (docs/mission.md), a released or fallen one lies
            on the ground below it.
        stance_reach_m: the survey's targets after the operator's choice lie at most this far
            from the base [m] (``MissionConfig.stance_reach_m``, which gives the reason).
        row_standoff_m: how far from the tree it stood at the operator backs off to look
            again [m]: the start's 3 m, from where the pan's 40° reaches the next trees.
    """

    max_stances: int = 12
    max_fruits: int = 6
    tried_radius_m: float = 0.1
    min_above_body_m: float = 0.0
    row_standoff_m: float = 3.0
    stance_reach_m: float | None = 1.4

    def __post_init__(self) -> None:
        for name in ("max_stances", "max_fruits"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("tried_radius_m", "row_standoff_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.stance_reach_m is not None and not self.stance_reach_m > 0:
            raise ValueError(f"stance_reach_m must be > 0 or None, got {self.stance_reach_m}")


@dataclass
class TriedFruit:
    """The fruit the run went for, as the robot estimated them (W, [m])."""

    radius_m: float
    positions_W: list[NDArray[np.float64]] = field(default_factory=list)

    def add(self, position_W: Any) -> None:
        """Remember a fruit at ``position_W`` (3,) [m]."""
        self.positions_W.append(np.asarray(position_W, dtype=float).reshape(3).copy())

    def tried(self, estimate: FruitEstimate) -> bool:
        """Whether ``estimate`` is within ``radius_m`` of a fruit tried before."""
        c = np.asarray(estimate.center_W, dtype=float)
        return any(float(np.linalg.norm(c - p)) < self.radius_m for p in self.positions_W)

    def add_result(self, result: MissionResult) -> None:
        """Remember every target of ``result`` the mission made an attempt at (the estimate
        its last attempt planned from, else its survey estimate)."""
        last: dict[int, FruitEstimate] = {}
        for record in result.attempts:
            if record.target < len(result.targets):
                last[record.target] = record.estimate or result.targets[record.target]
        for estimate in last.values():
            self.add(estimate.center_W)


class ExcludingLocator:
    """A locator that leaves out the fruit already tried (:class:`TriedFruit`)."""

    def __init__(self, locator: FruitLocator, tried: TriedFruit) -> None:
        self.locator = locator
        self.tried = tried

    def locate(self, robot: Robot) -> list[FruitEstimate]:
        """The wrapped locator's estimates, less those of fruit tried before."""
        return [e for e in self.locator.locate(robot) if not self.tried.tried(e)]


@dataclass
class RowOperator:
    """The operator along a row: ``base`` chooses among the fruit it has not tried that hang
    above the body, and drives and answers prompts as ``base`` does.

    Attributes:
        base: the operator (scripted or a person).
        tried: the fruit tried so far.
        min_above_body_m: estimates lower than this above the body are left out [m].
        chosen: the last fruit chosen (None: none since :meth:`new_stance`).
    """

    base: Operator
    tried: TriedFruit
    min_above_body_m: float = 0.0
    chosen: TargetHint | None = None

    def new_stance(self) -> None:
        """A new stance: forget the last choice; a scripted operator's repositionings count
        again from zero (its ``max_repositions`` is per fruit, not per row)."""
        self.chosen = None
        if hasattr(self.base, "repositions"):
            self.base.repositions = 0

    def candidates(self, robot: Robot, estimates: Sequence[FruitEstimate]) -> list[FruitEstimate]:
        """``estimates`` less the fruit tried and those below the body."""
        z_body = float(np.asarray(robot.body_pose(), dtype=float)[2, 3])
        return [
            e
            for e in estimates
            if not self.tried.tried(e) and float(e.center_W[2]) - z_body >= self.min_above_body_m
        ]

    def choose(
        self, robot: Robot, estimates: Sequence[FruitEstimate], standoff_m: float
    ) -> TargetHint | None:
        """``base``'s choice among :meth:`candidates`."""
        self.chosen = self.base.choose(robot, self.candidates(robot, estimates), standoff_m)
        return self.chosen

    def drive_to_standoff(self, robot: Robot, target_hint: TargetHint | None) -> None:
        """As ``base``."""
        self.base.drive_to_standoff(robot, target_hint)

    def on_prompt(self, robot: Robot, prompt: Prompt) -> Reaction:
        """As ``base``."""
        return self.base.on_prompt(robot, prompt)


@dataclass
class RowResult:
    """What a row run did.

    Attributes:
        stances: each stance's mission result, in order (its log is that stance's).
        looks: the look each stance started with (:data:`LOOKS`).
        log: the row's own entries (``row_walk``, ``release``, ``row_done``), robot time.
    """

    stances: list[MissionResult] = field(default_factory=list)
    looks: list[str] = field(default_factory=list)
    log: list[dict[str, Any]] = field(default_factory=list)

    @property
    def harvested(self) -> int:
        """Targets the missions concluded harvested (the robot's view, not the scorer's)."""
        return sum(r.harvested for r in self.stances)


def stance_config(config: MissionConfig, look: str, row: RowConfig) -> MissionConfig:
    """The mission's settings for a stance that starts with ``look`` (:data:`LOOKS`):
    ``config`` with ``row.max_fruits`` targets within ``row.stance_reach_m``; along the row,
    the look point ``row.row_standoff_m`` ahead at ``config``'s height."""
    if look not in LOOKS:
        raise ValueError(f"unknown look {look!r}; available: {', '.join(LOOKS)}")
    config = replace(config, max_fruits=row.max_fruits, stance_reach_m=row.stance_reach_m)
    if look == "start" or config.look_at_B_m is None:
        return config
    return replace(config, look_at_B_m=(row.row_standoff_m, 0.0, config.look_at_B_m[2]))


def stow(
    robot: Robot,
    planner: HarvestPlanner,
    world: WorldModel,
    q_rest: NDArray[np.float64],
    config: MissionConfig,
) -> str:
    """The Spot arm back to ``q_rest`` [rad] before the operator walks on, planned and
    collision-checked; a mission that ends at its survey (nothing visible) leaves it at the
    survey pose, reaching into the canopy, and a walk with it there pulled a fruit off in the
    first measured row. Returns ``at_rest``, ``stowed`` or ``stow_blocked`` (no free path:
    the walk goes on, the arm where it is)."""
    q_now = robot.joint_positions("spot_arm")
    if float(np.abs(np.asarray(q_now, dtype=float) - q_rest).max()) < 0.01:
        return "at_rest"
    try:
        trajectory = planner.plan_motion(world.planning_scene(None), "spot_arm", q_rest)
    except PathPlanningError:
        return "stow_blocked"
    follow_with_correction(
        robot, "spot_arm", trajectory, config.rate_hz, config.correct_steady_state
    )
    return "stowed"


def _entry(robot: Robot, event: str, message: str, **data: Any) -> dict[str, Any]:
    entry = {"time": round(float(robot.time()), 4), "state": "row", "event": event}
    return {**entry, "message": message, **data}


def harvest_row(
    robot: Robot,
    planner: HarvestPlanner,
    locator: FruitLocator,
    operator: Operator,
    world: WorldModel,
    config: MissionConfig,
    row: RowConfig | None = None,
    *,
    on_mission: Callable[[Mission], None] | None = None,
    on_stance: Callable[[int, MissionResult], None] | None = None,
) -> RowResult:
    """Harvest the tree, then the row (module docstring).

    Args:
        robot, planner, locator, operator, world: as :class:`Mission` takes them.
        config: the mission's settings (its ``look_at_B_m`` is the look from the start).
        row: how the row is walked.
        on_mission: called with each stance's mission before it runs (a recorder following
            its state).
        on_stance: called with the stance's index and its mission's result when it is done,
            before the held fruit is released (a scorer checking the cage).

    Returns:
        Each stance's result and the row's log.
    """
    row = row or RowConfig()
    tried = TriedFruit(row.tried_radius_m)
    seeing = ExcludingLocator(locator, tried)
    person = RowOperator(operator, tried, row.min_above_body_m)
    out = RowResult()
    look = "start"
    q_rest = np.asarray(robot.joint_positions("spot_arm"), dtype=float).copy()
    for stance in range(row.max_stances):
        person.new_stance()
        cfg = stance_config(config, look, row)
        mission = Mission(robot, planner, seeing, person, cfg, world)
        if on_mission is not None:
            on_mission(mission)
        result = mission.run(None)
        out.stances.append(result)
        out.looks.append(look)
        if on_stance is not None:
            on_stance(stance, result)
        tried.add_result(result)
        if person.chosen is not None:
            tried.add(person.chosen.position_W)
        if result.outcomes and result.outcomes[-1] is Outcome.SUCCESS:
            out.log.append(_entry(robot, "release", "fruit released into the bin"))
            robot.command_end_effector("cage", 0.0, cfg.end_effector_time_s)
        if config.look_at_B_m is None:  # the robot was placed at its fruit: one stance
            break
        if person.chosen is None:
            out.log.append(_entry(robot, "row_done", f"no fruit left to try after the {look} look"))
            break
        # Back off from the tree, the Spot arm at rest, and look again.
        out.log.append(_entry(robot, "stow", "the Spot arm to its rest pose before the walk"))
        stowed = stow(robot, planner, world, q_rest, cfg)
        out.log.append(_entry(robot, stowed, f"Spot arm: {stowed.replace('_', ' ')}"))
        X_WB = np.asarray(robot.body_pose(), dtype=float)
        tree_W = X_WB[:3, :3] @ np.array([config.standoff_fruit_B_m[0], 0.0, 0.0]) + X_WB[:3, 3]
        out.log.append(_entry(robot, "row_walk", f"backing off to {row.row_standoff_m:.1f} m"))
        operator.drive_to_standoff(robot, TargetHint(tree_W, row.row_standoff_m, "the tree"))
        robot.command_base(0.0, 0.0, 0.0)
        out.log.append(_entry(robot, "row_walked", "looking along the row"))
        look = "row"
    else:
        out.log.append(_entry(robot, "row_done", f"stance limit ({row.max_stances}) reached"))
    logger.info("row: %d stance(s), %d harvested (mission's view)", len(out.stances), out.harvested)
    return out
