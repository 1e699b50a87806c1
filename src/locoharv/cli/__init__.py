"""The ``locoharv`` command line: one module per command group, each owning its parser and
handlers; :mod:`locoharv.cli.app` builds the top-level parser and dispatches."""

from locoharv.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
