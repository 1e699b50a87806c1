"""``locoharv harvest``: harvest trials in the twin (the main job), or one harvest on the robot."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
from pathlib import Path
from typing import Any

from locoharv.cli import common
from locoharv.errors import ConfigError

__all__ = [
    "FRUITS_CHOICES",
    "METHOD_CHOICES",
    "ORDER_CHOICES",
    "SCHEDULE_CHOICES",
    "add_parser",
    "cmd_harvest",
    "cmd_harvest_hardware",
]

# The harvesting methods (``mission.config.METHODS``, which the parser cannot import: the
# mission package loads the planner): this project's, and the paper's own.
METHOD_CHOICES = ("locoharv", "paper")
# How the harvest sequence's motions run (``mission.config.SCHEDULES``).
SCHEDULE_CHOICES = ("overlap", "sequential")
# What a trial harvests (``experiments.trial.FRUITS_CHOICES``): the fruit the operator chose,
# or the tree and then the row (``mission.row``).
FRUITS_CHOICES = ("one", "all")
# The order of a stance's targets (``MissionConfig.order``) the command offers: nearest the
# base, or lowest first (docs/mission.md, "A whole tree, then the row", says why).
ORDER_CHOICES = ("nearest", "lowest")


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
    p.add_argument(
        "--method",
        choices=METHOD_CHOICES,
        default="locoharv",
        help="the harvesting method: this project's (locoharv: corrected centre, IK-checked "
        "workspace, re-location after the pinch, pinch re-check), or the paper's (paper: plain "
        "centroid and OBB axis, the ideal-pose gate alone, none of the rest, a single attempt; "
        "docs/mission.md, Methods)",
    )
    p.add_argument(
        "--schedule",
        choices=SCHEDULE_CHOICES,
        default="overlap",
        help="how the harvest sequence's motions run: overlap (the arms' unfold, retract and "
        "fold together where their paths keep apart, corrections only where a step's end must "
        "be exact) or sequential (one after another, every motion corrected: the schedule "
        "before 2026-12-22); docs/planning.md, The schedule",
    )
    _add_fruits_options(p)
    common.add_detector_model_option(p)
    common.add_set_option(p, "for every trial")
    common.add_run_options(p)
    _add_recording_options(p)
    _add_hardware_options(p)
    p.set_defaults(func=cmd_harvest)


def _add_fruits_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--fruits",
        choices=FRUITS_CHOICES,
        default="one",
        help="one: the fruit the operator chooses (the paper's trial); all: every fruit the "
        "robot can see and reach from each stance, then the operator moves along the row "
        "(summary: fruit_per_hour, pick_efficiency, collateral_per_fruit, time_split_s)",
    )
    p.add_argument(
        "--order",
        choices=ORDER_CHOICES,
        default="nearest",
        help="--fruits all: the order of a stance's targets after the operator's choice: "
        "nearest the base, or lowest first (the cage rises from below, so a lower fruit is "
        "out of its way before it goes for a higher one)",
    )
    p.add_argument(
        "--max-stances",
        type=common.positive_int,
        default=None,
        metavar="N",
        help="--fruits all: stances (the operator's looks) per trial, at most (default 12)",
    )


def _check_fruits(args: argparse.Namespace) -> None:
    """``--order`` and ``--max-stances`` belong to ``--fruits all``, in the twin."""
    if args.fruits == "one":
        if args.order != "nearest":
            raise ConfigError(
                f"--order {args.order} orders a stance's several targets: it needs --fruits all"
            )
        if args.max_stances is not None:
            raise ConfigError("--max-stances bounds the walk along the row: it needs --fruits all")
    elif args.backend != "sim":
        raise ConfigError("--fruits all runs in the twin only (--backend sim)")


def _fruits_config(config: Any, args: argparse.Namespace) -> Any:
    """``config`` with ``--fruits``, ``--order`` and ``--max-stances`` (unchanged for one)."""
    if args.fruits == "one":
        return config
    row = config.row
    if args.max_stances is not None:
        row = dataclasses.replace(row, max_stances=args.max_stances)
    mission = dataclasses.replace(config.mission, order=args.order)
    return dataclasses.replace(config, fruits="all", row=row, mission=mission)


def _add_recording_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--episodes",
        choices=("ros2", "json"),
        default="ros2",
        help="episode encoding: ROS 2 messages (CDR; rosbag2, rosbags, Foxglove) or the "
        "project's JSON schemas (Foxglove); docs/recording.md",
    )
    p.add_argument(
        "--capture-hz",
        type=common.positive_float,
        default=None,
        metavar="HZ",
        help="put camera frames and LiDAR scans in the episodes: at every mission state change "
        "and HZ times a second between (default: none; about 1 MB a capture)",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="serve the episode's channels to Foxglove while the trials run (Foxglove "
        "WebSocket on 127.0.0.1; the trials run one at a time in this process, --workers 1)",
    )
    p.add_argument(
        "--live-port", type=common.port, default=8765, help="--live's port (default 8765)"
    )


def _add_hardware_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend", choices=("sim", "hardware"), default="sim", help="the twin, or the robot"
    )
    p.add_argument("--robot-config", help="robot YAML (hardware; examples/robot-emulated.yaml)")
    p.add_argument("--target", help="hardware: fruit position X,Y,Z in the body frame [m]")
    p.add_argument("--dry-run", action="store_true", help="hardware: log commands, send none")


def _print_harvest(console: Any, summary: Any, out: Path) -> None:
    cfg = summary["config"]
    method = f" / {cfg['method']}" if cfg.get("method") else ""
    table = common.results_table(
        f"harvest: {cfg.get('scene')} / {cfg.get('perception')}{method}, seed {cfg['seed']}",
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
    # The cycle over its physical bound (experiments.cycle_bound); older summaries lack it.
    over = (summary.get("cycle_over_bound") or {}).get("median")
    if over is not None:
        table.add_row("cycle / bound (median)", f"{over:.2f}")
    if summary["attempts_per_success"] is not None:
        table.add_row("attempts per success", f"{summary['attempts_per_success']:.2f}")
    if summary["real_time_factor"] is not None:
        table.add_row("real-time factor", f"{summary['real_time_factor']:.2f}x")
    if summary.get("trials_per_cpu_hour") is not None:
        table.add_row("trials per CPU-hour", f"{summary['trials_per_cpu_hour']:.0f}")
    _fruit_rows(table, summary)
    # Trials run again because their worker process died (experiments.harvest.TRIAL_RERUNS);
    # a summary written before the count existed has none.
    table.add_row("re-runs after a lost worker", str(summary.get("reruns", 0)))
    console.print(table)
    detector = summary.get("detector")
    if isinstance(detector, dict):
        sha = detector["sha256"]
        console.print(f"detector: {detector['model']}" + (f" (sha256 {sha[:12]})" if sha else ""))
    console.print(f"wrote {out / 'summary.json'}, {out / 'report.html'}, trials/ and episodes/")


def _fruit_rows(table: Any, summary: Any) -> None:
    """The productivity rows (``experiments.productivity``), where the summary has them."""
    per_hour = summary.get("fruit_per_hour")
    if per_hour is None:
        return
    table.add_row("fruit per hour (simulated time)", f"{per_hour:.0f}")
    efficiency = summary.get("pick_efficiency") or {}
    if efficiency.get("reachable") is not None:
        table.add_row(
            "pick efficiency: of reachable / of all",
            f"{efficiency['reachable']:.2f} / {efficiency['all']:.2f}",
        )
    damage = summary.get("collateral_per_fruit")
    if damage is not None:
        table.add_row("fruit damaged per fruit harvested", f"{damage:.3f}")
    split = summary.get("time_split_s")
    if split:
        table.add_row("time: " + " / ".join(split), " / ".join(f"{v:.0f}" for v in split.values()))


def _interrupted(console: Any, out: Path) -> int:
    summary = json.loads((out / "summary.json").read_text())
    console.print(
        f"[yellow]interrupted:[/] kept {summary['trials']} of {summary['trials_planned']} "
        f"trials in {out}; run the same command with --resume to finish"
    )
    return common.INTERRUPTED


def cmd_harvest(args: argparse.Namespace) -> int:
    """Run ``--trials`` harvest trials in the twin (or one on the robot with ``--backend``)."""
    if args.method == "paper" and args.attempts != 1:
        raise ConfigError(
            f"--method paper makes the paper's single attempt; got --attempts {args.attempts}"
        )
    if args.live and (args.backend != "sim" or args.workers not in (None, 1)
                      or args.executor != "process"):  # fmt: skip
        raise ConfigError(
            "--live serves the twin's trials run in this process: --backend sim, --workers 1, "
            "--executor process"
        )
    _check_fruits(args)
    if args.backend == "hardware":
        if args.method != "locoharv":
            raise ConfigError(
                f"--method {args.method} runs in the twin only; the hardware harvest runs locoharv"
            )
        if args.schedule != "overlap":
            raise ConfigError(
                f"--schedule {args.schedule} runs in the twin only; the hardware harvest runs "
                "the overlap schedule"
            )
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
    from locoharv.experiments.harvest import trial_config

    options = {"detector_model": args.detector_model} if args.detector_model else {}
    if args.world is not None:
        options["world"] = args.world
    if args.method != "locoharv":  # TrialConfig's default otherwise
        options["method"] = args.method
    config = trial_config(args.scene, args.perception, args.attempts, overrides, **options)
    config = _fruits_config(config, args)
    if args.schedule != "overlap":
        mission = dataclasses.replace(config.mission, schedule=args.schedule)
        config = dataclasses.replace(config, mission=mission)
    if args.capture_hz is not None:
        config = dataclasses.replace(config, capture_hz=args.capture_hz)
    console = common.rich_console()
    kwargs: dict[str, Any] = {**common.harvest_kwargs(args), "episode_encoding": args.episodes}
    with contextlib.ExitStack() as stack:
        if args.live:
            from locoharv.experiments.live import LiveView, live_trial

            view = stack.enter_context(LiveView(port=args.live_port))
            console.print(f"live view: open {view.url} in Foxglove (Foxglove WebSocket)")
            kwargs.update(workers=1, trial_fn=live_trial(view))
        label = f"{args.scene} / {args.perception} / {args.method}"
        if args.fruits == "all":
            label += f" / all fruit, {args.order} first"
        if args.schedule != "overlap":
            label += f" / {args.schedule}"
        return _run_trials(console, config, args, out, label, kwargs)


def _run_trials(
    console: Any, config: Any, args: argparse.Namespace, out: Path, label: str,
    kwargs: dict[str, Any],
) -> int:  # fmt: skip
    """``run_harvest`` with a progress bar, the summary table at the end, and Ctrl-C's message
    (the finished trials kept)."""
    from locoharv.experiments.harvest import run_harvest

    try:
        with common.trial_progress(console) as progress:
            run = run_harvest(
                config, args.trials, args.seed, out, progress=progress(label), **kwargs
            )
    except KeyboardInterrupt:
        return _interrupted(console, out)
    _print_harvest(console, run.summary, out)
    return 0


def cmd_harvest_hardware(args: argparse.Namespace) -> int:
    """The mission on the robot of ``--robot-config``: vision-assisted (the default), or at the
    fruit of ``--target``. Against the SITL rig (the config names ``sitl``), ``--trials N
    --seed S`` run the trials and write the sim backend's run folder and ``summary.json``."""
    if not args.robot_config:
        raise ConfigError(
            "--backend hardware needs --robot-config FILE (examples/robot-emulated.yaml: the "
            "SITL rig of `locoharv emulate --twin`)"
        )
    if args.set:
        raise ConfigError("--set overrides the twin's scene; the hardware backend has none")
    common.check_input_file(args.robot_config, "--robot-config")
    if args.target is not None:
        return _harvest_at_target(args)
    from locoharv.drivers.hardware import load_robot_config

    robot_config = load_robot_config(args.robot_config)
    if robot_config.sitl is None:
        if args.trials != 1:
            raise ConfigError(
                "--trials needs the SITL rig (the robot config's `sitl:`); on the robot, one "
                "harvest at a time"
            )
        return _harvest_at_target(args)
    if args.dry_run:
        raise ConfigError("--dry-run is for one harvest (with or without --target), not trials")
    if args.workers not in (None, 1) or args.executor != "process":
        raise ConfigError("the SITL rig plays one trial at a time: --workers 1, no Ray")
    common.check_detector_model(args.detector_model, "camera")
    from locoharv.sitl.control import SitlClient
    from locoharv.sitl.trial import SitlTrialConfig, run_sitl_trial

    rig = SitlClient(robot_config.sitl).status()
    scene = str(rig["scene"])
    out = common.check_out_dir(args.out or f"runs/harvest-hardware-{scene}-{args.seed}")
    config = SitlTrialConfig(
        robot_config=str(Path(args.robot_config).resolve()),
        scene=scene,
        attempts=args.attempts,
        detector_model=args.detector_model,
    )
    console = common.rich_console()
    kwargs: dict[str, Any] = {
        **common.harvest_kwargs(args),
        "workers": 1,
        "trial_fn": run_sitl_trial,
        "episode_encoding": args.episodes,
    }
    return _run_trials(console, config, args, out, f"SITL {scene} / camera", kwargs)


def _harvest_at_target(args: argparse.Namespace) -> int:
    """One harvest: of the fruit at ``--target`` (body frame), or vision-assisted."""
    target = None
    if args.target is not None:
        try:
            target = [float(v) for v in args.target.split(",")]
        except ValueError:
            target = []
        if len(target) != 3:
            raise ConfigError(f"--target {args.target!r}: expected X,Y,Z in metres, e.g. 1.0,0,0.3")
    out = common.check_out_dir(args.out or "runs/harvest-hardware")
    from locoharv.experiments.hardware_harvest import run_hardware_harvest

    summary = run_hardware_harvest(args.robot_config, target, out, dry_run=args.dry_run)
    console = common.rich_console()
    outcome = ", ".join(summary["outcomes"]) or "none"
    mode = "dry run: nothing sent" if args.dry_run else "commands sent"
    console.print(f"harvest on {args.robot_config} ({mode}): {outcome}")
    console.print(f"wrote {out / 'commands.jsonl'} and {out / 'mission.json'}")
    return 0
