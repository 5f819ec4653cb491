"""Rupture events: every step of a sawtooth, counted on the fine-block means.

An event is a rise of the force less the baseline at a fine-block boundary (the mean over the next
coarse block's width minus the mean over the previous one, or the same with each side a line, for a
step on a slope) that starts below the baseline; both the rise and the depth it starts from exceed
``event_sigma`` sigmas of the rise and ``event_fraction`` of F_crit. Each event is the largest
rise within one coarse block either side (a smooth flank, or a jump and its ringing, is one
event). The events are
counted from the start of the retract to one coarse block into the free part, so every tooth of a
tether counts, before and after the deepest one; the last is the final detachment.

References
----------
[Butt 2005] (rupture events in retract curves); see ``docs/references.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.ndimage import maximum_filter1d

from .baseline import Line
from .blocks import Blocks
from .settings import FINE

__all__ = ["Events", "rupture_events"]


class Events(NamedTuple):
    """The rupture events of each curve."""

    n: np.ndarray  # their number (at least 1 where there is adhesion)
    f_last: np.ndarray  # the adhesion just before the last (baseline minus level)
    z_last: np.ndarray  # height of the last (the final detachment)
    last_is_deepest: np.ndarray  # the last rupture is the deepest level's own jump


def _peaks(r: np.ndarray, radius: int) -> np.ndarray:
    """Where ``r`` is finite and the largest within ``radius`` columns either side: one peak per
    event, however wide its rise."""
    best = maximum_filter1d(np.where(np.isfinite(r), r, -np.inf), size=2 * radius + 1, axis=1,
                            mode="constant", cval=-np.inf)
    peak = np.isfinite(r) & (r == best)
    peak[:, 1:] &= r[:, 1:] != r[:, :-1]  # of equal neighbours (a quantised export), the first
    return peak


#: The share of the event threshold a coarse rise must reach for the fine blocks to be looked at.
COARSE_SHARE = 0.35
#: The noise gain of a line through FINE fine blocks (points 0.5 .. FINE - 0.5) evaluated at the
#: boundary next to the first of them, against one block's noise.
_EDGE_GAIN = float(np.sqrt(1.0 / FINE + (FINE / 2.0) ** 2 / (FINE * (FINE * FINE - 1) / 12.0)))


def _rises(fr: np.ndarray):
    """At each fine-block boundary j (between blocks j-1 and j): the mean of the next FINE blocks
    minus the mean of the previous FINE (the level's step), the same with each side a line
    extrapolated to the boundary (a step on a slope: a stretching neck, a contact line), and the
    mean before it and the line before it at the boundary. From two running sums: of the blocks
    and of the blocks times their index."""
    n, nf = fr.shape
    w = FINE
    j = np.arange(nf, dtype=float)
    ok = np.isfinite(fr)
    fr0 = np.where(ok, fr, 0.0)
    c0 = np.zeros((n, nf + 1))
    c1 = np.zeros((n, nf + 1))
    np.cumsum(fr0, axis=1, out=c0[:, 1:])
    np.cumsum(fr0 * j, axis=1, out=c1[:, 1:])
    m = nf - w + 1
    s0 = c0[:, w:] - c0[:, :m]  # sums of the w blocks from each block
    s1 = c1[:, w:] - c1[:, :m] - j[:m] * s0  # ... of (index - start) x block
    if not ok.all():  # a window holding an invalid block has no value
        cn = np.zeros((n, nf + 1))
        np.cumsum(ok, axis=1, out=cn[:, 1:])
        full = (cn[:, w:] - cn[:, :m]) == w
        s0 = np.where(full, s0, np.nan)
        s1 = np.where(full, s1, np.nan)
    # the least-squares line through points 0.5 .. w-0.5, at 0 (after) and at w (before, mirrored)
    xbar, sxx = w / 2.0, w * (w * w - 1) / 12.0
    slope = (s1 + 0.5 * s0 - xbar * s0) / sxx
    mean = s0 / w
    after_m, after_l = np.full((n, nf), np.nan), np.full((n, nf), np.nan)
    before_m, before_l = np.full((n, nf), np.nan), np.full((n, nf), np.nan)
    after_m[:, :m], after_l[:, :m] = mean, mean - xbar * slope
    before_m[:, w:], before_l[:, w:] = mean[:, : nf - w], (mean + xbar * slope)[:, : nf - w]
    return after_m - before_m, after_l - before_l, before_m, before_l


def _single(br: np.ndarray, k_free: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """Curves whose coarse blocks show at most one rise that could be an event: a lag-2 rise, or a
    second difference (a step on a slope), of ``COARSE_SHARE`` of the threshold, starting below the
    baseline, in one run of at most three blocks. Their only event is the deepest level's own jump,
    and the fine blocks need no look (compiled: :func:`afmpipe.pulloff._kernels.single_rise`)."""
    from ._kernels import single_rise

    f = np.ascontiguousarray
    return single_rise(f(br, dtype=float), f(k_free, dtype=np.int64), f(thr, dtype=float), COARSE_SHARE)


def rupture_events(blk: Blocks, line: Line, k_free: np.ndarray, kf: np.ndarray, f_crit: np.ndarray,
                   sig_f: np.ndarray, event_fraction: float, event_sigma: float, br: np.ndarray) -> Events:
    """Count the rupture events (module docstring) and locate the last.

    The rise at each fine-block boundary is measured twice, from the means of one coarse block's
    width of fine blocks either side (sensitive on flat levels) and from lines through them
    extrapolated to the boundary (a step on a slope); an event is where either exceeds its
    threshold, the largest within a coarse block. Curves whose coarse blocks show one rise at most
    (:func:`_single`) have the one event, their deepest level's jump, without that look.

    Parameters
    ----------
    blk, line
        The chunk's blocks and its free baseline (the fine-block means less it are formed only for
        the curves the fine blocks are looked at for).
    k_free, kf
        The first free coarse block and the deepest fine block of each curve.
    f_crit
        The pull-off force (the deepest level's depth) per curve.
    sig_f
        The noise of one fine-block mean.
    event_fraction, event_sigma
        The smallest event, as a fraction of F_crit and in sigmas of the rise.
    br
        The coarse-block means less the free baseline.
    """
    n = blk.fmean.shape[0]
    sig = np.where(np.isfinite(sig_f), sig_f, 0.0)
    least = event_fraction * np.abs(np.where(np.isfinite(f_crit), f_crit, 0.0))
    thr_m = np.maximum(event_sigma * np.sqrt(2.0 / FINE) * sig, least)
    thr_l = np.maximum(event_sigma * np.sqrt(2.0) * _EDGE_GAIN * sig, least)
    adhesion = np.isfinite(f_crit) & (f_crit > 0)
    count = np.ones(n, dtype=np.int64)
    f_last, z_last = f_crit.copy(), np.full(n, np.nan)
    deepest_last = np.ones(n, dtype=bool)
    look = np.flatnonzero(~_single(br, k_free, thr_m))
    if look.size:
        sub = Line(*(np.asarray(a)[look] for a in line))
        fr = sub.below(blk.fmean[look], blk.fz[look])
        c, fl, zl, dl = _fine_events(blk, fr, look, k_free[look], kf[look], f_crit[look], thr_m[look],
                                     thr_l[look])
        count[look], f_last[look], z_last[look], deepest_last[look] = c, fl, zl, dl
    return Events(np.where(adhesion, np.maximum(count, 1), count), f_last, z_last, deepest_last)


def _fine_events(blk: Blocks, fr, rows, k_free, kf, f_crit, thr_m, thr_l):
    """The fine-block look of :func:`rupture_events` on some curves (``rows`` of the chunk)."""
    nf = fr.shape[1]
    r = np.arange(len(rows))
    rise_m, rise_l, before, before_l = _rises(fr)
    with np.errstate(invalid="ignore", divide="ignore"):
        score = np.fmax(rise_m / thr_m[:, None], rise_l / thr_l[:, None])
        cond = (score > 1) & (before < -thr_m[:, None])
    cond &= blk.fidx < np.where(k_free > 0, FINE * (k_free + 1), nf)[:, None]
    peak = _peaks(np.where(cond, score, -np.inf), FINE)
    count = peak.sum(1)
    has = count > 0
    jp = np.where(has, nf - 1 - peak[:, ::-1].argmax(1), 0)  # the last: the final detachment
    deepest_last = ~has | (jp - kf <= FINE + 1)
    fz = blk.fz[rows]
    z_jump = 0.5 * (fz[r, np.maximum(jp - 1, 0)] + fz[r, jp])
    # the adhesion before the last rupture: the line through the blocks before it, at the boundary
    # (a stretching tooth is deepest where it ruptures)
    last = np.fmax(-before_l[r, jp], -before_l[r, np.maximum(jp - 1, 0)])  # the rupture may lie in block jp-1
    return (count, np.where(deepest_last, f_crit, last), np.where(deepest_last, np.nan, z_jump), deepest_last)
