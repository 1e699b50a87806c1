"""The sensitivity sweep: scene overrides per point, the JSON record and the plot."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from fake_trial import fake_config, fake_trial, use_fake_trials

from locoharv.cli import main
from locoharv.experiments import sensitivity
from locoharv.experiments.sensitivity import DEFAULT_AXES, run_sensitivity
from locoharv.sim.scene import load_scene

AXES = tuple(dataclasses.replace(a, factors=(1.0, 3.0)) for a in DEFAULT_AXES)


@pytest.fixture(scope="module")
def swept(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("sensitivity")
    result = run_sensitivity(
        out, trials=16, seed=0, axes=AXES, workers=1, config_fn=fake_config, trial_fn=fake_trial
    )
    return out, result


def test_points_carry_scaled_scene_values_as_overrides(swept) -> None:
    out, result = swept
    scene = load_scene("orchard")
    wind = result["axes"]["wind"]
    assert wind["nominal_x"] == pytest.approx(scene.wind.mean_speed_m_s + scene.wind.gust_speed_m_s)
    hard = wind["points"][1]
    assert hard["overrides"]["wind"]["mean_speed_m_s"] == pytest.approx(
        3 * scene.wind.mean_speed_m_s
    )
    assert hard["overrides"]["wind"]["gust_speed_m_s"] == pytest.approx(
        3 * scene.wind.gust_speed_m_s
    )
    assert hard["x"] == pytest.approx(3 * wind["nominal_x"])
    detach = result["axes"]["detach_torsion"]["points"][1]["overrides"]
    assert detach == {"fruit": {"detach_torsion_nm": pytest.approx(3 * 0.4)}}
    noise = result["axes"]["depth_noise"]["points"][0]["overrides"]
    assert noise == {"camera": {"subpixel": pytest.approx(scene.camera.subpixel)}}
    # The sway's angle and amplitude scale together; the angle is plotted.
    sway = result["axes"]["sway"]
    assert sway["nominal_x"] == pytest.approx(scene.robot.sway_angle_deg)
    assert sway["points"][1]["overrides"]["robot"] == {
        "sway_angle_deg": pytest.approx(3 * scene.robot.sway_angle_deg),
        "sway_amplitude_m": pytest.approx(3 * scene.robot.sway_amplitude_m),
    }
    assert sway["points"][1]["x"] == pytest.approx(3 * scene.robot.sway_angle_deg)
    shoot = result["axes"]["shoot"]
    assert shoot["log_x"] is True
    assert shoot["points"][1]["overrides"] == {
        "fruit": {"shoot_stiffness_n_m": pytest.approx(3 * scene.fruit.shoot_stiffness_n_m)}
    }
    # Each point is a harvest run of its own, with its overrides in the stored config.
    stored = json.loads((out / "wind" / "x3" / "summary.json").read_text())
    assert stored["config"]["overrides"] == hard["overrides"]


def test_success_falls_along_each_axis_with_the_fake_trial(swept) -> None:
    _, result = swept
    for axis in result["axes"].values():
        easy, hard = axis["points"]
        assert hard["success_rate"] < easy["success_rate"]
        assert hard["wilson_95"][0] <= hard["success_rate"] <= hard["wilson_95"][1]


def test_sensitivity_writes_json_and_png(swept) -> None:
    out, result = swept
    assert json.loads((out / "sensitivity.json").read_text()) == result
    assert (out / "sensitivity.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_an_axis_with_nothing_to_scale_is_skipped_and_said_so(tmp_path: Path) -> None:
    # The lab's cord hangs from a rigid frame: no shoot stiffness to scale.
    shoot = tuple(a for a in AXES if a.name in ("shoot", "wind"))
    result = run_sensitivity(
        tmp_path,
        trials=2,
        scene="lab",
        axes=shoot,
        workers=1,
        config_fn=fake_config,
        trial_fn=fake_trial,
    )
    assert list(result["axes"]) == ["wind"]
    assert "fruit.shoot_stiffness_n_m = inf" in result["skipped"]["shoot"]
    assert not (tmp_path / "shoot").exists()
    assert json.loads((tmp_path / "sensitivity.json").read_text())["skipped"] == result["skipped"]


def test_cli_experiment_sensitivity(tmp_path: Path, monkeypatch, capsys) -> None:
    use_fake_trials(monkeypatch, sensitivity, "run_sensitivity", axes=AXES)
    argv = ["experiment", "sensitivity", "--trials", "2", "--out", str(tmp_path)]
    assert main([*argv, "--workers", "1"]) == 0
    assert "wind: peak wind speed" in capsys.readouterr().out


def test_cli_sweeps_only_the_axes_asked_for(tmp_path: Path, monkeypatch, capsys) -> None:
    use_fake_trials(monkeypatch, sensitivity, "run_sensitivity")
    argv = ["experiment", "sensitivity", "--trials", "2", "--out", str(tmp_path), "--workers", "1"]
    assert main([*argv, "--axes", "sway"]) == 0
    result = json.loads((tmp_path / "sensitivity.json").read_text())
    assert list(result["axes"]) == ["sway"]
    assert len(result["axes"]["sway"]["points"]) == 5
    assert main([*argv, "--axes", "sway", "gravity"]) == 2
    assert "unknown axis gravity; available: detach_torsion, wind" in capsys.readouterr().err


def test_base_overrides_sit_under_every_point_and_set_what_the_axes_scale(tmp_path) -> None:
    wind = tuple(a for a in AXES if a.name == "wind")
    base = {"fruit": {"shoot_stiffness_n_m": 29.0}, "wind": {"mean_speed_m_s": 2.0}}
    result = run_sensitivity(
        tmp_path,
        trials=2,
        axes=wind,
        base_overrides=base,
        workers=1,
        config_fn=fake_config,
        trial_fn=fake_trial,
    )
    assert result["base_overrides"] == base
    gust = load_scene("orchard").wind.gust_speed_m_s
    assert result["axes"]["wind"]["nominal_x"] == pytest.approx(2.0 + gust)
    hard = result["axes"]["wind"]["points"][1]["overrides"]
    assert hard["fruit"] == {"shoot_stiffness_n_m": 29.0}
    assert hard["wind"]["mean_speed_m_s"] == pytest.approx(6.0)
    stored = json.loads((tmp_path / "wind" / "x3" / "summary.json").read_text())
    assert stored["config"]["overrides"] == hard
    title = sensitivity.plot_sensitivity(result).texts[0].get_text()
    assert title.endswith("--set fruit.shoot_stiffness_n_m=29.0 wind.mean_speed_m_s=2.0")


def test_cli_sensitivity_set_reaches_every_point(tmp_path: Path, monkeypatch, capsys) -> None:
    use_fake_trials(monkeypatch, sensitivity, "run_sensitivity")
    argv = ["experiment", "sensitivity", "--trials", "2", "--out", str(tmp_path), "--workers", "1"]
    assert main([*argv, "--axes", "wind", "--set", "fruit.shoot_stiffness_n_m=29"]) == 0
    result = json.loads((tmp_path / "sensitivity.json").read_text())
    assert all(
        p["overrides"]["fruit"] == {"shoot_stiffness_n_m": 29}
        for p in result["axes"]["wind"]["points"]
    )
    assert main([*argv, "--set", "fruit.stiffness=29"]) == 2
    assert "stiffness" in capsys.readouterr().err
