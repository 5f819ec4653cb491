"""``afmpipe info --store PATH``: the groups of a store and when they were written."""

from __future__ import annotations

import argparse

from ..core.console import EXIT_OK
from . import _options

NAME = "info"
HELP = "list the groups of a store"
DESCRIPTION = ("List every group of the store with its dimensions, its number of variables and when and "
               "by which version it was written, then the study's sessions (probe, sample, roughness, "
               "temperature, curves, critical RH). --session lists one session's groups only.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--store PATH`` (or the store as the one positional argument)."""
    parser.add_argument("store_path", nargs="?", metavar="STORE", help="the store (the same as --store)")
    _options.add_store(parser)
    _options.add_store_session(parser)


def main(args: argparse.Namespace) -> int:
    """One line per group, then one per session."""
    from ..core.store import list_groups, open_store, parse_provenance, resolve_session

    store = args.store_path or args.store
    prefix = resolve_session(store, args.session_name)[1] + "/" if args.session_name else "/"
    tree = open_store(store)
    for group in list_groups(tree):
        if not group.startswith(prefix):
            continue
        ds = tree[group].to_dataset(inherit=False)
        dims = ", ".join(f"{k}={v}" for k, v in ds.sizes.items())
        prov = parse_provenance(ds.attrs)
        written = (f", written {prov['written_utc']} by afmpipe {prov['software_version']}"
                   if prov["written_utc"] else "")
        print(f"{group}  ({dims})  {len(ds.data_vars)} variables{written}")
    _print_sessions(store, args.session_name)
    return EXIT_OK


def _print_sessions(store: str, only: str | None) -> None:
    """One line per session of the study's index."""
    import math

    from ..study import open_study

    index = open_study(store, parts=()).sessions
    for i, name in enumerate(index["session"].values.astype(str)):
        if only is not None and name != only:
            continue
        row = {k: index[k].values[i] for k in index.data_vars}
        rq = float(row.get("roughness_rms", math.nan)) * 1e9
        t = float(row.get("temperature", math.nan)) - 273.15
        rh = float(row.get("rh_c_fit", math.nan))
        print(f"session {name}: probe {row.get('probe_material', '')} "
              f"d = {float(row.get('probe_diameter', math.nan)) * 1e6:.2f} um, sample "
              f"{row.get('sample_material', '')} R_q = {rq:.2f} nm, T = {t:.1f} degC, "
              f"{int(row.get('n_curves', 0))} curves, RH_c fit {rh:.1f} %, "
              f"written {row.get('written_utc', '')}")
