"""``afmpipe run SESSION``: every quasi-static step, one atomic store write, the report."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK, EXIT_REJECTED
from . import _messages, _options

NAME = "run"
HELP = "every step on a session: ingest, pull-off, humidity law, store, report"
DESCRIPTION = (
    "Read SESSION, extract the pull-off forces, fit the humidity law, write all /quasi_static groups to "
    "the store in one atomic write (other groups are kept) and write the report. Takes the options of "
    "extract and fit. Prints the critical RH (fit and interval against the Kelvin prediction), the "
    "saturation force and the report's path. Exit code 1 if any input file was rejected."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``run``: its own, and those of ``extract`` and ``fit``."""
    _options.add_session(parser)
    _options.add_store(parser)
    _options.add_overwrite(parser)
    _options.add_replace(parser)
    parser.add_argument("--report", dest="report_dir", metavar="DIR",
                        help="report folder (default: report/ beside the store)")
    parser.add_argument("--no-report", dest="report", action="store_false", help="skip the report")
    _options.add_strict(parser)
    _options.add_scheduler(parser)
    _options.add_pulloff_options(parser)
    _options.add_law_options(parser)
    _options.add_quality_options(parser)


def main(args: argparse.Namespace) -> int:
    """Run the pipeline; one stderr line per rejected file; the headline on stdout."""
    from ..pipeline import run

    res = run(
        args.session,
        args.store,
        args.report_dir,
        **_options.pulloff_options(args),
        **_options.quality_options(args),
        strict=args.strict,
        scheduler=args.scheduler,
        fit_options=_options.law_options(args),
        report=args.report,
        on_reject=_messages.reject_printer(args),
        progress=args.progress,
        overwrite=args.overwrite, replace=args.replace,
    )
    _messages.warn(res.ingest.warnings.lines())
    print(f"session {res.ingest.curves.attrs.get('session', '')}: {res.ingest.n_curves} curves, "
          f"F_crit for {res.n_with_fcrit}, usable {res.n_usable}, {res.n_rejected} files rejected")
    print(str(res.law) if res.law is not None else f"humidity law not fitted: {res.law_error}")
    print(f"store:  {res.store}")
    if res.report is not None:
        print(f"report: {res.report}")
    return EXIT_REJECTED if res.n_rejected else EXIT_OK
