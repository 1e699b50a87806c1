"""``locoharv dataset``: synthetic training data for the fruit detector, rendered by the twin."""

from __future__ import annotations

import argparse

from locoharv.cli.common import (
    Subparsers,
    check_out_dir,
    check_scenes,
    non_negative_int,
    positive_int,
    rich_console,
    use_offscreen_gl,
)

__all__ = ["add_parser", "cmd_dataset_generate"]


def add_parser(subparsers: Subparsers) -> None:
    """Add ``dataset generate``."""
    ds = subparsers.add_parser("dataset", help="synthetic training data from the twin")
    ds_sub = ds.add_subparsers(dest="dataset_command", metavar="SUBCOMMAND", required=True)
    p = ds_sub.add_parser("generate", help="render wrist-camera frames with YOLO-seg labels")
    p.add_argument("--scenes", default="orchard,lab", help="comma-separated scenes")
    p.add_argument("--images", type=positive_int, required=True, help="number of frames")
    p.add_argument("--seed", type=non_negative_int, default=0, help="dataset seed")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--workers", type=positive_int, default=2, help="parallel processes")
    p.set_defaults(func=cmd_dataset_generate)


def cmd_dataset_generate(args: argparse.Namespace) -> int:
    """Render ``--images`` labelled wrist-camera frames into an ultralytics dataset."""
    use_offscreen_gl()
    scenes = check_scenes(args.scenes)
    check_out_dir(args.out)
    from rich.progress import Progress

    from locoharv.experiments.dataset import generate_dataset

    console = rich_console()
    with Progress(console=console) as bar:
        task = bar.add_task(f"rendering {args.images} frames", total=args.images)
        summary = generate_dataset(
            scenes=scenes,
            images=args.images,
            seed=args.seed,
            out=args.out,
            workers=args.workers,
            progress=lambda done, total: bar.update(task, completed=done),
        )
    console.print(
        f"wrote {summary.images} images, {summary.instances} labelled fruit "
        f"in {summary.seconds:.0f} s; ultralytics data file: {summary.data_yaml}"
    )
    return 0
