"""``--schedule`` at the command line: the mission's schedules offered, a wrong one and the
hardware backend refused before any work, and the choice reaching every trial's mission."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from locoharv.cli import main
from locoharv.cli.harvest import SCHEDULE_CHOICES
from locoharv.experiments import harvest
from locoharv.mission.config import SCHEDULES


def _refuse(*args: Any, **kwargs: Any) -> Any:
    raise AssertionError("work started despite bad input")


def test_the_cli_offers_the_missions_schedules() -> None:
    assert SCHEDULE_CHOICES == SCHEDULES


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--schedule", "fast"], "argument --schedule: invalid choice: 'fast'"),
        (
            ["--schedule", "sequential", "--backend", "hardware", "--robot-config", "x.yaml"],
            "--schedule sequential runs in the twin only",
        ),
    ],
)
def test_harvest_refuses_a_bad_schedule(
    argv: list[str], message: str, tmp_path: Path, monkeypatch, capsys
) -> None:
    monkeypatch.setattr(harvest, "run_harvest", _refuse)
    out = tmp_path / "run"
    assert main(["harvest", "--scene", "lab", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert message in err
    assert not out.exists()


@pytest.mark.parametrize("schedule", ["overlap", "sequential"])
def test_the_schedule_reaches_the_trials(
    schedule: str, tmp_path: Path, monkeypatch, capsys
) -> None:
    seen: list[Any] = []

    class SeenError(Exception):
        pass

    def record(config: Any, *args: Any, **kwargs: Any) -> Any:
        seen.append(config)
        raise SeenError  # stop before any trial

    monkeypatch.setattr(harvest, "run_harvest", record)
    out = tmp_path / "run"
    argv = ["harvest", "--scene", "lab", "--perception", "mocap", "--out", str(out)]
    with pytest.raises(SeenError):
        main([*argv, "--schedule", schedule])
    (config,) = seen
    assert config.mission.schedule == schedule
