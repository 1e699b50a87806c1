"""``locoharv experiment``: the paper's experiments (Table I, and the sensitivity sweeps)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from locoharv.cli.common import (
    Subparsers,
    add_run_options,
    add_set_option,
    check_out_dir,
    check_scene,
    harvest_kwargs,
    interrupted_runs,
    non_negative_int,
    positive_int,
    rate,
    rich_console,
    run_progress,
    scene_overrides,
    single_thread_blas,
    trial_progress,
    use_offscreen_gl,
)
from locoharv.errors import ConfigError

__all__ = ["add_parser", "cmd_experiment_paper", "cmd_experiment_sensitivity"]


def add_parser(subparsers: Subparsers) -> None:
    """Add ``experiment paper`` and ``experiment sensitivity``."""
    ex = subparsers.add_parser("experiment", help="the paper's experiments")
    ex_sub = ex.add_subparsers(dest="experiment_command", metavar="SUBCOMMAND", required=True)
    p = ex_sub.add_parser("paper", help="Table I: lab (mocap) and orchard (camera) success")
    p.add_argument("--trials", type=positive_int, default=10, help="trials per environment")
    p.add_argument("--seed", type=non_negative_int, default=0, help="run seed")
    p.add_argument("--out", default=None, help="output directory (runs/paper-SEED)")
    add_run_options(p)
    p.set_defaults(func=cmd_experiment_paper)
    p = ex_sub.add_parser(
        "sensitivity", help="success against each swept scene parameter (see --axes)"
    )
    p.add_argument("--trials", type=positive_int, default=10, help="trials per point")
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="run seed (the same at every point)",
    )
    p.add_argument("--scene", default="orchard", help="scene whose values are scaled")
    p.add_argument("--perception", choices=("mocap", "camera"), default="camera")
    p.add_argument("--out", default=None, help="output directory (runs/sensitivity-SEED)")
    p.add_argument(
        "--axes",
        nargs="+",
        default=None,
        metavar="AXIS",
        help="sweep only the axes named (default: all; an unknown name lists them)",
    )
    add_set_option(p, "at every point (the axes scale what it leaves)")
    add_run_options(p)
    p.set_defaults(func=cmd_experiment_sensitivity)


def cmd_experiment_paper(args: argparse.Namespace) -> int:
    """Table I: the lab (motion capture) and orchard (camera) single-attempt success."""
    use_offscreen_gl()
    single_thread_blas()
    out = check_out_dir(args.out or f"runs/paper-{args.seed}")
    from rich.table import Table

    from locoharv.experiments.paper import run_paper

    console = rich_console()
    try:
        with run_progress(console) as bar:
            rows = run_paper(
                out,
                args.trials,
                args.seed,
                progress=lambda env: trial_progress(bar, env),
                **harvest_kwargs(args),
            )
    except KeyboardInterrupt:
        return interrupted_runs(console, out)
    table = Table(
        title=f"Table I: single-attempt success (seed {args.seed})",
        caption="successes/trials = rate (Wilson 95 % interval, %)",
    )
    for col in ("environment", "twin", "paper", "median cycle \\[s]"):
        table.add_column(col, justify="left" if col == "environment" else "right")
    for row in rows:
        cycle = row["cycle_time_s"]["median"]
        table.add_row(
            row["environment"],
            rate(row),
            rate(row["paper"]),
            "–" if cycle is None else f"{cycle:.1f}",
        )
    console.print(table)
    console.print(f"wrote {out / 'table_i.json'} and a run folder per environment")
    return 0


def cmd_experiment_sensitivity(args: argparse.Namespace) -> int:
    """Success against each swept scene parameter, a run per point."""
    use_offscreen_gl()
    single_thread_blas()
    # Checked here too (run_sensitivity loads the scene before any point runs) so that a bad
    # scene or --set fails before the progress display starts, as in `harvest`.
    overrides = scene_overrides(args)
    check_scene(args.scene, overrides)
    out = check_out_dir(args.out or f"runs/sensitivity-{args.seed}")
    from locoharv.experiments import sensitivity

    console = rich_console()
    chosen: dict[str, Any] = {}
    if args.axes:
        names = [a.name for a in sensitivity.DEFAULT_AXES]
        unknown = [a for a in args.axes if a not in names]
        if unknown:
            raise ConfigError(f"unknown axis {', '.join(unknown)}; available: {', '.join(names)}")
        chosen["axes"] = tuple(a for a in sensitivity.DEFAULT_AXES if a.name in args.axes)
    try:
        with run_progress(console) as bar:
            result = sensitivity.run_sensitivity(
                out,
                args.trials,
                args.seed,
                scene=args.scene,
                perception=args.perception,
                base_overrides=overrides,
                progress=lambda point: trial_progress(bar, point),
                **chosen,
                **harvest_kwargs(args),
            )
    except KeyboardInterrupt:
        return interrupted_runs(console, out)
    _print_sensitivity(console, result, out)
    return 0


def _print_sensitivity(console: Any, result: Any, out: Path) -> None:
    from rich.table import Table

    for name, axis in result["axes"].items():
        table = Table(title=f"{name}: {axis['label']}")
        table.add_column("value", justify="right")
        table.add_column("success (Wilson 95 %)", justify="right")
        for point in axis["points"]:
            mark = " (scene)" if point["factor"] == 1.0 else ""
            table.add_row(f"{point['x']:.3g}{mark}", rate(point))
        console.print(table)
    for name, reason in result.get("skipped", {}).items():
        console.print(f"[yellow]skipped[/yellow] {name}: {reason}")
    console.print(f"wrote {out / 'sensitivity.json'} and {out / 'sensitivity.png'}")
