"""The states of the paper's flowchart (Fig. 7), its transition table, and what a handler
returns.

:data:`TRANSITIONS` is the whole table: the mission's dispatch loop refuses any other move, and
:func:`mermaid` draws the diagram in docs/mission.md from it (``scripts/mission_diagram.py``
rewrites the page; a test checks it is current).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass

from locoharv.errors import LocoHarvError

__all__ = [
    "REASONS",
    "TRANSITIONS",
    "IllegalTransitionError",
    "MissionState",
    "Transition",
    "mermaid",
]


class MissionState(enum.StrEnum):
    """The states of the mission (docs/mission.md)."""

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
# Each allowed transition, with what takes it (the diagram's edge labels).
REASONS: Mapping[tuple[MissionState, MissionState], str] = {
    (S.APPROACH, S.SURVEY): "at the stand-off",
    (S.APPROACH, S.DONE): "no fruit in view",
    (S.SURVEY, S.NBV): "targets seen",
    (S.SURVEY, S.DONE): "nothing visible",
    (S.NBV, S.PERCEIVE): "at the view",
    (S.NBV, S.WAIT): "out of the Spot arm's reach",
    (S.NBV, S.RESET): "failed",
    (S.PERCEIVE, S.WORKSPACE_CHECK): "target found again",
    (S.PERCEIVE, S.RESET): "failed",
    (S.WORKSPACE_CHECK, S.HARVEST): "in the workspace",
    (S.WORKSPACE_CHECK, S.NBV): "re-plan the view",
    (S.WORKSPACE_CHECK, S.WAIT): "outside the workspace",
    (S.WORKSPACE_CHECK, S.RESET): "failed",
    (S.WAIT, S.NBV): "repositioned or re-run",
    (S.WAIT, S.RESET): "gave up",
    (S.HARVEST, S.VERIFY): "sequence done",
    (S.HARVEST, S.RESET): "failed",
    (S.VERIFY, S.RESET): "checked",
    (S.RESET, S.NBV): "retry",
    (S.RESET, S.NEXT): "next target",
    (S.RESET, S.DONE): "no target left",
    (S.NEXT, S.NBV): "next target",
    (S.NEXT, S.DONE): "none left",
}

TRANSITIONS: Mapping[MissionState, frozenset[MissionState]] = {
    state: frozenset(b for a, b in REASONS if a is state) for state in MissionState
}


class IllegalTransitionError(LocoHarvError):
    """A transition that :data:`TRANSITIONS` does not allow (a bug in a handler)."""


@dataclass(frozen=True)
class Transition:
    """What a state handler returns: the next state, and the message logged on entering it."""

    to: MissionState
    message: str = ""


def mermaid() -> str:
    """The transition table as a Mermaid ``stateDiagram-v2`` (docs/mission.md shows it)."""
    lines = ["stateDiagram-v2", f"    [*] --> {S.APPROACH.name}"]
    lines += [f"    {a.name} --> {b.name}: {why}" for (a, b), why in REASONS.items()]
    lines.append(f"    {S.DONE.name} --> [*]")
    return "\n".join(lines) + "\n"
