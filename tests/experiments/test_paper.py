"""Table I: both environments run, each beside the paper's 90 % / 40 % with Wilson intervals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fake_trial import fake_config, fake_trial, use_fake_trials

from locoharv.cli import main
from locoharv.experiments import paper
from locoharv.experiments.paper import PAPER_TABLE_I, run_paper
from locoharv.experiments.stats import wilson_interval


def test_paper_table_runs_both_environments(tmp_path: Path) -> None:
    rows = run_paper(
        tmp_path, trials=4, seed=1, workers=1, config_fn=fake_config, trial_fn=fake_trial
    )
    assert [(r["scene"], r["perception"]) for r in rows] == [
        ("lab", "mocap"),
        ("orchard", "camera"),
    ]
    assert [r["paper"]["success_rate"] for r in rows] == [0.9, 0.4]
    assert rows[0]["paper"]["wilson_95"] == pytest.approx([0.5958, 0.9821], abs=1e-4)
    for row, env in zip(rows, PAPER_TABLE_I):
        summary = json.loads((Path(row["out"]) / "summary.json").read_text())
        assert summary["config"]["scene"] == env.scene and summary["config"]["attempts"] == 1
        assert row["successes"] == summary["successes"] and row["trials"] == 4
        assert row["wilson_95"] == pytest.approx(list(wilson_interval(row["successes"], 4)))
    assert json.loads((tmp_path / "table_i.json").read_text())["rows"] == rows


def test_cli_experiment_paper_prints_table_i(tmp_path: Path, monkeypatch, capsys) -> None:
    use_fake_trials(monkeypatch, paper, "run_paper")
    argv = ["experiment", "paper", "--trials", "2", "--out", str(tmp_path), "--workers", "1"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "Table I" in text and "9/10 = 90 %" in text and "4/10 = 40 %" in text
