"""``afmpipe extract``: the pull-off force of every curve in the store."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK
from ..core.store import GROUPS
from . import _options

NAME = "extract"
HELP = "pull-off force of every curve in the store"
DESCRIPTION = (
    f"Read {GROUPS['force_curves']} from the store, extract the pull-off force F_crit, its uncertainty, "
    "the detachment position, noise, S/N, rupture events and quality flags of every retract curve, and "
    f"write {GROUPS['curves']}."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``extract``."""
    _options.add_store(parser)
    _options.add_store_session(parser)
    _options.add_pulloff_options(parser)
    _options.add_scheduler(parser)
    _options.add_quality_options(parser)


def main(args: argparse.Namespace) -> int:
    """Extract; print how many curves have a pull-off force and the flag counts."""
    from ..pipeline import extract

    res = extract(args.store, scheduler=args.scheduler, session=args.session_name,
                  **_options.pulloff_options(args), **_options.quality_options(args))
    counts = ", ".join(f"{name} {n}" for name, n in res.flag_counts().items())
    print(f"extracted F_crit of {res.n_with_fcrit} of {res.n_curves} curves (method {args.method}), "
          f"{res.n_usable} usable; flags: {counts or 'none'} -> {args.store} "
          f"session {res.curves.attrs.get('session', '')}")
    return EXIT_OK
