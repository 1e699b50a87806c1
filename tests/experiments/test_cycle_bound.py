"""The cycle's physical bound: the least time of a motion under speed and acceleration limits,
a path's bound from its monotone pieces and slowest joint, the steps a log's window holds, and
a real lab trial whose cycle cannot beat its bound; the run folder's summary keys and
``timing.csv`` (``experiments.harvest``)."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from locoharv.errors import LocoHarvError
from locoharv.experiments.cycle_bound import (
    ACTUATOR_LIMITS,
    END_EFFECTOR_SERVO_RAD,
    StepTiming,
    cycle_bound,
    cycle_fields,
    min_travel_time,
    path_min_time,
    step_timings,
)
from locoharv.experiments.harvest import TIMING_COLUMNS, run_harvest, summarize, timing_rows
from locoharv.robot import dual_arm_constants as dac

LX16A = (math.pi / 3.0) / 0.16  # [LX16A] 0.16 s per 60° at 7.4 V [rad/s]
_LEFT, _RIGHT = dac.LEFT_ARM.dof, dac.RIGHT_ARM.dof


def _reach(t: float, v: float, a: float) -> float:
    """The farthest a joint gets from rest to rest in ``t`` [s] under ``v`` and ``a`` [rad]:
    the forward problem, solved independently of :func:`min_travel_time` (the inverse)."""
    if math.isinf(a):
        return v * t
    if t >= 2.0 * v / a:  # reaches v: accelerate for v/a, coast, brake for v/a
        return v * (t - v / a)
    return a * t * t / 4.0  # accelerate for t/2, brake for t/2


# ------------------------------------------------------------------------ min_travel_time
@pytest.mark.parametrize(
    ("d", "v", "a"),
    [
        (1.0, 10.0, 5.0),  # Spot arm, 1 rad: never reaches 10 rad/s (v²/a = 20 rad)
        (3.0, 1.0, 2.0),  # reaches v (v²/a = 0.5 rad): bang-coast-bang
        (0.5, 1.0, 2.0),  # exactly v²/a: both regimes meet
        (2.0, LX16A, math.inf),  # no acceleration limit
    ],
)
def test_min_travel_time_is_the_inverse_of_the_farthest_reach(d: float, v: float, a: float) -> None:
    t = min_travel_time(d, v, a)
    assert _reach(t, v, a) == pytest.approx(d, rel=1e-12)
    assert _reach(0.999 * t, v, a) < d  # any less time falls short
    assert t >= d / v - 1e-12  # never faster than the speed limit alone
    if not math.isinf(a):
        assert t >= 2.0 * math.sqrt(d / a) - 1e-12  # nor than the acceleration limit alone


def test_min_travel_time_in_both_regimes() -> None:
    assert min_travel_time(1.0, 10.0, 5.0) == pytest.approx(2.0 * math.sqrt(1.0 / 5.0))
    assert min_travel_time(3.0, 1.0, 2.0) == pytest.approx(3.0 + 0.5)
    # Continuous where the regimes meet (d = v²/a: 2 v / a from either side).
    for d in (0.5 - 1e-9, 0.5, 0.5 + 1e-9):
        assert min_travel_time(d, 1.0, 2.0) == pytest.approx(1.0, abs=1e-6)
    assert min_travel_time(2.0, 4.0, math.inf) == pytest.approx(0.5)
    assert min_travel_time(2.0, 4.0) == pytest.approx(0.5)  # the default: no accel limit
    assert min_travel_time(0.0, 1.0, 1.0) == 0.0


@pytest.mark.parametrize(
    ("d", "v", "a"),
    [(-0.1, 1.0, 1.0), (1.0, 0.0, 1.0), (1.0, 1.0, 0.0), (1.0, -1.0, 1.0), (math.nan, 1.0, 1.0)],
)
def test_min_travel_time_refuses_bad_input(d: float, v: float, a: float) -> None:
    with pytest.raises(ValueError):
        min_travel_time(d, v, a)


# -------------------------------------------------------------------------- path_min_time
def test_a_reversal_splits_the_path_into_pieces() -> None:
    v, a = 1.0, 2.0
    path = np.array([[0.0], [1.0], [0.5]])  # out 1 rad, back 0.5 rad: it stops at the turn
    expected = min_travel_time(1.0, v, a) + min_travel_time(0.5, v, a)
    assert path_min_time(path, [v], [a]) == pytest.approx(expected)
    assert expected > min_travel_time(1.5, v, a)  # more than the travel in one piece
    # Knots along one direction (and a knot where the joint rests) are one piece.
    one_way = np.array([[0.0], [0.3], [0.3], [1.0]])
    assert path_min_time(one_way, [v], [a]) == pytest.approx(min_travel_time(1.0, v, a))
    # Several reversals: 0 -> 1 -> 0 -> 1, three pieces of 1 rad.
    zigzag = np.array([[0.0], [0.6], [1.0], [0.0], [1.0]])
    assert path_min_time(zigzag, [v], [a]) == pytest.approx(3.0 * min_travel_time(1.0, v, a))


def test_the_slowest_joint_wins() -> None:
    path = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.0]])
    speeds, accels = [2.0, 0.25, 1.0], [math.inf, math.inf, math.inf]
    # Joint 0 needs 0.5 s, joint 1 2 s, joint 2 (still) nothing.
    assert path_min_time(path, speeds, accels) == pytest.approx(2.0)
    # Faster second joint: the first is now the slowest.
    assert path_min_time(path, [2.0, 10.0, 1.0], accels) == pytest.approx(0.5)
    assert path_min_time(np.zeros((4, 3)), speeds, accels) == 0.0  # a path that does not move


def test_path_min_time_refuses_mismatched_limits() -> None:
    with pytest.raises(ValueError, match="2-joint path"):
        path_min_time(np.zeros((3, 2)), [1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="shape"):
        path_min_time(np.zeros(3), [1.0], [1.0])


def test_the_actuator_limits_are_the_datasheets() -> None:
    speeds, accels = ACTUATOR_LIMITS["spot_arm"]
    assert speeds == (10.0,) * 6 and accels == (5.0,) * 6  # URDF; the planner's choice
    for arm, chain in (("left_arm", dac.LEFT_ARM), ("right_arm", dac.RIGHT_ARM)):
        speeds, accels = ACTUATOR_LIMITS[arm]
        assert len(speeds) == chain.dof
        assert speeds == pytest.approx((6.545,) * chain.dof, abs=1e-3)
        assert all(math.isinf(x) for x in accels)
    assert pytest.approx(LX16A) == dac.SERVO_NO_LOAD_SPEED_7V4_RAD_S
    assert END_EFFECTOR_SERVO_RAD["pincher"] == pytest.approx(0.022 / 0.008)  # 22 mm, 8 mm pinion
    assert END_EFFECTOR_SERVO_RAD["cage"] == pytest.approx(1.25 * 3.0)  # 1.25 rad, 3:1 gears
    assert END_EFFECTOR_SERVO_RAD["roll"] == 1.0


# --------------------------------------------------------------------------- step_timings
def _step(name: str, arm: str, start: float, end: float, planned: float, **data: Any) -> dict:
    return {
        "event": "step",
        "time": end,
        "step": name,
        "arm": arm,
        "start_time": start,
        "planned_s": planned,
        **data,
    }


def _log() -> list[dict[str, Any]]:
    """A cycle from 10 s to 20 s, with two steps before it and one after it."""
    return [
        _step("open_pincher", "pincher", 5.0, 5.8, 0.8, value=0.25, concurrent=False),  # before
        _step("close_cage", "cage", 6.0, 6.8, 0.8, value=1.0, concurrent=False),  # before
        {"event": "enter", "time": 10.0, "message": "nbv"},
        {
            "event": "view_reached",
            "time": 11.5,
            "step": "view",
            "arm": "spot_arm",
            "start_time": 10.0,
            "planned_s": 1.2,
            "path_rad": [[0.0] * 6, [0.5, 0, 0, 0, 0, 0]],
        },
        {"event": "planned", "time": 12.0, "message": "pinch: 5 steps"},  # not a motion
        _step("open_cage", "cage", 12.0, 12.1, 0.0, value=0.0, concurrent=True),
        _step("unfold_left", "left_arm", 12.1, 13.0, 0.8, path_rad=[[0.0] * _LEFT, [1.0] * _LEFT]),
        _step("pinch", "pincher", 13.0, 13.8, 0.8, value=1.0, concurrent=False),
        _step("close_cage", "cage", 13.8, 14.6, 0.8, value=1.0, concurrent=False),
        _step("rotate", "roll", 14.6, 15.8, 1.2, value=1.5708, concurrent=False),
        {"event": "step", "time": 16.0, "step": "old", "arm": "cage"},  # no timing: skipped
        _step(
            "fold_right", "right_arm", 16.0, 19.9995, 1.5, path_rad=[[0.0] * _RIGHT, [0.5] * _RIGHT]
        ),
        _step("release", "pincher", 20.5, 21.3, 0.8, value=0.0, concurrent=False),  # after
    ]


def test_step_timings_bound_each_motion_of_the_window() -> None:
    rows = step_timings(_log(), 10.0, 20.0)
    assert [r.step for r in rows] == [
        "view",
        "open_cage",
        "unfold_left",
        "pinch",
        "close_cage",
        "rotate",
        "fold_right",
    ]
    by = {r.step: r for r in rows}
    assert by["view"].bound_s == pytest.approx(min_travel_time(0.5, 10.0, 5.0))
    assert by["view"].executed_s == pytest.approx(1.5)
    assert by["view"].start_time_s == 10.0
    assert by["unfold_left"].bound_s == pytest.approx(1.0 / LX16A)
    assert by["fold_right"].bound_s == pytest.approx(0.5 / LX16A)
    # The end-effectors travel from their last command, one before the window included.
    assert by["pinch"].bound_s == pytest.approx(0.75 * (0.022 / 0.008) / LX16A)
    assert by["close_cage"].bound_s == pytest.approx(1.0 * 3.75 / LX16A)
    assert by["open_cage"].bound_s == 0.0  # concurrent: not waited for, though it travels
    assert by["rotate"].bound_s == pytest.approx(1.2)  # the twist at its planned duration
    assert by["rotate"].planned_s == 1.2 and by["rotate"].arm == "roll"
    total = sum(r.bound_s for r in rows)
    assert cycle_bound(rows) == pytest.approx(total)
    # Every bound is below its plan here: the log's steps were planned within the limits.
    assert all(r.bound_s <= r.planned_s + 1e-9 for r in rows)


def test_the_window_and_unknown_travel() -> None:
    log = _log()
    # A later window: only what started and ended inside it.
    assert [r.step for r in step_timings(log, 13.0, 16.0)] == ["pinch", "close_cage", "rotate"]
    # The log rounds its times: a step 0.5 ms past the window's end still counts, 2 ms not.
    assert "fold_right" in [r.step for r in step_timings(log, 10.0, 19.9991)]
    assert "fold_right" not in [r.step for r in step_timings(log, 10.0, 19.997)]
    # Without the command before the window, the first pinch's travel is unknown: none.
    rows = step_timings(log[1:], 10.0, 20.0)
    assert next(r for r in rows if r.step == "pinch").bound_s == 0.0
    # The cage's close after its concurrent open still counts the open's travel back.
    assert next(r for r in rows if r.step == "close_cage").bound_s == pytest.approx(3.75 / LX16A)
    # A step logged without its start: no executed time, and it is placed by its end.
    entry = _step("pinch", "pincher", 0.0, 13.8, 0.8, value=1.0)
    del entry["start_time"]
    (row,) = step_timings([entry], 13.0, 14.0)
    assert row.executed_s is None and row.start_time_s is None


def test_unknown_limits_name_the_available_ones() -> None:
    bad_arm = _step("swing", "tail_arm", 0.0, 1.0, 1.0, path_rad=[[0.0], [1.0]])
    with pytest.raises(LocoHarvError, match="spot_arm, left_arm, right_arm"):
        step_timings([bad_arm], 0.0, 2.0)
    bad_tool = _step("snip", "scissors", 0.0, 1.0, 1.0, value=1.0)
    with pytest.raises(LocoHarvError, match="pincher, cage, roll"):
        step_timings([bad_tool], 0.0, 2.0)


def test_cycle_fields() -> None:
    fields = cycle_fields(_log(), 10.0, 20.0, 9.9995)
    bound = cycle_bound(step_timings(_log(), 10.0, 20.0))
    assert fields["cycle_bound_s"] == pytest.approx(bound, abs=1e-4)
    assert fields["cycle_over_bound"] == pytest.approx(9.9995 / bound, abs=1e-4)
    assert fields["timing"][0]["step"] == "view"
    # A failed trial keeps its steps, without a bound or ratio; no attempt, no steps.
    failed = cycle_fields(_log(), 10.0, 20.0, None)
    assert failed["timing"] == fields["timing"]
    assert failed["cycle_bound_s"] is None and failed["cycle_over_bound"] is None
    assert cycle_fields(_log(), None, None, None) == {
        "timing": [],
        "cycle_bound_s": None,
        "cycle_over_bound": None,
    }
    # Nothing that moved: no bound to divide by.
    assert cycle_fields([], 10.0, 20.0, 5.0)["cycle_over_bound"] is None


def test_step_timing_to_dict_rounds() -> None:
    row = StepTiming("pinch", "pincher", 0.8, 0.420173, 0.80004, 13.00001)
    assert row.to_dict() == {
        "step": "pinch",
        "arm": "pincher",
        "planned_s": 0.8,
        "bound_s": 0.4202,
        "executed_s": 0.8,
        "start_time_s": 13.0,
        "with_previous": False,
    }


def test_motions_that_may_run_together_count_as_the_slower() -> None:
    rows = [
        StepTiming("unfold_left", "left_arm", 0.8, 0.4),
        StepTiming("unfold_right", "right_arm", 0.7, 0.5, with_previous=True),
        StepTiming("pinch", "pincher", 0.8, 0.42),
        StepTiming("fold_left", "left_arm", 0.9, 0.6),
        StepTiming("fold_right", "right_arm", 1.6, 0.3, with_previous=True),
    ]
    assert cycle_bound(rows) == pytest.approx(0.5 + 0.42 + 0.6)
    # The log's flag reaches the row.
    entry = _step("fold_right", "right_arm", 0.0, 1.0, 1.0, path_rad=[[0.0] * 3, [0.5] * 3])
    entry["with_previous"] = True
    (row,) = step_timings([entry], 0.0, 2.0)
    assert row.with_previous


# ---------------------------------------------------------------------- the run's summary
def _result(trial: int, success: bool, over: float | None, cpu: float | None) -> dict:
    return {
        "trial": trial,
        "seed": 3,
        "outcome": "success" if success else "slip",
        "success": success,
        "attempts": 1,
        "cycle_time_s": 12.0 if success else None,
        "cycle_bound_s": None if over is None else 12.0 / over,
        "cycle_over_bound": over,
        "sim_time_s": 20.0,
        "wall_time_s": 4.0,
        "cpu_time_s": cpu,
        "timing": [
            StepTiming("view", "spot_arm", 1.0, 0.9, 1.3, 0.5).to_dict(),
            StepTiming("pinch", "pincher", 0.8, 0.42, None, None).to_dict(),
        ],
    }


def test_summary_spreads_the_ratio_and_counts_trials_per_cpu_hour() -> None:
    rows = [
        _result(0, True, 2.0, 4.0),
        _result(1, True, 3.0, 5.0),
        _result(2, False, None, 6.0),  # a failure has no ratio but spent CPU
        _result(3, True, None, None),  # no bound, no CPU (a result from before they were kept)
        _result(4, True, 4.0, 3.0),
    ]
    rows[2]["cycle_over_bound"] = 9.0  # a failed trial's ratio never counts
    summary = summarize(rows, {}, 5)
    assert summary["cycle_over_bound"] == {
        "median": pytest.approx(3.0),
        "p95": pytest.approx(np.percentile([2.0, 3.0, 4.0], 95)),
        "n": 3,
    }
    assert summary["cycle_bound_s"]["median"] == pytest.approx(4.0)
    assert summary["cycle_bound_s"]["n"] == 3
    assert summary["cpu_time_s"] == pytest.approx(18.0)
    assert summary["trials_per_cpu_hour"] == pytest.approx(3600.0 * 4 / 18.0)
    none = summarize([_result(0, False, None, None)], {}, 1)
    assert none["cycle_over_bound"] == {"median": None, "p95": None, "n": 0}
    assert none["cpu_time_s"] is None and none["trials_per_cpu_hour"] is None


def test_timing_csv_has_a_row_per_trial_and_step(tmp_path: Path) -> None:
    def trial_fn(config: Any, seed: int, trial: int) -> dict:
        return _result(trial, trial != 1, 2.5 if trial != 1 else None, 1.0 + trial)

    run = run_harvest({"scene": "lab"}, 3, 3, tmp_path / "run", workers=1, trial_fn=trial_fn)
    with open(tmp_path / "run" / "timing.csv", newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames or ()) == TIMING_COLUMNS
        rows = list(reader)
    assert [(r["trial"], r["step"]) for r in rows] == [
        (str(i), s) for i in range(3) for s in ("view", "pinch")
    ]
    assert rows[2]["outcome"] == "slip" and rows[0]["seed"] == "3"
    assert float(rows[0]["bound_s"]) == 0.9 and float(rows[0]["executed_s"]) == 1.3
    assert rows[1]["executed_s"] == "" and rows[1]["start_time_s"] == ""  # not logged
    assert len(timing_rows(run.results)) == len(rows)
    assert run.summary["trials_per_cpu_hour"] == pytest.approx(3600.0 * 3 / 6.0)
    assert not list((tmp_path / "run").glob(".*.tmp"))  # written atomically, nothing left over
    # The report's table of the steps: the successful trials' medians (0 and 2 here).
    assert run.report is not None
    page = run.report.read_text()
    assert "The cycle against its bound" in page
    assert "<tr><td>view</td><td>spot_arm</td><td>2</td><td>1.00</td><td>0.90</td>" in page
    assert "trials per CPU-hour</td><td>1800</td>" in page


# ----------------------------------------------------------------------- a real lab trial
@pytest.mark.slow
def test_a_lab_trial_cannot_beat_its_bound() -> None:
    from locoharv.experiments.trial import TrialConfig, run_trial
    from locoharv.planning.harvest_steps import HARVEST_SEQUENCE

    result = run_trial(TrialConfig(scene="lab", perception="mocap"), seed=1, trial=0)
    assert result.success, result.outcome
    steps = [t["step"] for t in result.timing]
    assert steps[0] == "view"
    names = [s.name for s in HARVEST_SEQUENCE]
    if not any(e.get("event") == "pinch_missed" for e in result.log):
        # No missed pinch: the sequence once, in its order (an unfold skipped where the
        # extended pose is occupied).
        assert [s for s in names if s in steps[1:]] == steps[1:]
        assert set(names) - set(steps[1:]) <= {"unfold_left", "unfold_right"}
    assert result.cycle_bound_s is not None and result.cycle_bound_s > 0.0
    assert result.cycle_over_bound is not None and result.cycle_over_bound > 1.0
    assert result.cycle_time_s is not None
    rows = [StepTiming(**t) for t in result.timing]
    assert result.cycle_bound_s == pytest.approx(cycle_bound(rows), 1e-3)
    assert cycle_bound(rows) < sum(r.bound_s for r in rows)  # the unfold and fold overlap
    for t in result.timing:
        # Each motion took at least its bound (the log's 0.1 ms rounding aside), and the plan
        # asked for no less.
        assert t["executed_s"] >= t["bound_s"] - 1e-3, t
        assert t["planned_s"] >= t["bound_s"] - 1e-3, t
    # The steps ran in order, the paired ones together (the default schedule), inside the
    # cycle.
    starts = [t["start_time_s"] for t in result.timing]
    assert starts == sorted(starts)
    groups: list[float] = []
    for previous, row in zip([None, *rows], rows, strict=False):
        if row.with_previous:
            assert previous is not None and row.start_time_s == previous.start_time_s, row
            groups[-1] = max(groups[-1], row.executed_s or 0.0)
        else:
            groups.append(row.executed_s or 0.0)
    assert any(r.with_previous for r in rows)
    assert sum(groups) <= result.cycle_time_s + 1e-3
    assert result.cpu_time_s is not None and result.cpu_time_s > 0.0
