"""``afmpipe export``: the store's results as CSV files or an XLSX workbook."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK
from . import _options

NAME = "export"
HELP = "write the per-curve, per-plateau, law, verdict and provenance tables as CSV or XLSX"
DESCRIPTION = (
    "Write the store's tables (curves, plateaus, law parameters with intervals, verdicts, provenance) "
    "as one CSV file each into --csv DIR and/or as the sheets of one workbook --xlsx FILE (needs "
    "openpyxl: pip install 'afmpipe[export]'). SI units, named in the column headers."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``export``."""
    _options.add_store(parser, positional=True)
    _options.add_store_session(parser)
    parser.add_argument("--csv", metavar="DIR", help="folder for the CSV files (created)")
    parser.add_argument("--xlsx", metavar="FILE", help="the workbook to write")


def main(args: argparse.Namespace) -> int:
    """Write the tables, print each file written."""
    from ..core.errors import MetadataError
    from ..export import export

    if args.csv is None and args.xlsx is None:
        raise MetadataError("nothing to write", key="--csv/--xlsx", hint="give --csv DIR and/or --xlsx FILE")
    try:
        written = export(args.store, csv=args.csv, xlsx=args.xlsx, session=args.session_name)
    except ImportError as exc:
        raise MetadataError(str(exc), key="--xlsx") from None
    for path in [*written.get("csv", []), *([written["xlsx"]] if "xlsx" in written else [])]:
        print(path)
    return EXIT_OK
