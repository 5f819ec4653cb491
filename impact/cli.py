"""The ``impact`` command: parse, call the API, print."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from afmpipe.cli import run_cli

from . import __version__


def build_parser() -> argparse.ArgumentParser:
    """The argument parser; each subcommand sets ``func``."""
    parser = argparse.ArgumentParser(
        prog="impact",
        description="Dynamic model of a particle striking a wet wall: simulate, sweep, benchmark.",
    )
    parser.add_argument("--version", action="version", version=f"impact {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``impact``."""
    return run_cli(build_parser(), argv, "impact")


if __name__ == "__main__":
    sys.exit(main())
