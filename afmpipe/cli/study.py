"""``afmpipe study STORE``: the Kelvin test across the store's sessions, and the study report."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK
from . import _options

NAME = "study"
HELP = "the Kelvin test across the store's sessions: critical RH vs roughness, F_sat vs diameter"
DESCRIPTION = (
    "Take each session's fitted critical RH (its /quasi_static/<session>/rh_law, as run or fit wrote it) "
    "and compare it with the Kelvin prediction from the session's RMS roughness and temperature (spherical "
    "meniscus, factor 2, and without the factor, each with its interval), and the fitted saturation force "
    "with pi gamma d and 4 pi gamma R per probe diameter. Writes /quasi_static/study into the store and "
    "the study report (study.html, rhc_vs_roughness.png, fsat_vs_diameter.png, study.json); prints one "
    "line per session and the report's path."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``study``."""
    _options.add_store(parser, positional=True)
    parser.add_argument("--out", metavar="DIR", help="study report folder (default: report/study/ beside the "
                                                     "store)")
    parser.add_argument("--roughness-uncertainty", metavar="FRACTION", type=float, default=None,
                        help="relative uncertainty of each session's R_q for the Kelvin interval (default: "
                             "0.1)")
    parser.add_argument("--no-write", dest="write", action="store_false",
                        help="do not write /quasi_static/study into the store")


def main(args: argparse.Namespace) -> int:
    """Run the test, write the group and the report, print the table."""
    from ..core.errors import MetadataError
    from ..study import DEFAULT_ROUGHNESS_REL_ERR, study

    err = DEFAULT_ROUGHNESS_REL_ERR if args.roughness_uncertainty is None else args.roughness_uncertainty
    if not 0.0 <= err < 1.0:
        raise MetadataError(f"{err} is not a fraction in [0, 1)", key="--roughness-uncertainty",
                            hint="e.g. --roughness-uncertainty 0.1 for +-10 %")
    res = study(args.store, args.out, roughness_rel_err=err, write=args.write)
    print(res)
    if args.write:
        print(f"wrote /quasi_static/study to {res.store}")
    print(f"study report: {res.html}")
    for fig in res.figures:
        print(f"figure: {fig}")
    return EXIT_OK
