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
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    from .bench import add_bench_parser  # issue 7: fast batch integrator, sweeps, benchmark
    from .sweep import add_sweep_parser

    add_sweep_parser(sub)
    add_bench_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``impact``."""
    return run_cli(build_parser(), argv, "impact")


if __name__ == "__main__":
    sys.exit(main())
