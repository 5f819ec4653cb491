"""``afmpipe run SESSION [--store PATH] [--report DIR] [--scheduler S]`` (heavy imports on run)."""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_run_parser", "cmd_run"]


def add_run_parser(sub) -> argparse.ArgumentParser:
    """Register the ``run`` subcommand on an ``add_subparsers`` object."""
    from .humidity import LOSSES, MODELS
    from .pipeline import DEFAULT_STORE

    p = sub.add_parser(
        "run",
        help="every step on a session: ingest, pull-off, humidity law, store, report",
        description="Read SESSION, extract the pull-off forces, fit the humidity law, write all "
        "/quasi_static groups to the store in one atomic write (other groups are kept) and write the "
        "report. Prints the critical RH (fit and interval against the Kelvin prediction), the "
        "saturation force and the report's path. Exit code 1 if any input file was rejected.",
    )
    p.add_argument("session", help="session folder (holding session.toml) or the manifest itself")
    p.add_argument("--store", default=str(DEFAULT_STORE), help="store file (default: %(default)s)")
    p.add_argument("--report", dest="report_dir", help="report folder (default: report/ beside the store)")
    p.add_argument("--no-report", dest="report", action="store_false", help="skip the report")
    p.add_argument("--method", default=None, help="pull-off method (default: the library's default)")
    p.add_argument("--model", default="auto", choices=["auto", *MODELS],
                   help="humidity-law model (default: chosen by BIC)")
    p.add_argument("--loss", default="linear", choices=list(LOSSES),
                   help="fit loss; soft_l1/huber/cauchy resist outliers")
    p.add_argument("--scheduler",
                   help='run the pull-off extraction on Dask: "local:N" or a scheduler address')
    p.add_argument("--strict", action="store_true",
                   help="stop at the first rejected file (exit 2, the store is left as it was)")
    p.set_defaults(func=cmd_run)
    return p


def cmd_run(args: argparse.Namespace) -> int:
    """Run the pipeline; one stderr line per rejected file; the headline on stdout."""
    import numpy as np

    from .cli import EXIT_OK, EXIT_REJECTED
    from .ingest_cli import reject_printer
    from .pipeline import run
    from .pulloff import DEFAULT_METHOD

    res = run(
        args.session,
        args.store,
        args.report_dir,
        method=args.method or DEFAULT_METHOD,
        strict=args.strict,
        scheduler=args.scheduler,
        fit_options={"model": args.model, "loss": args.loss},
        report=args.report,
        on_reject=reject_printer(args),
    )
    for note in res.ingest.warnings:
        print(f"afmpipe: warning: {' '.join(note.split())}", file=sys.stderr)
    n = res.curves.sizes.get("curve", 0)
    ok = int(np.isfinite(res.curves["f_crit"].values).sum()) if n else 0
    print(f"session {res.ingest.curves.attrs.get('session', '')}: {n} curves, F_crit for {ok}, "
          f"{res.n_rejected} files rejected")
    if res.law is not None:
        print(str(res.law))
    else:
        print(f"humidity law not fitted: {res.law_error}")
    print(f"store:  {res.store}")
    if res.report is not None:
        print(f"report: {res.report}")
    return EXIT_REJECTED if res.n_rejected else EXIT_OK

