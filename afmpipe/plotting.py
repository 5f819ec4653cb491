"""One curve of a store as a figure: :func:`plot_curve` (``afmpipe.plot_curve``, ``afmpipe show``).

The store is read here (the curves' table, the fit's verdicts, and of the raw force curves only the
one asked for); the drawing is :func:`afmpipe.reporting.figures.figure_curve`'s, the report's own
large view, so the PNG shows what the gallery shows.
"""

from __future__ import annotations

import os
from pathlib import Path

from matplotlib.figure import Figure

__all__ = ["plot_curve", "parse_curve_spec"]


def parse_curve_spec(spec: str) -> tuple[str, int | None]:
    """``FILE[:INDEX]`` -> (file, index in the file or None).

    Examples
    --------
    >>> parse_curve_spec("maps/a.jpk-force-map:17"), parse_curve_spec("c:/data/x.txt")
    (('maps/a.jpk-force-map', 17), ('c:/data/x.txt', None))
    """
    head, sep, tail = spec.rpartition(":")
    if sep and head and tail.strip().isdigit():
        return head, int(tail)
    return spec, None


def plot_curve(store: str | os.PathLike[str], file: str, index: int | None = None, *,
               session: str | None = None) -> Figure:
    """One curve of the store, large: retract and approach (baseline-corrected), the baseline, the
    detachment point and the deepest attached level, its numbers in the title.

    Returns a :class:`matplotlib.figure.Figure` (no pyplot, no global state changed); save it with
    ``fig.savefig("curve.png")`` or show it in a notebook.

    Parameters
    ----------
    store
        The store file.
    file
        The curve's file as stored (``/quasi_static/curves`` ``file``), or an ending of it that
        names one file.
    index
        The curve's index in its file (``index_in_file``); may be left out when the file holds one.
    session
        The store's session (default: its only one).

    Raises
    ------
    KeyError
        When no single curve matches (the message names the file and its indices).
    StoreError
        When the store lacks ``/quasi_static/curves`` or ``/quasi_static/force_curves``.
    """
    import xarray as xr

    from .core.errors import StoreError
    from .core.store import GROUPS, read_group, resolve_group
    from .curves import select_curves
    from .reporting.curvedata import curve_table, find_curve
    from .reporting.figures import figure_curve

    path = Path(store)
    curves = read_group(path, GROUPS["curves"], session)
    try:
        law = read_group(path, GROUPS["rh_law"], session)
    except StoreError:
        law = None
    i = find_curve(curve_table(curves, law), file, index)
    try:  # only the one curve of the (large) raw group is read
        with xr.open_dataset(path, group=resolve_group(path, GROUPS["force_curves"], session),
                             engine="netcdf4") as fc:
            one = select_curves(fc, [i]).load()
    except (OSError, KeyError, ValueError) as exc:
        raise StoreError(f"no group {GROUPS['force_curves']}: {exc}", path=path) from exc
    sub_law = law.isel(curve=[i]) if law is not None and "curve" in law.dims else None
    return figure_curve(one, curve_table(curves.isel(curve=[i]), sub_law), 0)
