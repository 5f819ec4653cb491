"""``afmpipe ingest SESSION``: a session's force curves and RH logs into the store."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK, EXIT_REJECTED
from ..core.store import GROUPS
from . import _messages, _options

NAME = "ingest"
HELP = "read a session's force curves and RH logs into the store"
DESCRIPTION = (
    "Read every force-curve file and RH log of SESSION (a folder with session.toml), tag each curve "
    f"with RH and temperature, and write {GROUPS['force_curves']}, {GROUPS['rh_log']} and "
    f"{GROUPS['rejected']} to the store. A file that cannot be read is reported on one line and "
    "skipped; the exit code is 1 if any file was rejected. Files already in the store are not read again."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ingest``."""
    _options.add_session(parser)
    _options.add_store(parser)
    _options.add_overwrite(parser)
    _options.add_replace(parser)
    _options.add_strict(parser)


def main(args: argparse.Namespace) -> int:
    """Ingest; one stderr line per rejected file; exit 1 if any."""
    from ..pipeline import ingest

    res = ingest(args.session, args.store, strict=args.strict, on_reject=_messages.reject_printer(args),
                 progress=args.progress, overwrite=args.overwrite, replace=args.replace)
    _messages.warn(res.warnings.lines())
    print(
        f"ingested {res.n_curves} curves from {res.n_files} files ({len(res.reused)} reused from the "
        f"store), {res.rh_log.sizes.get('time', 0)} RH samples; {res.n_flagged} curves flagged, "
        f"{res.n_rejected} files rejected -> {args.store}"
    )
    return EXIT_REJECTED if res.n_rejected else EXIT_OK
