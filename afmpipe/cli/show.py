"""``afmpipe show``: one curve of the store as a PNG."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK
from . import _options

NAME = "show"
HELP = "draw one curve of the store as a PNG"
DESCRIPTION = (
    "Draw one curve (FILE[:INDEX], as the report's gallery titles it: the file as stored and the "
    "curve's index in it) with its baseline, detachment point and deepest attached level; prints the "
    "PNG's path."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``show``."""
    _options.add_store(parser, positional=True)
    parser.add_argument(
        "curve",
        metavar="FILE[:INDEX]",
        help="the curve's file (or a unique ending of it) and its index in the file",
    )
    _options.add_store_session(parser)
    parser.add_argument("--out", metavar="PNG", help="the PNG to write (default: <file>_<index>.png here)")


def main(args: argparse.Namespace) -> int:
    """Draw the curve, write the PNG, print its path."""
    from pathlib import Path

    from ..core.errors import DataError
    from ..plotting import parse_curve_spec, plot_curve
    from ..reporting.figures import save_png

    file, index = parse_curve_spec(args.curve)
    try:
        fig = plot_curve(args.store, file, index, session=args.session_name)
    except KeyError as exc:
        raise DataError(str(exc.args[0]), path=args.store, key=args.curve) from None
    out = Path(args.out) if args.out else Path(f"{Path(file).name}_{index if index is not None else 0}.png")
    save_png(fig, out)
    print(out)
    return EXIT_OK
