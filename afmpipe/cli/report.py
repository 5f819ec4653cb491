"""``afmpipe report``: the HTML report of the store's quasi-static groups."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK
from . import _options

NAME = "report"
HELP = "write the HTML report (figures embedded), its PNGs and a JSON summary"
DESCRIPTION = "Write report.html, the PNGs and summary.json from the store; prints the report's path."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``report``."""
    _options.add_store(parser)
    _options.add_store_session(parser)
    parser.add_argument("--out", metavar="DIR", help="report folder (default: report/ beside the store)")


def main(args: argparse.Namespace) -> int:
    """Write the report, print its path."""
    from ..pipeline import report

    print(report(args.store, args.out, session=args.session_name).html)
    return EXIT_OK
