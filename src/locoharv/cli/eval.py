"""``locoharv eval``: the detector's and the pose pipeline's accuracy on fresh twin frames."""

from __future__ import annotations

import argparse

from locoharv.cli.common import (
    Subparsers,
    check_out_file,
    check_scenes,
    load_detector,
    non_negative_int,
    positive_int,
    rich_console,
    single_thread_blas,
    use_offscreen_gl,
    write_json,
)

__all__ = ["add_parser", "cmd_eval_perception"]


def add_parser(subparsers: Subparsers) -> None:
    """Add ``eval perception``."""
    ev = subparsers.add_parser("eval", help="evaluations")
    ev_sub = ev.add_subparsers(dest="eval_command", metavar="SUBCOMMAND", required=True)
    p = ev_sub.add_parser("perception", help="detector + pose accuracy on fresh twin frames")
    p.add_argument("--images", type=positive_int, default=200, help="frames to evaluate")
    p.add_argument(
        "--seed", type=non_negative_int, default=123, help="seed (never a training seed)"
    )
    p.add_argument("--scenes", default="orchard,lab", help="comma-separated scenes")
    p.add_argument("--model", help="YOLOv8-seg ONNX model (default: the shipped one)")
    p.add_argument(
        "--oracle",
        action="store_true",
        help="use the twin's true masks instead of a detector (pose pipeline only)",
    )
    p.add_argument("--json", metavar="FILE", help="write the results as JSON (- = stdout)")
    p.set_defaults(func=cmd_eval_perception)


def cmd_eval_perception(args: argparse.Namespace) -> int:
    """Score the detector's masks and the estimated fruit poses against the twin's truth."""
    single_thread_blas()
    use_offscreen_gl()
    scenes = check_scenes(args.scenes)
    check_out_file(args.json, "--json")
    from rich.progress import Progress
    from rich.table import Table

    from locoharv.experiments.eval_perception import evaluate_perception

    detector = load_detector(args.model, oracle=args.oracle)
    console = rich_console()
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("evaluating", total=args.images)
        result = evaluate_perception(
            detector,
            images=args.images,
            seed=args.seed,
            scenes=scenes,
            progress=lambda i, n: bar.update(task, completed=i),
        )
    result["detector"] = "oracle (true masks)" if args.oracle else str(args.model or "shipped")
    if args.json:
        write_json(args.json, result)
    table = Table(title=f"eval perception ({args.images} frames, seed {args.seed})")
    for col in ("metric", "value", "goal"):
        table.add_column(col, justify="left" if col == "metric" else "right")
    table.add_row("mask mAP50 (target fruit)", f"{result['mask_map50']:.3f}", ">= 0.95")
    table.add_row("mask mAP50-95 (target fruit)", f"{result['mask_map50_95']:.3f}", "")
    table.add_row("recall (target fruit)", f"{result['recall']:.3f}", ">= 0.95")
    for label, key in (
        ("all fruit but tiny or cut: mAP50 / recall", "all_fruit"),
        ("target fruit + border-cut ones: mAP50 / recall", "target_fruit_with_border_cut"),
    ):
        sub = result[key]
        table.add_row(label, f"{sub['mask_map50']:.3f} / {sub['recall']:.3f}", "")
    pe, ae = result["position_error_mm"], result["axis_error_deg"]
    table.add_row(
        "position error median / p90 [mm]", f"{pe['median']:.1f} / {pe['p90']:.1f}", "<= 5 / <= 15"
    )
    table.add_row("long-axis error median [deg]", f"{ae['median']:.1f}", "<= 10")
    pc = result["paper_centroid_error_mm"]
    table.add_row(
        "paper's plain centroid median / p90 [mm]", f"{pc['median']:.1f} / {pc['p90']:.1f}", ""
    )
    table.add_row(
        "target fruit (0.3-1.0 m, >= 50 % visible, not cut) / poses scored",
        f"{result['truth_instances']} / {result['fruit_evaluated']}",
        "",
    )
    console.print(table)
    return 0
