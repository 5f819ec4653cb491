"""``afmpipe bench pulloff|ingest``: the benchmarks of :mod:`afmpipe.bench`, printed as tables."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK
from . import _options

NAME = "bench"
HELP = "benchmarks (speed against error): pulloff, ingest, scale"
DESCRIPTION = "Benchmarks that print tables and write them to a folder (processed/ by default)."


def _add_out(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="processed", metavar="DIR",
                        help="folder for the tables (default: %(default)s)")


def _pulloff_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print JSON (ratio under ratio_to_numpy_pass)")
    parser.add_argument("--quick", action="store_true", help="fewer curves per point (a smoke run)")
    _add_out(parser)


def _ingest_arguments(parser: argparse.ArgumentParser) -> None:
    from ..bench.ingest import DEFAULT_REAL_DATA

    parser.add_argument("--real-data", default=str(DEFAULT_REAL_DATA), metavar="DIR",
                        help="folder of real files from other labs (default: %(default)s); absent files are "
                             "left out")
    parser.add_argument("--repeat", type=int, default=7, metavar="N",
                        help="alternating runs per file, the best kept (default: %(default)s)")
    _add_out(parser)


def _scale_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="a smoke size (2 sessions x 30 curves)")
    parser.add_argument("--sessions", type=int, metavar="N", help="sessions (default: 10)")
    parser.add_argument("--curves", type=int, metavar="N", help="curves per session (default: 10000)")
    parser.add_argument("--samples", type=int, metavar="N", help="samples a segment (default: 1024)")
    _add_out(parser)


def _run_scale(args: argparse.Namespace) -> int:
    from ..bench import scale

    size = dict(scale.QUICK if args.quick else scale.FULL)
    given = {"n_sessions": args.sessions, "n_curves": args.curves, "n_samples": args.samples}
    size.update({k: v for k, v in given.items() if v is not None})
    scale.main(out_dir=args.out, **size)
    return EXIT_OK


def _run_pulloff(args: argparse.Namespace) -> int:
    from ..bench import pulloff

    pulloff.main(json_out=args.json, out_dir=args.out, **(pulloff.QUICK if args.quick else {}))
    return EXIT_OK


def _run_ingest(args: argparse.Namespace) -> int:
    from ..bench import ingest

    ingest.main(real_data=args.real_data, repeat=args.repeat, out_dir=args.out)
    return EXIT_OK


#: benchmark -> (help, description, arguments, runner)
BENCHMARKS = {
    "pulloff": (
        "error of the pull-off methods against S/N, and their speed",
        "Error (median, p95, bias) of each pull-off method against S/N (3..1000) for each curve shape "
        "(clean, tilt+drift, multi, tether, narrow_dip, slow_recovery, quantised, no_contact), with the "
        "fractions flagged and usable, and the time on a 10^4 x 2048 force map against one NumPy pass "
        "(force.min(axis=1)) and against a per-curve Python loop; writes bench_pulloff.{txt,json}.",
        _pulloff_arguments,
        _run_pulloff,
    ),
    "ingest": (
        "the readers' speed against afmformats and pandas alone",
        "Each reader against the plain library call a user would write on the same files: "
        "afmformats.load_data for the binary formats (target <= 1.2x), pandas.read_csv of the numeric "
        "block for text (<= 1.3x below 10k points, <= 1.2x above); writes bench_ingest.txt.",
        _ingest_arguments,
        _run_ingest,
    ),
    "scale": (
        "a study of many sessions: run time, peak RSS, the cost of adding a session, netCDF and zarr",
        "Sessions generated and run one after the other into one store, serially and on a 2-worker "
        "LocalCluster, netCDF and zarr: wall time and peak RSS of ingest + extract + fit per session and "
        "the store write of one more session; writes bench_scale.{txt,json}.",
        _scale_arguments,
        _run_scale,
    ),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One sub-subcommand per benchmark, each built on first use like the subcommands."""
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, (help_, description, arguments, runner) in BENCHMARKS.items():
        p = sub.add_parser(name, help=help_, description=description,
                           populate=_options.with_global_options(arguments))
        p.set_defaults(func=runner)


def main(args: argparse.Namespace) -> int:
    """Not reached: each benchmark sets its own ``func``."""
    return args.func(args)
