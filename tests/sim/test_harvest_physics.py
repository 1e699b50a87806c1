"""The whole harvest sequence in the lab twin, physics included (scripts/dry_run_harvest.py).

The fruit must come off by twist (the abscission's torsion, not its pull, reaching its threshold)
and end up held in the cage after the arms fold. Over lab seeds 0-29 of the dry run all 30 do
(docs/planning.md, "What running it in the twin taught us"); this test runs the first five, each
of which must. The mission's success rate is `locoharv harvest`'s (README).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

from locoharv.sim.scene import load_scene

os.environ.setdefault("MUJOCO_GL", "egl")

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "dry_run_harvest.py"


def _dry_run() -> ModuleType:
    spec = importlib.util.spec_from_file_location("dry_run_harvest", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_lab_harvest_detaches_by_twist_and_holds(seed: int) -> None:
    from locoharv.sim.fruit import FruitState

    result = _dry_run().run_dry(seed, "lab")
    assert result.state is FruitState.DETACHED, result
    assert result.by_twist, f"detached by pull: {result.events}"
    # No more pull on the stem than an orchard's branch junction survives (25 N, docs/fruit.md):
    # the same sequence must not damage a tree.
    branch_break = load_scene("orchard").fruit.branch_break_pull_n
    assert result.peak_pull_n < branch_break, result
    assert result.in_cage, f"fruit {result.fruit_to_cage_m * 100:.1f} cm from the ring"
