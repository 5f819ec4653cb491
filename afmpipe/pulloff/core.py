"""The core: :func:`pulloff_arrays` on plain arrays, one chunk of curves at a time (on threads): every
step of each curve in one compiled pass (:func:`afmpipe.pulloff._kernels.pulloff_rows`), then the
flags and the uncertainty from its few numbers per curve (:func:`_core`)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..curves import QUALITY_FLAGS
from . import settings
from .blocks import block_size
from .segments import Approach, approach_plan, approach_rows, contact_samples, retract_block
from .settings import (
    CHUNK,
    DEFAULT_EVENT_FRACTION,
    DEFAULT_EVENT_SIGMA,
    DEFAULT_METHOD,
    DEFAULT_MIN_SNR,
    METHODS,
    MIN_APPROACH,
    MIN_BLOCKS,
    MIN_SIGNIFICANCE,
    NO_ADHESION_SNR,
    THREADS,
)

__all__ = ["pulloff_arrays", "RESULT_KEYS"]

_F = QUALITY_FLAGS

#: The per-curve results of :func:`pulloff_arrays`, in their order.
RESULT_KEYS = ("f_crit", "f_crit_err", "deepest_height", "detach_height", "f_last", "noise", "snr",
               "n_events", "baseline", "baseline_slope", "contact_force", "n_approach", "quality")
_INTEGER = {"n_events": np.int64, "n_approach": np.int64, "quality": np.uint16}


def _empty_result(n: int) -> dict[str, np.ndarray]:
    """The result arrays for ``n`` curves, before any is measured."""
    return {k: np.zeros(n, dtype=_INTEGER[k]) if k in _INTEGER else np.full(n, np.nan) for k in RESULT_KEYS}


def _core(yr, zr, b: int, nb: int, app: Approach, nret, method: str, event_fraction: float,
          event_sigma: float, P: np.ndarray) -> dict[str, np.ndarray]:
    """Pull-off of one chunk of retracts (N x Lr, contact -> free; ``nb`` blocks of ``b`` samples):
    every step of each curve in one compiled pass (:func:`afmpipe.pulloff._kernels.pulloff_rows`),
    then the flags and the uncertainty from its few numbers per curve."""
    from ._kernels import COLUMNS, pulloff_rows

    f = np.ascontiguousarray
    res = np.empty((yr.shape[0], len(COLUMNS)))
    pulloff_rows(yr, zr, b, nb, method == "fit", float(event_sigma), float(event_fraction),
                 f(contact_samples(nret), dtype=np.int64), f(contact_samples(app.n), dtype=np.int64),
                 f(app.end_force, dtype=float), f(app.end_baseline, dtype=float), P, res)
    c = dict(zip(COLUMNS, res.T, strict=True))
    flag = {k: c[k] != 0 for k in ("sharp", "flat", "last_is_deepest", "touched", "touched_app", "stuck",
                                   "too_few", "saturated")}
    quality = np.where(flag["saturated"], _F["saturated"], 0).astype(np.uint16)
    f_crit, z = c["depth"], c["z"]
    baseline = c["y0"] + c["slope"] * (z - c["x0"])
    with np.errstate(invalid="ignore", divide="ignore"):
        lever = (z - c["x0"]) ** 2 / np.where(c["sxx"] > 0, c["sxx"], np.inf)
        var_base = c["line_sigma"] ** 2 * (1.0 / np.maximum(c["sw"], 1e-300) + lever)
        # the baseline's model: where the far half's line replaced the whole free part's, the
        # difference counts (a level alone replaces a slope the free part cannot carry: no doubt)
        var_model = np.where(flag["flat"], 0.0, (baseline - c["plain_at"]) ** 2)
        err = np.sqrt(var_base + var_model + c["var"] + settings.LF_EXTRAPOLATION * c["var_lf"])
        snr = f_crit / c["noise"]
    # with an approach, a ramp ending in contact touched
    stuck = flag["stuck"] & (flag["touched_app"] | (app.n < MIN_APPROACH))
    no_free = flag["too_few"] & ~stuck
    no_contact = ~flag["touched"] & ~stuck
    undefined = stuck | no_free | no_contact
    no_adhesion = ~(snr >= NO_ADHESION_SNR) & ~undefined
    multiple = (c["n_events"] > 1) & ~undefined & ~no_adhesion
    for name, bad in (("not_detached", stuck), ("no_free_baseline", no_free), ("no_contact", no_contact),
                      ("no_adhesion", no_adhesion), ("multiple_events", multiple)):
        quality[bad] |= _F[name]
    nan = undefined | no_adhesion
    detach = np.where(flag["last_is_deepest"], np.where(flag["sharp"], c["z_jump"], z), c["z_last"])
    return {
        "f_crit": np.where(nan, np.nan, f_crit),
        "f_crit_err": np.where(nan, np.nan, err),
        "deepest_height": np.where(nan, np.nan, z),
        "detach_height": np.where(nan, np.nan, detach),
        "f_last": np.where(nan, np.nan, c["f_last"]),
        "noise": c["sigma"],
        "snr": np.where(undefined, np.nan, snr),
        "n_events": np.where(nan, 0, c["n_events"]).astype(np.int64),
        "baseline": baseline,
        "baseline_slope": c["slope"].copy(),
        "contact_force": c["contact_force"].copy(),
        "quality": quality,
    }


def _map_chunks(fn, starts: range) -> list:
    """``fn`` over the chunks' first rows, on up to :data:`~afmpipe.pulloff.settings.THREADS` threads
    (the compiled kernels and most NumPy steps release the GIL; a chunk's result depends on its
    rows only, so the order of work changes nothing)."""
    workers = min(THREADS, len(starts))
    if workers <= 1:
        return [fn(i) for i in starts]
    with ThreadPoolExecutor(workers, thread_name_prefix="pulloff") as pool:
        return list(pool.map(fn, starts))


def _retracts(y: np.ndarray, z: np.ndarray, seg: np.ndarray | None):
    """(yr, zr, nret, first): the retracts, contact -> free, and their first samples; every sample is
    retract without ``seg``."""
    if seg is not None:
        return retract_block(y, z, np.asarray(seg))
    nret = np.full(y.shape[0], y.shape[1])
    finite_rows = np.isfinite(y[:, -1]) & np.isfinite(z[:, -1]) if y.shape[1] else np.ones(y.shape[0], bool)
    if not finite_rows.all():  # padded rows: count their finite prefix
        nret = np.where(finite_rows, nret, np.isfinite(y).sum(1))
    return y, z, nret, np.zeros(y.shape[0], dtype=np.int64)


def pulloff_arrays(
    y: np.ndarray,
    z: np.ndarray,
    seg: np.ndarray | None = None,
    *,
    method: str = DEFAULT_METHOD,
    min_snr: float = DEFAULT_MIN_SNR,
    event_fraction: float = DEFAULT_EVENT_FRACTION,
    event_sigma: float = DEFAULT_EVENT_SIGMA,
) -> dict[str, np.ndarray]:
    """Pull-off of curves of one length held in plain arrays (the vectorised core).

    Parameters
    ----------
    y
        Force (or raw deflection: every output but the heights is in its unit), N x L.
    z
        Piezo height [m], N x L, larger = farther from the sample.
    seg
        Segment codes N x L (:data:`afmpipe.curves.SEGMENTS`); None = every sample is retract.
    method
        One of :data:`~afmpipe.pulloff.METHODS`.
    min_snr
        S/N below which ``low_snr`` is set.
    event_fraction, event_sigma
        A rupture event is a rise of at least ``event_fraction`` x F_crit and ``event_sigma`` x the
        noise of a lag-2 difference of fine-block means.

    Returns
    -------
    dict of 1-d arrays
        The keys of :data:`RESULT_KEYS` (see :func:`~afmpipe.pulloff.extract_pulloff` for each).
    """
    if method not in METHODS:
        raise ValueError(f"unknown pull-off method {method!r}; use one of {sorted(METHODS)}")
    y = np.asarray(y, dtype=float)
    z = np.asarray(z, dtype=float)
    if y.ndim != 2 or z.shape != y.shape:
        raise ValueError("y and z must be 2-d arrays of one shape (curve, sample)")
    n = y.shape[0]
    yr, zr, nret, first = _retracts(y, z, seg)
    out = _empty_result(n)
    out["quality"][nret == 0] |= _F["no_retract"]
    b = block_size(nret)
    plan = approach_plan(None if seg is None else np.asarray(seg), b, first, n)
    out["n_approach"] = plan.n.astype(np.int64)
    nb = yr.shape[1] // b
    ok = (nret >= MIN_BLOCKS * b) & (nb >= MIN_BLOCKS)
    out["quality"][(nret > 0) & ~ok] |= _F["no_free_baseline"]
    if not ok.any():
        return out
    sel = slice(None) if ok.all() else np.flatnonzero(ok)
    if not ok.all():
        yr, zr = yr[sel], zr[sel]
    nret_sel = nret[sel]
    from ._kernels import settings_vector

    P = settings_vector()  # read once per call: a changed setting changes this result
    def chunk(i: int) -> dict[str, np.ndarray]:  # chunks: the work arrays stay in the CPU cache
        rows = slice(i, i + CHUNK)  # the approach's ends too: a curve's result is its own rows'
        full = rows if isinstance(sel, slice) else sel[rows]  # the same curves' rows of y, z and plan
        app = approach_rows(y[full], z[full], plan.rows(full))
        return _core(yr[rows], zr[rows], b, nb, app, nret_sel[rows], method, event_fraction, event_sigma, P)

    parts = _map_chunks(chunk, range(0, yr.shape[0], CHUNK))
    for key in parts[0]:
        val = np.concatenate([p[key] for p in parts])
        if key == "quality":
            out["quality"][sel] |= val
        else:
            out[key][sel] = val
    # low S/N, or a pull-off force not significant against its own uncertainty
    low = ~((out["snr"] >= min_snr) & (out["f_crit"] >= MIN_SIGNIFICANCE * out["f_crit_err"]))
    low &= np.isfinite(out["f_crit"])
    out["quality"][low] |= _F["low_snr"]
    return out
