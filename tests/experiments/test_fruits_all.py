"""``harvest --fruits all``: the row's scoring (no fruit harvested earlier counts as damage,
a neighbour torn off does), the time split, the summary's productivity keys, the command's
refusals, and a real trial."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import pytest

from locoharv.cli import main
from locoharv.experiments import harvest
from locoharv.experiments.productivity import ACTIVITIES, productivity, time_split
from locoharv.experiments.scoring import row_collateral, row_fruit_events, strict_outcome
from locoharv.experiments.trial import TrialConfig, run_trial
from locoharv.mission.outcomes import Outcome
from locoharv.sim.fruit import DetachMode, FruitState


@dataclass(frozen=True)
class _Event:
    fruit: int
    kind: FruitState
    mode: DetachMode
    time: float


OFF, TORN = FruitState.DETACHED, FruitState.PEDUNCLE_BROKEN
TWIST, PULL = DetachMode.TWIST, DetachMode.PULL


# --------------------------------------------------------------------------------- scoring
def test_a_fruit_harvested_earlier_is_no_collateral_but_a_neighbour_torn_off_is() -> None:
    # Fruit 0 harvested in [10, 30], fruit 1 in [40, 60]; fruit 2 pulled off at 50 (during
    # fruit 1's harvest), fruit 3 tried in [70, 80] and left on its stem, torn off at 95
    # while the robot walked on.
    windows = {0: [(10.0, 30.0)], 1: [(40.0, 60.0)], 3: [(70.0, 80.0)]}
    events = [_Event(0, OFF, TWIST, 25.0), _Event(1, OFF, TWIST, 55.0),
              _Event(2, OFF, PULL, 50.0), _Event(3, TORN, PULL, 95.0)]  # fmt: skip
    assert row_collateral(events, windows) == {"fruit_detached": 1, "peduncles_broken": 1}
    # Fruit 0 is judged by its own twist alone: a success (the later harvests are not its).
    mine = row_fruit_events(events, 0, windows)
    assert mine == [events[0]]
    assert strict_outcome(Outcome.SUCCESS, mine, 0, True, True) is Outcome.SUCCESS
    # Fruit 1's harvest tore fruit 2 off: collateral damage, though fruit 1 is in the cage.
    mine = row_fruit_events(events, 1, windows)
    assert mine == [events[1], events[2]]
    assert strict_outcome(Outcome.SUCCESS, mine, 1, True, True) is Outcome.COLLATERAL_DAMAGE
    # The single-fruit rule, for contrast, calls fruit 1's trial damaged by fruit 0's harvest.
    assert strict_outcome(Outcome.SUCCESS, events[:2], 1, True, True) is Outcome.COLLATERAL_DAMAGE
    # A second attempt window at fruit 0 makes an event in it its own.
    windows[0] = [(10.0, 30.0), (90.0, 100.0)]
    assert row_collateral([_Event(0, TORN, PULL, 95.0)], windows) == {
        "fruit_detached": 0, "peduncles_broken": 0,
    }  # fmt: skip


# ------------------------------------------------------------------------- the time split
def _e(t: float, state: str, event: str = "x", message: str = "") -> dict[str, Any]:
    return {"time": t, "state": state, "event": event, "message": message}


def test_time_split_attributes_each_stretch_and_sums_to_the_trial() -> None:
    log = [
        _e(0.5, "approach", "start"),
        _e(2.5, "approach", "operator"),  # 2.0 s of looking: view
        _e(7.5, "survey", "enter"),  # 5.0 s walking
        _e(9.0, "nbv", "enter"),  # 1.5 s survey: view
        _e(10.0, "wait", "prompt"),  # 1.0 s view
        _e(13.0, "wait", "reaction"),  # 3.0 s walking (the prompt's reposition)
        _e(13.0, "nbv", "enter"),
        _e(14.0, "perceive", "enter"),  # 1.0 s view
        _e(14.5, "workspace_check", "enter"),  # 0.5 s perceive
        _e(14.5, "harvest", "enter"),  # 0 s plan
        _e(30.0, "reset", "enter"),  # 15.5 s arms
        _e(32.0, "done", "enter"),  # 2.0 s arms
        _e(32.0, "row", "row_walk"),
        _e(36.0, "row", "row_walked"),  # 4.0 s walking
    ]
    split = time_split(log, 40.0)
    assert split == {"walk": 12.0, "view": 5.5, "perceive": 0.5, "plan": 0.0, "arms": 17.5,
                     "other": 4.5}  # fmt: skip
    assert sum(split.values()) == pytest.approx(40.0)
    assert time_split([], 3.0)["other"] == 3.0


def test_productivity_sums_the_trials() -> None:
    split = dict.fromkeys(ACTIVITIES, 1.0)
    rows = [
        {"success": True, "harvested": 5, "reachable": 6, "fruit_total": 10, "sim_time_s": 200.0,
         "collateral": {"fruit_detached": 1, "peduncles_broken": 0}, "time_split_s": split},
        {"success": False, "harvested": 3, "reachable": 4, "fruit_total": 10, "sim_time_s": 160.0,
         "collateral": {"fruit_detached": 0, "peduncles_broken": 1}, "time_split_s": split},
    ]  # fmt: skip
    out = productivity(rows)
    assert out["fruit_harvested"] == 8
    assert out["fruit_per_hour"] == pytest.approx(3600 * 8 / 360)
    assert out["pick_efficiency"] == {"reachable": 0.8, "all": 0.4}
    assert out["collateral_per_fruit"] == pytest.approx(2 / 8)
    assert out["time_split_s"] == dict.fromkeys(ACTIVITIES, 2.0)
    # Single-fruit trials: one fruit a success, no reachable count.
    one = productivity(
        [{"success": True, "sim_time_s": 36.0}, {"success": False, "sim_time_s": 36.0}]
    )
    assert one["fruit_per_hour"] == pytest.approx(50.0)
    assert one["pick_efficiency"] == {"reachable": None, "all": None}
    assert productivity([])["fruit_per_hour"] is None


def test_the_summary_carries_the_productivity_keys() -> None:
    rows = [{"trial": 0, "seed": 1, "outcome": "success", "success": True, "attempts": 1,
             "cycle_time_s": 20.0, "sim_time_s": 100.0, "wall_time_s": 10.0, "harvested": 4,
             "reachable": 5, "fruit_total": 9, "collateral": {}}]  # fmt: skip
    summary = harvest.summarize(rows, {"scene": "orchard"}, 1)
    assert summary["fruit_per_hour"] == pytest.approx(144.0)
    assert summary["pick_efficiency"] == {"reachable": 0.8, "all": pytest.approx(4 / 9)}
    assert summary["collateral_per_fruit"] == 0.0


# ----------------------------------------------------------------------------- the command
@pytest.fixture
def no_work(monkeypatch) -> None:
    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("work started despite bad input")

    monkeypatch.setattr(harvest, "run_harvest", refuse)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--order", "lowest"], "--order lowest orders a stance's several targets"),
        (["--max-stances", "3"], "--max-stances bounds the walk along the row"),
        (["--fruits", "all", "--backend", "hardware"], "--fruits all runs in the twin only"),
        (["--fruits", "some"], "argument --fruits: invalid choice: 'some'"),
        (["--fruits", "all", "--order", "highest"], "argument --order: invalid choice"),
        (["--fruits", "all", "--max-stances", "0"], "expected an integer >= 1"),
    ],
)
def test_harvest_refuses_bad_fruit_options(no_work, tmp_path, capsys, argv, message) -> None:
    out = tmp_path / "run"
    code = main(["harvest", "--scene", "orchard", "--trials", "1", "--out", str(out), *argv])
    captured = capsys.readouterr()
    assert code == 2
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert "Traceback" not in captured.err + captured.out
    assert any(message in line for line in lines), lines
    assert not out.exists()


# -------------------------------------------------------------------------- a real trial
def test_a_lab_trial_of_all_fruit_scores_its_one_fruit_as_the_single_trial_does() -> None:
    one = run_trial(TrialConfig(scene="lab", perception="mocap"), seed=1, trial=0)
    every = run_trial(replace(TrialConfig(scene="lab", perception="mocap"), fruits="all"), 1, 0)
    d = every.to_dict(recording=False)
    assert d["fruit_total"] == 1 and d["stances"] == 1 and d["looks"] == ["start"]
    assert every.outcome is one.outcome and d["harvested"] == int(one.success)
    assert d["reachable"] >= d["harvested"]
    assert [f["outcome"] for f in d["fruit_outcomes"]] == [one.outcome.value]
    assert d["collateral"] == {"fruit_detached": 0, "peduncles_broken": 0}
    for result in (one, every):
        split = result.time_split_s
        assert split is not None and set(split) == set(ACTIVITIES)
        assert sum(split.values()) == pytest.approx(result.sim_time_s, abs=1e-2)
        assert split["arms"] > 0
    # The row released the held fruit over the bin at the end: one more command, later.
    assert every.sim_time_s > one.sim_time_s
    assert "time_split_s" in one.to_dict(recording=False)
    assert "fruit_outcomes" not in one.to_dict(recording=False)
