"""``afmpipe fit``: the humidity law of the store's pull-off forces."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK
from ..core.store import GROUPS
from . import _options

NAME = "fit"
HELP = "fit the humidity law to the store's pull-off forces"
DESCRIPTION = (
    f"Fit F_crit(RH) (physical two-regime law, piecewise law, one-regime null) to {GROUPS['curves']} "
    f"and write {GROUPS['rh_law']}. Roughness, temperature and diameter come from --session, else from "
    "the session parameters the store recorded; the explicit options override both. Prints the "
    "critical RH (fit and interval against the Kelvin prediction) and the saturation force."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``fit``."""
    _options.add_store(parser)
    parser.add_argument("--session", metavar="SESSION",
                        help="session folder or session.toml to take the session values from (its "
                             "name picks the store's session when stored)")
    _options.add_store_session(parser, flag="--name")
    _options.add_law_options(parser)
    _options.add_quality_options(parser)


def main(args: argparse.Namespace) -> int:
    """Fit, write, print the headline."""
    from ..pipeline import fit

    res = fit(args.store, session=args.session, name=args.session_name, **_options.quality_options(args),
              **_options.law_options(args))
    print(res)
    print(f"wrote {GROUPS['rh_law']} to {args.store}")
    return EXIT_OK
