"""The examples a researcher copies run as written (README, "Examples")."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(script: str, *args: str) -> str:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_plan_harvest_example_plans_the_whole_sequence() -> None:
    out = _run("plan_harvest.py")
    assert "pinch" in out and "rotate" in out and "fold_right" in out
    assert "harvest sequence:" in out


@pytest.mark.slow
def test_perceive_frame_example_finds_fruit() -> None:
    out = _run("perceive_frame.py")
    assert "fruit at" in out


@pytest.mark.slow
def test_run_trial_example_runs_a_mission() -> None:
    out = _run("run_trial.py", "lab", "1")
    assert "outcome:" in out and "harvest" in out


def test_every_example_is_tested() -> None:
    tested = {"plan_harvest.py", "perceive_frame.py", "run_trial.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested
