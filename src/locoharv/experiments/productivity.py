"""Productivity over a run: fruit per hour, pick efficiency, damage per fruit, and where the
robot's time went (``harvest --fruits all``; docs/mission.md, "A whole tree, then the row").

:func:`time_split` splits a trial's simulated time by activity from its log (the robot's
clock), and :func:`productivity` sums the trials into ``summary.json``'s ``fruit_per_hour``,
``pick_efficiency``, ``collateral_per_fruit`` and ``time_split_s``.

The activities, from the mission's states and events:

- ``walk``: the operator driving the base: from the approach's ``operator`` entry (and a
  look's "walking closer") to the next entry, from a ``prompt`` to its ``reaction``, and the
  row's ``row_walk`` to ``row_walked``;
- ``view``: the Spot arm's moves and the settles before a camera frame, the rest of
  APPROACH (the operator's look), SURVEY, NBV and WAIT, and the row's ``stow`` before a walk;
- ``perceive``: PERCEIVE (the settle and the locator's frame);
- ``plan``: WORKSPACE_CHECK (the reach checks);
- ``arms``: the small arms and end effectors: HARVEST, VERIFY, RESET, NEXT and the row's
  releases;
- ``other``: the rest (the settle before the mission, the end).

The twin pauses its physics while the mission perceives and plans (their cost is wall time,
not simulated time), so ``perceive`` and ``plan`` hold only the simulated time spent in
those states, and fruit per hour counts the robot's simulated time alone.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["ACTIVITIES", "STATE_ACTIVITY", "productivity", "time_split"]

ACTIVITIES = ("walk", "view", "perceive", "plan", "arms", "other")
# Each mission state's activity (module docstring); states not listed count as ``other``.
STATE_ACTIVITY: Mapping[str, str] = {
    "approach": "view",
    "survey": "view",
    "nbv": "view",
    "wait": "view",
    "perceive": "perceive",
    "workspace_check": "plan",
    "harvest": "arms",
    "verify": "arms",
    "reset": "arms",
    "next": "arms",
    "row": "arms",
}
_SECONDS_PER_HOUR = 3600.0


def _walk_starts(entry: Mapping[str, Any]) -> bool:
    event, message = entry.get("event"), str(entry.get("message", ""))
    return (
        event in ("operator", "prompt", "row_walk")
        or (event == "look" and message.startswith("no fruit in view; walking"))
    )  # fmt: skip


def time_split(log: Sequence[Mapping[str, Any]], total_s: float) -> dict[str, float]:
    """A trial's simulated time by activity (module docstring) [s], from its log in time
    order (``time`` [s], ``state``, ``event``; the mission's ``enter`` entries carry the state
    entered). Each stretch between two entries counts for the state the robot was in, or for
    ``walk`` when the first of them starts a walk; the time before the first entry and after
    the last count as ``other``. The activities sum to ``total_s``."""
    out = dict.fromkeys(ACTIVITIES, 0.0)
    entries = sorted(
        (e for e in log if isinstance(e.get("time"), int | float)), key=lambda e: e["time"]
    )
    if not entries:
        out["other"] = float(total_s)
        return {k: round(v, 3) for k, v in out.items()}
    out["other"] += max(float(entries[0]["time"]), 0.0)
    for entry, after in itertools.pairwise(entries):
        dt = max(float(after["time"]) - float(entry["time"]), 0.0)
        if _walk_starts(entry):
            out["walk"] += dt
        elif entry.get("event") == "stow":  # the row's Spot arm to rest before a walk
            out["view"] += dt
        else:
            out[STATE_ACTIVITY.get(str(entry.get("state")), "other")] += dt
    out["other"] += max(float(total_s) - float(entries[-1]["time"]), 0.0)
    return {k: round(v, 3) for k, v in out.items()}


def _harvested(row: Mapping[str, Any]) -> int:
    """Fruit a trial harvested, by the strict scoring: a row trial's ``harvested``, else one
    for a successful single-fruit trial."""
    if row.get("harvested") is not None:
        return int(row["harvested"])
    return int(bool(row.get("success")))


def productivity(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """``summary.json``'s productivity keys from the trials (JSON form):

    - ``fruit_per_hour``: fruit harvested over the trials' simulated time, walking included
      [1/h];
    - ``pick_efficiency``: harvested over ``reachable`` and over ``all`` the fruit of the
      trials' rows (``reachable`` and ``fruit_total``, ``experiments.trial_row``); None where
      the trials do not report them (a single fruit);
    - ``collateral_per_fruit``: other fruit damaged (detached or peduncle torn, the trials'
      ``collateral``) per fruit harvested;
    - ``time_split_s``: each activity's simulated time summed over the trials (module
      docstring) [s];
    - ``fruit_harvested``: the fruit harvested.

    Quantities without data are None.
    """
    harvested = sum(_harvested(r) for r in rows)
    sim_s = sum(float(r.get("sim_time_s") or 0.0) for r in rows)
    damaged = sum(
        int((r.get("collateral") or {}).get(k, 0))
        for r in rows
        for k in ("fruit_detached", "peduncles_broken")
    )
    reach_rows = [r for r in rows if r.get("reachable") is not None]
    reachable = sum(int(r["reachable"]) for r in reach_rows)
    total = sum(int(r["fruit_total"]) for r in reach_rows if r.get("fruit_total") is not None)
    row_harvested = sum(_harvested(r) for r in reach_rows)
    splits = [r["time_split_s"] for r in rows if r.get("time_split_s")]
    split = (
        {k: round(sum(float(s.get(k, 0.0)) for s in splits), 3) for k in ACTIVITIES}
        if splits
        else None
    )
    return {
        "fruit_harvested": harvested,
        "fruit_per_hour": _SECONDS_PER_HOUR * harvested / sim_s if sim_s > 0 else None,
        "pick_efficiency": {
            "reachable": row_harvested / reachable if reachable else None,
            "all": row_harvested / total if total else None,
        },
        "collateral_per_fruit": damaged / harvested if harvested else None,
        "time_split_s": split,
    }
