"""A trial that harvests a whole tree, then the row (``harvest --fruits all``), scored fruit
by fruit by the twin's truth.

The robot's side is :func:`locoharv.mission.row.harvest_row`: stance after stance, the
operator looks, chooses a fruit it has not tried and walks to it, and the mission harvests
every target its survey lists from there. The scorer's side, here, watches the twin (a
simulator observer, every :data:`WATCH_PERIOD_S`):

- at every stance (the mission entering SURVEY) it records which fruit were **reachable**: a
  fruit is reachable from a stance when Problem (1), the NBV
  (:func:`~locoharv.planning.nbv.build_nbv`, :func:`~locoharv.planning.nbv.solve_nbv`), solves
  for its true centre and axis from the robot's true body pose there, collisions ignored: the
  Spot arm can put the fruit at the dual arm's ideal pose (``IDEAL_FRUIT_IN_MOUNT_M``). A fruit
  is reachable in the trial when it is reachable from a stance the robot stood at, or when it
  was harvested; pick efficiency's ``reachable`` denominator is their number;
- at the end of each target (the mission entering NEXT, before the cage opens over the bin,
  and at the end of the stance) it checks which fruit are inside the cage's volume
  (:func:`~locoharv.experiments.trial.cage_check`).

Each fruit the arms went for (matched as :func:`~locoharv.experiments.trial.run_trial` matches
its one) is then judged by the strict rules (:func:`~locoharv.experiments.scoring.strict_outcome`)
over the welds broken during its own attempts
(:func:`~locoharv.experiments.scoring.row_fruit_events`): a fruit harvested earlier in the
trial is not collateral damage of a later harvest, a neighbour torn off is
(:func:`~locoharv.experiments.scoring.row_collateral`). The trial's ``outcome`` is its first
fruit's (the operator's first choice, as in a single-fruit trial); ``harvested`` counts the
fruit the strict rules call harvested.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from locoharv.errors import LocoHarvError
from locoharv.experiments.cycle_bound import last_attempt_cycle_fields
from locoharv.experiments.productivity import time_split
from locoharv.experiments.scoring import (
    collateral_counts,
    lenient_outcome,
    row_collateral,
    row_fruit_events,
    strict_outcome,
)
from locoharv.experiments.trial import (
    TrialConfig,
    TrialResult,
    cage_check,
    detach_events,
    set_up,
)
from locoharv.mission.outcomes import Outcome
from locoharv.mission.row import harvest_row
from locoharv.mission.state_machine import Mission
from locoharv.mission.states import AttemptRecord, MissionResult, MissionState
from locoharv.planning.nbv import NbvConfig, build_nbv, solve_nbv
from locoharv.planning.sequence import HARVEST_PHASE
from locoharv.robot.spec import LOCOHARV3
from locoharv.sim.fruit import fruit_center_and_axis
from locoharv.sim.simulator import Simulator
from locoharv.station.station import Station
from locoharv.station.twin import FruitAssociator

__all__ = ["WATCH_PERIOD_S", "FruitScore", "reachable_fruit", "run_row_trial"]

logger = logging.getLogger(__name__)

# How often the scorer looks at the mission's state [s]: the cage opens over 0.8 s
# (``MissionConfig.end_effector_time_s``), so the check at NEXT sees it still closed.
WATCH_PERIOD_S = 0.01
_TWIST_STEPS = frozenset(s.name for s in HARVEST_PHASE if s.end_effector == "roll")


def reachable_fruit(sim: Simulator, nbv: NbvConfig, skip: set[int]) -> set[int]:
    """The fruit (indices, less ``skip``) reachable from where the robot stands now (module
    docstring): Problem (1) solves for the fruit's true centre and axis from the true body
    pose and the Spot arm's joints, collisions ignored."""
    X_WB = sim.body_pose("body")
    R, p = X_WB[:3, :3], X_WB[:3, 3]
    q_spot = sim.joint_positions("spot_arm")
    out: set[int] = set()
    for handle in sim.world.fruits:
        if handle.index in skip:
            continue
        centre, axis = fruit_center_and_axis(sim.data, handle)
        try:
            problem = build_nbv(R.T @ (centre - p), X_WB, q_spot, nbv, R.T @ axis, spec=LOCOHARV3)
            solve_nbv(problem)
        except (LocoHarvError, ValueError):
            continue
        out.add(handle.index)
    return out


@dataclass
class _Watch:
    """The scorer's observer (module docstring): reachability at each stance, the cage's
    content at the end of each target."""

    sim: Simulator
    nbv: NbvConfig
    mission: Mission | None = None
    last_state: str = ""
    associate: FruitAssociator | None = None
    reachable: set[int] = field(default_factory=set)
    cages: list[tuple[float, dict[int, dict[str, Any]]]] = field(default_factory=list)
    fruit_of: dict[tuple[int, int], int | None] = field(default_factory=dict)

    def tick(self) -> None:
        if self.mission is None:
            return
        state = self.mission.state.value
        if state == self.last_state:
            return
        self.last_state = state
        if state == MissionState.SURVEY.value:
            self.reachable |= reachable_fruit(self.sim, self.nbv, self.reachable)
        elif state == MissionState.NEXT.value:
            self.cage()

    def cage(self) -> None:
        """Every fruit against the cage now."""
        sim = self.sim
        self.cages.append((sim.time, {h.index: cage_check(sim, h) for h in sim.world.fruits}))

    def stance_done(self, stance: int, result: MissionResult) -> None:
        """At the end of a stance, before the cage opens and the robot walks on: the cage's
        content, and the fruit each target's attempts went for (matched now, while the
        robot's odometry has drifted no further than when it estimated them)."""
        self.cage()
        assert self.associate is not None
        targets = {record.target for record in result.attempts}
        for target in targets:
            records = [r for r in result.attempts if r.target == target]
            self.fruit_of[(stance, target)] = _fruit_of(self.associate, result, records)

    def cage_after(self, time_s: float, fruit: int) -> dict[str, Any]:
        """``fruit`` against the cage at the first check at or after ``time_s`` [s]."""
        for t, checks in self.cages:
            if t >= time_s - 1e-6:
                return checks[fruit]
        return {}


@dataclass
class FruitScore:
    """One fruit the arms went for, by the twin's truth.

    Attributes:
        fruit: its index in the world.
        stance: the stance its (last) attempts were made from.
        records: its attempts, in order.
        cage: where it ended against the cage at the end of its last attempt (``cage_check``).
        twisted: its last attempt reached the twist.
    """

    fruit: int | None
    stance: int
    records: list[AttemptRecord]
    cage: dict[str, Any]
    twisted: bool

    @property
    def windows(self) -> list[tuple[float, float]]:
        """Its attempts' (start, end) in robot time [s]."""
        return [(r.start_time, r.end_time) for r in self.records]


def _twisted(log: list[dict[str, Any]], record: AttemptRecord) -> bool:
    return any(
        e["event"] == "step" and e.get("step") in _TWIST_STEPS
        and record.start_time <= e["time"] <= record.end_time
        for e in log
    )  # fmt: skip


def _fruit_of(
    associate: FruitAssociator, result: MissionResult, records: list[AttemptRecord]
) -> int | None:
    """The fruit the arms went for (as ``run_trial`` matches it)."""
    record = records[-1]
    if record.estimate is not None:
        matched = associate.matched(record.estimate.center_W)
        if matched is not None:
            return matched
        nearest = associate.nearest(record.estimate.center_W, time=record.estimate.time)
        return None if nearest is None else nearest.index
    target = result.targets[record.target]
    nearest = associate.nearest(target.center_W, time=target.time)
    return None if nearest is None else nearest.index


def _scores(stances: list[MissionResult], watch: _Watch) -> list[FruitScore]:
    """Each fruit the arms went for, merged over the stances (a fruit tried again later keeps
    its last attempts' fate and all its windows)."""
    by_fruit: dict[int | None, FruitScore] = {}
    order: list[FruitScore] = []
    for stance, result in enumerate(stances):
        groups: dict[int, list[AttemptRecord]] = {}
        for record in result.attempts:
            groups.setdefault(record.target, []).append(record)
        for target, records in groups.items():
            fruit = watch.fruit_of.get((stance, target))
            last = records[-1]
            cage = watch.cage_after(last.end_time, fruit) if fruit is not None else {}
            twisted = _twisted(result.log, last)
            known = by_fruit.get(fruit) if fruit is not None else None
            if known is None:
                score = FruitScore(fruit, stance, list(records), cage, twisted)
                by_fruit[fruit] = score
                order.append(score)
            else:
                known.stance, known.cage, known.twisted = stance, cage, twisted
                known.records += records
    return order


def run_row_trial(
    config: TrialConfig,
    seed: int,
    trial: int,
    *,
    observe: Callable[[Station, Simulator], None] | None = None,
    on_sample: Callable[[Mapping[str, Any]], None] | None = None,
) -> TrialResult:
    """Run one ``fruits="all"`` trial (module docstring); arguments as
    :func:`~locoharv.experiments.trial.run_trial`'s."""
    t = set_up(config, seed, trial)
    sim, robot, recorder, station = t.sim, t.robot, t.recorder, t.station
    if observe is not None:
        observe(station, sim)
    watch = _Watch(sim, config.planner.nbv, associate=t.backend.associate)
    sim.add_observer(watch.tick, WATCH_PERIOD_S)

    def follow(mission: Mission) -> None:
        watch.mission, watch.last_state = mission, ""
        recorder.state_of = lambda: mission.state.value
        recorder.log_of = lambda: mission.log

    recorder.on_sample = on_sample
    row = harvest_row(
        station.robot, station.planner, station.locator, station.operator, station.world,
        station.mission.config, config.row,
        on_mission=follow, on_stance=watch.stance_done,
    )  # fmt: skip
    if observe is not None:
        observe(station, sim)
    robot.close()
    recorder.close()

    scores = _scores(row.stances, watch)
    windows: dict[int, list[tuple[float, float]]] = {}
    for s in scores:
        if s.fruit is not None:
            windows.setdefault(s.fruit, []).extend(s.windows)
    fruit_rows: list[dict[str, Any]] = []
    outcomes: list[Outcome] = []
    lenients: list[Outcome] = []
    harvested: set[int] = set()
    for s in scores:
        last = s.records[-1]
        mission_outcome = last.outcome or Outcome.ABORTED
        mine = row_fruit_events(sim.events, s.fruit, windows) if s.fruit is not None else []
        in_volume, within = bool(s.cage.get("in_volume")), bool(s.cage.get("within_distance"))
        outcome = strict_outcome(mission_outcome, mine, s.fruit, in_volume, s.twisted)
        own = [e for e in mine if e.fruit == s.fruit]
        lenient = lenient_outcome(mission_outcome, own, s.fruit, within, s.twisted)
        if outcome is Outcome.SUCCESS and s.fruit is not None:
            harvested.add(s.fruit)
        outcomes.append(outcome)
        lenients.append(lenient)
        fruit_rows.append(
            {
                "fruit": s.fruit,
                "stance": s.stance,
                "outcome": outcome.value,
                "outcome_lenient": lenient.value,
                "mission_outcome": mission_outcome.value,
                "attempts": len(s.records),
                "cycle_time_s": last.cycle_time_s if outcome is Outcome.SUCCESS else None,
                "start_time": s.records[0].start_time,
                "end_time": last.end_time,
                "in_cage": in_volume,
                "collateral": collateral_counts(mine, s.fruit),
            }
        )
    all_results = row.stances
    log_entries = [e for r in all_results for e in r.log] + row.log
    log = station.log + sorted(log_entries, key=lambda e: float(e["time"]))
    first = scores[0] if scores else None
    first_stance = all_results[first.stance] if first is not None else all_results[0]
    fallback = all_results[0].outcomes[0] if all_results[0].outcomes else Outcome.ABORTED
    mission_outcome = (first.records[-1].outcome or Outcome.ABORTED) if first else fallback
    outcome = outcomes[0] if outcomes else mission_outcome
    lenient = lenients[0] if lenients else mission_outcome
    record = first.records[-1] if first is not None else None
    cycle = record.cycle_time_s if (record is not None and outcome is Outcome.SUCCESS) else None
    timing = last_attempt_cycle_fields(first_stance.log, record, cycle)
    reachable = watch.reachable | harvested
    collateral = row_collateral(sim.events, windows)
    log.append(
        {
            "time": round(sim.time, 4),
            "state": MissionState.DONE.value,
            "event": "truth",
            "message": f"{len(harvested)} of {len(sim.world.fruits)} fruit harvested "
            f"({len(reachable)} reachable, {len(scores)} tried, {len(row.stances)} stance(s)); "
            f"first fruit {outcome.value}; collateral {collateral}",
        }
    )
    events = detach_events(sim)
    wall = time.perf_counter() - t.wall0
    logger.info(
        "row trial %d (seed %d): %d of %d fruit harvested, %.1f s simulated in %.1f s",
        trial, seed, len(harvested), len(sim.world.fruits), sim.time, wall,
    )  # fmt: skip
    attempts = [a for r in all_results for a in r.attempts]
    return TrialResult(
        trial=trial,
        seed=seed,
        world_seed=t.world_seed,
        scene=config.scene,
        perception=config.perception,
        method=config.method,
        outcome=outcome,
        mission_outcome=mission_outcome,
        success=outcome is Outcome.SUCCESS,
        attempts=len(attempts),
        cycle_time_s=cycle,
        sim_time_s=sim.time,
        wall_time_s=wall,
        log=log,
        recording=recorder.recording(),
        target_fruit=first.fruit if first is not None else None,
        events=events,
        prompts=sum(a.prompts for a in attempts),
        outcome_lenient=lenient,
        success_lenient=lenient is Outcome.SUCCESS,
        collateral=collateral,
        cage=first.cage if first is not None else {},
        detector=t.detector,
        peak_torsion_nm=(
            sim.detachment.peak_loads(first.fruit)[0]
            if first is not None and first.fruit is not None
            else None
        ),
        timing=timing["timing"],
        cycle_bound_s=timing["cycle_bound_s"],
        cycle_over_bound=timing["cycle_over_bound"],
        cpu_time_s=time.process_time() - t.cpu0,
        time_split_s=time_split(log, sim.time),
        row={
            "fruit_outcomes": fruit_rows,
            "harvested": len(harvested),
            "reachable": len(reachable),
            "fruit_total": len(sim.world.fruits),
            "stances": len(row.stances),
            "looks": row.looks,
            "order": station.mission.config.order,
        },
    )
