"""The vectorised core: :func:`pulloff_arrays` on plain arrays, one chunk of curves at a time through
the sections of the algorithm (:func:`_core`, in the order of the package docstring)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..curves import QUALITY_FLAGS
from .baseline import free_baseline, level_only, noise, not_detached, tail_noise
from .blocks import block_size, block_statistics
from .events import rupture_events
from .flags import contact, saturated
from .levels import deepest_block, deepest_level
from .segments import Approach, approach_ends, retract_block
from .settings import (
    CHUNK,
    DEFAULT_EVENT_FRACTION,
    DEFAULT_EVENT_SIGMA,
    DEFAULT_METHOD,
    DEFAULT_MIN_SNR,
    LF_EXTRAPOLATION,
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
          event_sigma: float) -> dict[str, np.ndarray]:
    """Pull-off of one chunk of retracts (N x Lr, contact -> free; ``nb`` blocks of ``b`` samples)."""
    blk = block_statistics(yr, zr, b, nb)
    quality = np.zeros(yr.shape[0], dtype=np.uint16)
    stuck = not_detached(blk)
    var_blocks, quiet = tail_noise(blk)
    sig_bw = quiet / np.sqrt(b)  # the white noise of a block mean
    line, k_free, too_few, plain = free_baseline(blk, np.where(np.isfinite(sig_bw), sig_bw, 0.0),
                                                 event_sigma, event_fraction)
    line, flat = level_only(blk, line, k_free, blk.fz[blk.rows, deepest_block(blk, line, k_free)[0]])
    nz = noise(blk, line, var_blocks)
    lev = deepest_level(blk, line, k_free, nz.sigma, nz.var_w, nz.var_lf, method)
    quality[saturated(blk, lev)] |= _F["saturated"]
    f_crit = lev.depth
    with np.errstate(invalid="ignore", divide="ignore"):
        lever = (lev.z - line.x0) ** 2 / np.where(line.sxx > 0, line.sxx, np.inf)
        var_base = line.sigma**2 * (1.0 / np.maximum(line.sw, 1e-300) + lever)
        # the baseline's model: where the far half's line replaced the whole free part's, the
        # difference counts (a level alone replaces a slope the free part cannot carry: no doubt)
        var_model = np.where(flat, 0.0, (line.at(lev.z) - plain.at(lev.z)) ** 2)
        err = np.sqrt(var_base + var_model + lev.var + LF_EXTRAPOLATION * nz.var_lf)
        snr = f_crit / lev.noise
        sig_f = np.sqrt(nz.var_w / blk.bf + nz.var_lf)
    ev = rupture_events(blk, line, k_free, lev.kf, f_crit, sig_f, event_fraction, event_sigma,
                        line.below(blk.bmean, blk.zmean))
    contact_force, touched, touched_app = contact(blk, line, app, nret, nz.var_w, nz.var_lf,
                                                 lev.kf, lev.block_depth, f_crit)
    stuck &= touched_app | (app.n < MIN_APPROACH)  # with an approach, a ramp ending in contact touched
    no_free = too_few & ~stuck
    no_contact = ~touched & ~stuck
    undefined = stuck | no_free | no_contact
    no_adhesion = ~(snr >= NO_ADHESION_SNR) & ~undefined
    multiple = (ev.n > 1) & ~undefined & ~no_adhesion
    for name, bad in (("not_detached", stuck), ("no_free_baseline", no_free), ("no_contact", no_contact),
                      ("no_adhesion", no_adhesion), ("multiple_events", multiple)):
        quality[bad] |= _F[name]
    nan = undefined | no_adhesion
    detach = np.where(ev.last_is_deepest, np.where(lev.sharp, lev.z_jump, lev.z), ev.z_last)
    return {
        "f_crit": np.where(nan, np.nan, f_crit),
        "f_crit_err": np.where(nan, np.nan, err),
        "deepest_height": np.where(nan, np.nan, lev.z),
        "detach_height": np.where(nan, np.nan, detach),
        "f_last": np.where(nan, np.nan, ev.f_last),
        "noise": nz.sigma,
        "snr": np.where(undefined, np.nan, snr),
        "n_events": np.where(nan, 0, ev.n),
        "baseline": line.at(lev.z),
        "baseline_slope": line.slope,
        "contact_force": contact_force,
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
    app = approach_ends(y, z, None if seg is None else np.asarray(seg), b, first)
    out["n_approach"] = app.n.astype(np.int64)
    nb = yr.shape[1] // b
    ok = (nret >= MIN_BLOCKS * b) & (nb >= MIN_BLOCKS)
    out["quality"][(nret > 0) & ~ok] |= _F["no_free_baseline"]
    if not ok.any():
        return out
    sel = slice(None) if ok.all() else np.flatnonzero(ok)
    if not ok.all():
        yr, zr = yr[sel], zr[sel]
    app_sel, nret_sel = Approach(*(a[sel] for a in app)), nret[sel]
    def chunk(i: int) -> dict[str, np.ndarray]:  # chunks: the work arrays stay in the CPU cache
        rows = slice(i, i + CHUNK)
        return _core(yr[rows], zr[rows], b, nb, Approach(*(a[rows] for a in app_sel)), nret_sel[rows],
                     method, event_fraction, event_sigma)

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
