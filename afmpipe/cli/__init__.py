"""The ``afmpipe`` command: one module per subcommand, each thin (parse, call the API, print).

Subcommands, in pipeline order: ``ingest``, ``extract``, ``fit``, ``report``, ``run`` (all four in
one go), then ``info``, ``synth``, ``bench``, ``show`` (one curve as a PNG), ``export``
(CSV/XLSX) and ``study`` (the Kelvin test across the store's sessions). Each module holds ``NAME``,
``HELP``, ``DESCRIPTION``, ``add_arguments(parser)`` and
``main(args) -> exit code``; the shared options are defined once in :mod:`afmpipe.cli._options`.
A subcommand's options are added when it is used, so ``afmpipe --help`` imports neither numpy nor
xarray.

Exit codes (:mod:`afmpipe.core.console`): 0 success; 1 the run finished but some input was rejected;
2 an error stopped it. A data problem is one line on stderr (``--debug`` adds the traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Sequence

from ..core import __version__
from ..core.console import EXIT_ERROR, EXIT_OK, EXIT_REJECTED, run_cli
from . import _options, bench, export, extract, fit, info, ingest, report, run, show, study, synth

__all__ = ["main", "build_parser", "COMMANDS", "EXIT_OK", "EXIT_REJECTED", "EXIT_ERROR"]

#: The subcommands, in the order ``--help`` lists them.
COMMANDS = (ingest, extract, fit, report, run, info, synth, bench, show, export, study)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser; each subcommand sets ``func``. Its options are added on first use."""
    parser = argparse.ArgumentParser(
        prog="afmpipe",
        description="AFM force curves and RH logs -> pull-off forces, the humidity law, reports.",
    )
    parser.add_argument("--version", action="version", version=f"afmpipe {__version__}")
    _options.add_global_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_options.LazyParser)
    for cmd in COMMANDS:
        p = sub.add_parser(cmd.NAME, help=cmd.HELP, description=cmd.DESCRIPTION,
                           populate=_options.with_global_options(cmd.add_arguments))
        p.set_defaults(func=cmd.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``afmpipe``. afmpipe's own warnings (the old store layout read, ...) are printed as
    one ``afmpipe: warning:`` line each, like the run's other warnings."""
    with warnings.catch_warnings():
        original = warnings.showwarning
        here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

        def show(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, UserWarning) and os.path.abspath(filename).startswith(here):
                print(f"afmpipe: warning: {' '.join(str(message).split())}", file=sys.stderr)
            else:
                original(message, category, filename, lineno, file, line)

        warnings.showwarning = show
        return run_cli(build_parser(), argv, "afmpipe")


if __name__ == "__main__":
    sys.exit(main())
