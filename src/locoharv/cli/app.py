"""The top-level ``locoharv`` parser and its dispatch to the command groups.

Commands import what they need when they run, so ``locoharv --help`` is instant and optional
extras are only needed by the commands that use them. Every command checks its input before it
starts work; a :class:`~locoharv.errors.LocoHarvError` ends in one ``error:`` line on stderr and
exit status 2, while any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable, Sequence

from locoharv import __version__
from locoharv.cli import (
    bench,
    console,
    dataset,
    detector,
    emulate,
    experiment,
    harvest,
    perceive,
    plan,
    twin,
)
from locoharv.cli import eval as eval_group
from locoharv.cli.common import INTERRUPTED, USAGE_ERROR, print_error, rich_console
from locoharv.errors import LocoHarvError

__all__ = ["build_parser", "main"]

# The command groups in the order ``locoharv --help`` lists them.
_GROUPS = (
    twin,
    plan,
    perceive,
    dataset,
    detector,
    eval_group,
    harvest,
    experiment,
    emulate,
    console,
    bench,
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``locoharv`` (exposed for tests and docs)."""
    parser = argparse.ArgumentParser(
        prog="locoharv",
        description="LocoHarv: tri-manual fruit harvesting on a quadruped (twin, planner, "
        "perception, mission).",
    )
    parser.add_argument("--version", action="version", version=f"locoharv {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-v info, -vv debug)"
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for group in _GROUPS:
        group.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``locoharv`` console script; returns the exit status.

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Returns:
        0 on success, 2 for refused input (argparse's usage errors and any
        :class:`~locoharv.errors.LocoHarvError`), 130 after Ctrl-C.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error argparse has printed
        if exc.code is None or isinstance(exc.code, int):
            return exc.code or 0
        return USAGE_ERROR
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except LocoHarvError as exc:
        print_error(str(exc))
        return USAGE_ERROR
    except KeyboardInterrupt:
        rich_console().print("[yellow]interrupted[/]")
        return INTERRUPTED
