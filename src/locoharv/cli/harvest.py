"""``locoharv harvest``: harvest trials in the twin (the main job), or one harvest on the robot."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from locoharv.cli import common
from locoharv.errors import ConfigError

__all__ = ["add_parser", "cmd_harvest", "cmd_harvest_hardware"]


def add_parser(subparsers: common.Subparsers) -> None:
    """Add ``harvest``."""
    p = subparsers.add_parser("harvest", help="run harvest trials in the twin (the main job)")
    common.add_scene_option(p, help="scene name or YAML path (lab, orchard)")
    common.add_perception_option(p, help="target pose from motion capture or from the wrist camera")
    common.add_trials_option(p, "number of trials")
    common.add_seed_option(p, "run seed (trial seeds derive from it)")
    p.add_argument(
        "--attempts", type=common.positive_int, default=1, help="attempts per fruit (paper: 1)"
    )
    p.add_argument("--out", default=None, help="output directory (runs/harvest-SCENE-SEED)")
    p.add_argument(
        "--world",
        choices=("twin", "sensed"),
        default=None,
        help="the planner's world: the robot's camera and LiDAR map behind the truth firewall "
        "(sensed: the default for camera perception), or the twin's state (twin: the default "
        "for mocap)",
    )
    common.add_detector_model_option(p)
    common.add_set_option(p, "for every trial")
    common.add_run_options(p)
    _add_hardware_options(p)
    p.set_defaults(func=cmd_harvest)


def _add_hardware_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend", choices=("sim", "hardware"), default="sim", help="the twin, or the robot"
    )
    p.add_argument("--robot-config", help="robot YAML (hardware; examples/robot-emulated.yaml)")
    p.add_argument("--target", help="hardware: fruit position X,Y,Z in the body frame [m]")
    p.add_argument("--dry-run", action="store_true", help="hardware: log commands, send none")


def _print_harvest(console: Any, summary: Any, out: Path) -> None:
    cfg = summary["config"]
    table = common.results_table(
        f"harvest: {cfg.get('scene')} / {cfg.get('perception')}, seed {cfg['seed']}",
        ("metric", "value"),
    )
    table.add_row("success, strict (Wilson 95 %)", common.rate(summary))
    for code, count in summary["outcomes"].items():
        table.add_row(f"  {code}", str(count))
    table.add_row("success, lenient (before issue 17)", common.rate(summary["lenient"]))
    modes = summary["detach_modes"]["target"]["detached"]
    table.add_row("target detached by", ", ".join(f"{m} {c}" for m, c in modes.items()))
    collateral = summary["collateral"]
    table.add_row(
        "collateral: trials / fruit off / peduncles torn",
        f"{collateral['trials']} / {collateral['fruit_detached']} / "
        f"{collateral['peduncles_broken']}",
    )
    cycle = summary["cycle_time_s"]
    if cycle["median"] is not None:
        table.add_row(
            "cycle time median / p90 \\[s]", f"{cycle['median']:.1f} / {cycle['p90']:.1f}"
        )
    if summary["attempts_per_success"] is not None:
        table.add_row("attempts per success", f"{summary['attempts_per_success']:.2f}")
    if summary["real_time_factor"] is not None:
        table.add_row("real-time factor", f"{summary['real_time_factor']:.2f}x")
    console.print(table)
    detector = summary.get("detector")
    if isinstance(detector, dict):
        sha = detector["sha256"]
        console.print(f"detector: {detector['model']}" + (f" (sha256 {sha[:12]})" if sha else ""))
    console.print(f"wrote {out / 'summary.json'}, {out / 'report.html'}, trials/ and episodes/")


def _interrupted(console: Any, out: Path) -> int:
    summary = json.loads((out / "summary.json").read_text())
    console.print(
        f"[yellow]interrupted:[/] kept {summary['trials']} of {summary['trials_planned']} "
        f"trials in {out}; run the same command with --resume to finish"
    )
    return common.INTERRUPTED


def cmd_harvest(args: argparse.Namespace) -> int:
    """Run ``--trials`` harvest trials in the twin (or one on the robot with ``--backend``)."""
    if args.backend == "hardware":
        return cmd_harvest_hardware(args)
    common.use_offscreen_gl()
    common.single_thread_blas()
    # The scene, with every --set override, loads here once: a wrong name, file or field fails
    # now, with the field named, rather than in every trial.
    overrides = common.scene_overrides(args)
    common.check_scene(args.scene, overrides)
    name = Path(args.scene).stem if args.scene.endswith((".yaml", ".yml")) else args.scene
    out = common.check_out_dir(args.out or f"runs/harvest-{name}-{args.seed}")
    # The detector loads now (camera): a missing or corrupt model is refused, never replaced.
    common.check_detector_model(args.detector_model, args.perception)
    from locoharv.experiments.harvest import run_harvest, trial_config

    options = {"detector_model": args.detector_model} if args.detector_model else {}
    if args.world is not None:
        options["world"] = args.world
    config = trial_config(args.scene, args.perception, args.attempts, overrides, **options)
    console = common.rich_console()
    try:
        with common.trial_progress(console) as progress:
            run = run_harvest(
                config,
                args.trials,
                args.seed,
                out,
                progress=progress(f"{args.scene} / {args.perception}"),
                **common.harvest_kwargs(args),
            )
    except KeyboardInterrupt:
        return _interrupted(console, out)
    _print_harvest(console, run.summary, out)
    return 0


def cmd_harvest_hardware(args: argparse.Namespace) -> int:
    """One harvest of the fruit at ``--target`` with the robot of ``--robot-config``."""
    if not args.robot_config or not args.target:
        raise ConfigError("--backend hardware needs --robot-config FILE and --target X,Y,Z")
    if args.set:
        raise ConfigError("--set overrides the twin's scene; the hardware backend has none")
    try:
        target = [float(v) for v in args.target.split(",")]
    except ValueError:
        target = []
    if len(target) != 3:
        raise ConfigError(f"--target {args.target!r}: expected X,Y,Z in metres, e.g. 1.0,0,0.3")
    common.check_input_file(args.robot_config, "--robot-config")
    out = common.check_out_dir(args.out or "runs/harvest-hardware")
    from locoharv.experiments.hardware_harvest import run_hardware_harvest

    summary = run_hardware_harvest(args.robot_config, target, out, dry_run=args.dry_run)
    console = common.rich_console()
    outcome = ", ".join(summary["outcomes"]) or "none"
    mode = "dry run: nothing sent" if args.dry_run else "commands sent"
    console.print(f"harvest on {args.robot_config} ({mode}): {outcome}")
    console.print(f"wrote {out / 'commands.jsonl'} and {out / 'mission.json'}")
    return 0
