"""A trial's outcome by the twin's truth: the strict scorer, and the lenient one it replaced.

The strict scorer (issue 17, part 5; ``docs/experiments.md``, "Scoring") calls a trial a
success only when the target came off by torsion (:class:`~locoharv.sim.fruit.DetachMode`), its
centre lies inside the cage's volume after the fold (:func:`cage_contains`), and no other fruit
came off or lost its peduncle. The lenient scorer (:func:`lenient_outcome`, the scoring before
issue 17) looks at the target alone, takes any detachment, and calls the fruit in the cage when
its centre is within :data:`IN_CAGE_DISTANCE_M` of the cage's tool point; a run records both,
so its figures can be read under either.

What the twin can damage: fruit (the abscission weld) and peduncles (the branch weld,
:class:`~locoharv.sim.detachment.DetachmentMonitor`). The fruiting shoot is a sprung point mass
that cannot break and has no limit to be pushed past, and the branches are rigid, so neither
counts: shoot damage is not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Protocol, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from locoharv.mission.outcomes import Outcome
from locoharv.robot import dual_arm_constants as dac
from locoharv.sim.fruit import DetachMode, FruitState

__all__ = [
    "DETACH_MODES",
    "IN_CAGE_DISTANCE_M",
    "SEQUENCE_RAN",
    "cage_contains",
    "collateral_counts",
    "collateral_totals",
    "detach_mode_counts",
    "lenient_outcome",
    "row_collateral",
    "row_fruit_events",
    "strict_outcome",
]

# The lenient test: the fruit's centre this close to the cage's tool point is "in the cage":
# the ring's radius plus the fingers' length (125 mm, a sphere much larger than the cage) [m].
IN_CAGE_DISTANCE_M = dac.CAGE_RING_RADIUS_M + dac.CAGE_FINGER_LENGTH_M
# Mission outcomes that mean the whole sequence ran (arms folded) and the grasp was checked.
SEQUENCE_RAN = (Outcome.SUCCESS, Outcome.SLIP, Outcome.DETACH_FAILURE)
DETACH_MODES = tuple(m.value for m in DetachMode)


class _Event(Protocol):
    """What the scorers read of a :class:`~locoharv.sim.fruit.DetachEvent`."""

    @property
    def fruit(self) -> int: ...
    @property
    def kind(self) -> FruitState: ...
    @property
    def mode(self) -> DetachMode: ...


_Events: TypeAlias = Sequence[_Event]


def cage_contains(
    p_R: ArrayLike,
    finger_rad: float,
    ring_radius_m: float = dac.CAGE_RING_RADIUS_M,
    finger_length_m: float = dac.CAGE_FINGER_LENGTH_M,
) -> bool:
    """Whether the point ``p_R`` lies inside the cage's volume.

    Frame R is the cage's ring (body ``right_ring``): origin at the ring's centre, z along the
    roll axis towards the fingertips. The three fingers stand on the ring at radius r and,
    turned inwards by the finger angle θ (the joints ``right_finger0..2``; > 0 closes), their
    axes sweep the surface of revolution ρ_f(z) = r − z·tan θ up to the tips at z = L·cos θ.
    The volume is what lies above the ring's plane, below the tips and inside that surface:

        0 ≤ z ≤ L cos θ  and  √(x² + y²) ≤ r − z tan θ

    with r = 55 mm and L = 70 mm (``dual_arm_constants``). The ring is open below (it is wider
    than the fruit), so a fruit whose centre sank through its plane is falling out.

    Args:
        p_R: the point in R [m], ``(3,)``; the fruit's centre for the strict scorer.
        finger_rad: the fingers' angle θ [rad] (the mean of the three joints).
        ring_radius_m: r [m].
        finger_length_m: L [m].
    """
    x, y, z = (float(v) for v in np.asarray(p_R, dtype=float).reshape(3))
    top = finger_length_m * math.cos(finger_rad)
    if not 0.0 <= z <= top:
        return False
    return math.hypot(x, y) <= ring_radius_m - z * math.tan(finger_rad)


def _target_events(events: Iterable[_Event], fruit: int | None) -> list[_Event]:
    return [e for e in events if fruit is not None and e.fruit == fruit]


def collateral_counts(events: Iterable[Any], fruit: int | None) -> dict[str, int]:
    """Other fruit than the target that came off (``fruit_detached``) or lost their peduncle
    (``peduncles_broken``). ``events``: :class:`~locoharv.sim.fruit.DetachEvent` or their dict
    form (``fruit``, ``kind``); with no target (None), every event counts."""
    counts = {"fruit_detached": 0, "peduncles_broken": 0}
    for e in events:
        index, kind = (e["fruit"], e["kind"]) if isinstance(e, Mapping) else (e.fruit, e.kind)
        if fruit is not None and int(index) == fruit:
            continue
        if FruitState(kind) is FruitState.DETACHED:
            counts["fruit_detached"] += 1
        else:
            counts["peduncles_broken"] += 1
    return counts


def strict_outcome(
    mission: Outcome,
    events: _Events,
    fruit: int | None,
    in_cage: bool,
    twisted: bool = False,
) -> Outcome:
    """The outcome by the strict rules, the first that applies:

    1. the target's peduncle tore off the branch: ``peduncle_damage``;
    2. the target came off its stem by a pull or a bend, not the twist: ``pulled_off``;
    3. another fruit came off or lost its peduncle: ``collateral_damage``;
    4. the target twisted off, its centre not inside the cage's volume after the sequence
       (:func:`cage_contains`), whatever the last attempt's own code: ``slip``;
    5. the sequence ran (the mission's code is one of :data:`SEQUENCE_RAN`): ``success`` if
       the target twisted off (and is in the cage, by 4), else ``detach_failure``;
    6. the target still on its stem after the last attempt's twist (``twisted``), whatever
       stopped the sequence later: ``detach_failure``;
    7. otherwise the mission's own code (an abort before the twist).

    Args:
        mission: the last attempt's code as the mission saw it.
        events: every weld that broke in the trial (:class:`~locoharv.sim.fruit.DetachEvent`).
        fruit: the target's index (None: no target was chosen).
        in_cage: the target's centre is inside the cage's volume at the end.
        twisted: the last attempt's sequence reached the twist.
    """
    mine = _target_events(events, fruit)
    if any(e.kind is FruitState.PEDUNCLE_BROKEN for e in mine):
        return Outcome.PEDUNCLE_DAMAGE
    off = [e for e in mine if e.kind is FruitState.DETACHED]
    if any(e.mode is not DetachMode.TWIST for e in off):
        return Outcome.PULLED_OFF
    if any(collateral_counts(events, fruit).values()):
        return Outcome.COLLATERAL_DAMAGE
    return _fate(mission, bool(off), in_cage, twisted)


def lenient_outcome(
    mission: Outcome, events: _Events, fruit: int | None, in_cage: bool, twisted: bool = False
) -> Outcome:
    """The outcome by the rules before issue 17 (the target alone, any detachment):

    - the target's peduncle tore off the branch: ``peduncle_damage``;
    - the target detached (by any load) and is in the cage at the end, the sequence complete:
      ``success``;
    - detached but not in the cage at the end, whatever the last attempt's own code (a fruit
      that fell from the cage, or was knocked off, is lost): ``slip``;
    - still attached after the sequence ran, or after the last attempt's twist (``twisted``)
      whatever stopped the sequence later (the right arm, retracting the cage round a fruit
      still on its stem, stalls: the mission sees a blocked arm): ``detach_failure``;
    - otherwise the mission's own code (an abort before the twist: unreachable, planning
      failure, collision abort, target lost, ...).

    ``in_cage`` here is the lenient test: the centre within :data:`IN_CAGE_DISTANCE_M` of the
    cage's tool point.
    """
    mine = _target_events(events, fruit)
    if any(e.kind is FruitState.PEDUNCLE_BROKEN for e in mine):
        return Outcome.PEDUNCLE_DAMAGE
    detached = any(e.kind is FruitState.DETACHED for e in mine)
    return _fate(mission, detached, in_cage, twisted)


def _fate(mission: Outcome, off: bool, in_cage: bool, twisted: bool) -> Outcome:
    """The rules both scorers share, once the target's damage (and the strict one's other
    rules) are settled: off but not in the cage is ``slip``; the sequence ran: ``success`` if
    off, else ``detach_failure``; on its stem after the twist: ``detach_failure``; else the
    mission's own code."""
    if off and not in_cage:
        return Outcome.SLIP
    if mission in SEQUENCE_RAN:
        return Outcome.SUCCESS if off else Outcome.DETACH_FAILURE
    if twisted and not off:
        return Outcome.DETACH_FAILURE
    return mission


# ------------------------------------------------------------------- a row of fruit
# A fruit's own attempts in a trial that harvests many (``harvest --fruits all``): robot-time
# windows (start, end) [s] of the attempts the arms made at it, by fruit index.
Windows: TypeAlias = Mapping[int, Sequence[tuple[float, float]]]


def _during(time: float, windows: Sequence[tuple[float, float]]) -> bool:
    return any(start <= time <= end for start, end in windows)


def _own(event: Any, windows: Windows) -> bool:
    """Whether ``event`` broke a weld of a fruit during one of that fruit's own attempts."""
    return _during(float(event.time), windows.get(int(event.fruit), ()))


def row_collateral(events: Iterable[Any], windows: Windows) -> dict[str, int]:
    """The damage of a trial that harvests many fruit (``experiments.trial_row``): a weld that
    broke outside its own fruit's attempts, counted as :func:`collateral_counts` counts
    (``fruit_detached``, ``peduncles_broken``). A fruit harvested earlier in the trial is no
    collateral (its detachment fell in its own attempt), a neighbour torn off is, and so is a
    fruit tried and left on its stem that a later harvest tore off.

    Args:
        events: the trial's :class:`~locoharv.sim.fruit.DetachEvent` (``fruit``, ``kind``,
            ``time`` [s]).
        windows: each fruit's own attempts, (start, end) in robot time [s].
    """
    counts = {"fruit_detached": 0, "peduncles_broken": 0}
    for e in events:
        if _own(e, windows):
            continue
        key = "fruit_detached" if FruitState(e.kind) is FruitState.DETACHED else "peduncles_broken"
        counts[key] += 1
    return counts


def row_fruit_events(events: Iterable[Any], fruit: int, windows: Windows) -> list[Any]:
    """What the strict rules judge ``fruit`` by in a row trial: its own welds broken during
    its own attempts, and the other fruit's broken during those attempts outside their own
    (collateral of this harvest, which makes it ``collateral_damage``)."""
    mine = windows.get(fruit, ())
    return [
        e
        for e in events
        if _during(float(e.time), mine) and (int(e.fruit) == fruit or not _own(e, windows))
    ]


# ------------------------------------------------------------------------- over a run
def _modes() -> dict[str, int]:
    return dict.fromkeys(DETACH_MODES, 0)


def detach_mode_counts(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The load (``twist``, ``pull``, ``bend``) that broke each weld of the trials (their JSON
    form: ``events``, ``target_fruit``, ``success``, ``success_lenient``):
    ``target`` and ``other`` (the other fruit), each by weld (``detached``: the abscission,
    the fruit came off; ``peduncle_broken``: the branch junction); ``successes`` and
    ``lenient_successes``: the targets' detachments in the trials each scoring calls a
    success (all ``twist`` under the strict one, by its rules)."""
    out: dict[str, Any] = {
        "target": {"detached": _modes(), "peduncle_broken": _modes()},
        "other": {"detached": _modes(), "peduncle_broken": _modes()},
        "successes": _modes(),
        "lenient_successes": _modes(),
    }
    for r in rows:
        target = r.get("target_fruit")
        for e in r.get("events") or ():
            mode, kind = str(e.get("mode", "unknown")), str(e["kind"])
            whose = "target" if target is not None and int(e["fruit"]) == int(target) else "other"
            bucket = out[whose].setdefault(kind, _modes())
            bucket[mode] = bucket.get(mode, 0) + 1
            if whose == "target" and kind == "detached":
                lenient_ok = r.get("success_lenient", r["success"])
                for key, ok in (("successes", r["success"]), ("lenient_successes", lenient_ok)):
                    if ok:
                        out[key][mode] = out[key].get(mode, 0) + 1
    return out


def collateral_totals(rows: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """Other fruit damaged in the trials (their JSON form's ``collateral``): ``trials`` with
    any, ``fruit_detached`` and ``peduncles_broken`` over all trials, and
    ``lenient_successes``, the trials the lenient scoring calls a success despite them (the
    strict one calls none)."""
    out = {"trials": 0, "fruit_detached": 0, "peduncles_broken": 0, "lenient_successes": 0}
    for r in rows:
        counts = r.get("collateral") or {}
        detached = int(counts.get("fruit_detached", 0))
        broken = int(counts.get("peduncles_broken", 0))
        out["fruit_detached"] += detached
        out["peduncles_broken"] += broken
        if detached or broken:
            out["trials"] += 1
            out["lenient_successes"] += bool(r.get("success_lenient", r["success"]))
    return out
