"""The free baseline and the noise: where the probe has let go, the line the free lever follows there,
and the noise about it.

The free part starts after the final detachment: the last rise of the coarse block means that
starts below the far end's level (found without a baseline, with the rupture events' thresholds).
A slow recovery at its start is trimmed: going back from the far end, the free part ends at the
first block that lies more than :data:`~afmpipe.pulloff.settings.FREE_SIGMA` sigmas off the line,
the sigma being the blocks' robust scatter in the far half of the free part. The line is a
robust fit (Huber IRLS with the scale fixed at 1.4826 x the MAD of its
starting line's residuals, started from Tukey's resistant line or from the previous round's line),
so a few outlying blocks cannot lever it. The baseline is tilted: tilt (optical interference) and a
drift linear in time are both linear in z along a ramp at constant speed.

The free part and its line are found per curve in one compiled loop over its ~32 coarse blocks
(:func:`afmpipe.pulloff._kernels.free_baseline`, whose helpers carry each step's description);
the noise and the level-only fallback work on the whole chunk here.

Noise sigma: the within-block variance of the last two valid blocks (the white part; the tilt
within a block removed) plus the excess variance of the free block means about the line (the
low-frequency part).

References
----------
[Tukey 1977] (the resistant line); [Huber 1981] (the M-estimator, IRLS); [Butt 2005] (the free part
of a force curve); see ``docs/references.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .blocks import Blocks
from .rows import gather, masked_median
from .settings import LEVER_SPANS

__all__ = ["Line", "not_detached", "free_baseline", "Noise", "within_block_variance",
           "quiet_block_noise", "noise", "level_only"]


class Line(NamedTuple):
    """A straight line per row, ``y0 + slope (x - x0)``, with its fit's weights and scatter."""

    y0: np.ndarray
    slope: np.ndarray
    x0: np.ndarray
    sw: np.ndarray  # sum of the weights
    sxx: np.ndarray  # weighted sum of (x - x0)^2
    sigma: np.ndarray  # weighted RMS residual
    rsigma: np.ndarray  # 1.4826 x the MAD of the starting line's residuals

    def below(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``y - self.at(x)`` for rows of values ``y`` at rows of ``x`` (compiled, one pass)."""
        from ._kernels import below_line

        f = np.ascontiguousarray
        return below_line(y, x, f(self.y0, dtype=float), f(self.slope, dtype=float), f(self.x0, dtype=float))

    def at(self, x: np.ndarray) -> np.ndarray:
        """The line's value at ``x`` (one value per row, or a row of values per row)."""
        if np.ndim(x) == 2:
            return self.y0[:, None] + self.slope[:, None] * (x - self.x0[:, None])
        return self.y0 + self.slope * (x - self.x0)

    def prediction_sd(self, x: np.ndarray, scale: np.ndarray, max_lever: float = np.inf) -> np.ndarray:
        """Standard deviation of a new point about the line at ``x`` (rows of x), for point scatter
        ``scale``; the slope's share (the lever) at most ``max_lever`` times the scatter's."""
        with np.errstate(invalid="ignore", divide="ignore"):
            lever = (x - self.x0[:, None]) ** 2 / np.where(self.sxx > 0, self.sxx, np.inf)[:, None]
            lever = np.minimum(lever, max_lever)
            return scale[:, None] * np.sqrt(1.0 + 1.0 / np.maximum(self.sw, 1e-300)[:, None] + lever)


def not_detached(blk: Blocks) -> np.ndarray:
    """Curves whose probe never let go: the lowest block is the last one and the force still falls
    there at more than half the rate of the contact line at the start (the ramp ended in contact)."""
    bmean, zmean, rows, kend = blk.bmean, blk.zmean, blk.rows, blk.kend
    km = np.where(blk.bvalid, bmean, np.inf).argmin(1)
    k2 = np.minimum(2, kend)
    with np.errstate(invalid="ignore", divide="ignore"):
        s_start = (bmean[rows, k2] - bmean[:, 0]) / (zmean[rows, k2] - zmean[:, 0])
        ke2 = np.maximum(kend - 2, 0)
        s_end = (bmean[rows, kend] - bmean[rows, ke2]) / (zmean[rows, kend] - zmean[rows, ke2])
    return (km >= kend) & (s_start < 0) & (s_end < 0.5 * s_start)


def _where(cond: np.ndarray, a: Line, b: Line) -> Line:
    """Per row, line ``a`` where ``cond``, else ``b``."""
    return Line(*(np.where(cond, u, v) for u, v in zip(a, b, strict=True)))


def level_only(blk: Blocks, line: Line, k_free: np.ndarray, z_to: np.ndarray) -> Line:
    """The free part's median level without a slope where the part is too short for its slope to be
    carried to ``z_to`` (the deepest level): farther than ``LEVER_SPANS`` times its own length from
    its centre. Returns (line, where the level alone was taken)."""
    rows = blk.rows
    mask = blk.bvalid & (blk.kidx >= k_free[:, None])
    span = blk.zmean0[rows, blk.kend] - blk.zmean0[rows, np.minimum(k_free, blk.kend)]
    reach = np.abs(line.x0 - z_to)
    short = reach > LEVER_SPANS * (np.abs(span) + np.abs(blk.zmean0[:, 1] - blk.zmean0[:, 0]))
    level = masked_median(blk.bmean0, mask)
    flat = Line(np.where(np.isfinite(level), level, line.y0), np.zeros_like(line.slope), line.x0, line.sw,
                np.full_like(line.sxx, np.inf), line.sigma, line.rsigma)
    return _where(short, flat, line), short


def free_baseline(blk: Blocks, sig_bw: np.ndarray, event_sigma: float, event_fraction: float):
    """The free part and its baseline.

    The free part starts one block after the last rise of the block means that starts below the
    far end's level (the final detachment, :func:`_last_rise`) and after the last block above that
    level (the contact line, in a curve without adhesion), less a slow recovery at its start
    (:func:`_trim_tail`, refitting the robust line each round). The line is the robust line of the
    free part (less its first block where it is long enough), or of its far half where the near
    half still recovers (:func:`_far_half_line`); :func:`level_only` keeps its level alone where it
    is too short to carry a slope to the pull-off. ``sig_bw`` is the white noise of a block mean.

    Returns (line, k_free: the free part's first block per curve, too_few: fewer than
    :data:`MIN_FREE_BLOCKS` free blocks, or the last rise among the last ones; plain: the robust
    line of the whole free part, whose difference from ``line`` counts in the uncertainty).
    """
    from ._kernels import free_baseline as compiled

    f = np.ascontiguousarray
    lines, plains, k_free, too_few = compiled(f(blk.bmean), f(blk.zmean0), f(blk.bmean0), f(blk.bvalid),
                                              f(blk.kend, dtype=np.int64), f(sig_bw, dtype=float),
                                              float(event_sigma), float(event_fraction))
    return Line(*lines.T), k_free, too_few, Line(*plains.T)


class Noise(NamedTuple):
    """Noise of the free part: total sigma, its white and low-frequency variances, z step per sample."""

    sigma: np.ndarray
    var_w: np.ndarray
    var_lf: np.ndarray
    dz: np.ndarray


_NT = 2  # blocks at the far end whose within-block variance gives the white noise


def _tail(blk: Blocks):
    """The last :data:`_NT` valid coarse blocks at full resolution: (N x _NT x b values, validity)."""
    yr, b, nb, kend = blk.yr, blk.b, blk.nb, blk.kend
    n = yr.shape[0]
    if (kend == nb - 1).all():  # every curve valid to its last block (force maps): a view
        tail = yr[:, (nb - _NT) * b : nb * b]
        ok = np.ones(tail.shape, dtype=bool) if blk.bvalid.all() else np.isfinite(tail)
    else:
        tail, ok = gather(yr, np.maximum(kend - (_NT - 1), 0) * b, _NT * b, blk.lim)
    return tail.reshape(n, _NT, b), ok.reshape(n, _NT, b)


def within_block_variance(blk: Blocks) -> np.ndarray:
    """Per curve: the variance of the samples within each of the last two blocks (N x 2), the tilt
    within a block not yet removed."""
    tail, ok = _tail(blk)
    # raw moments about each block's first valid sample (no cancellation of an offset)
    if ok.all():
        d, cnt = tail - tail[:, :, :1], blk.b
    else:
        first = np.take_along_axis(tail, ok.argmax(2)[:, :, None], 2)
        d, cnt = np.where(ok, tail - first, 0.0), ok.sum(2)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.einsum("ijk->ij", d)
        return (np.einsum("ijk,ijk->ij", d, d) - s * s / cnt) / (cnt - 1)


def quiet_block_noise(var_blocks: np.ndarray) -> np.ndarray:
    """The white noise of one sample from the quieter of the last two blocks (a jump in one of them
    would inflate their mean variance; a quantised export defeats estimates from sample steps)."""
    with np.errstate(invalid="ignore"):
        v = np.nanmin(np.where(np.isfinite(var_blocks) & (var_blocks >= 0), var_blocks, np.inf), axis=1)
        return np.sqrt(np.where(np.isfinite(v), v, np.nan))


def noise(blk: Blocks, line: Line, var_blocks: np.ndarray) -> Noise:
    """Noise sigma at full resolution: the within-block variance of the last two blocks less the
    baseline's tilt across a block, plus the excess variance of the free block means about the line."""
    b, rows, kend, zmean = blk.b, blk.rows, blk.kend, blk.zmean
    with np.errstate(invalid="ignore", divide="ignore"):
        dz = np.abs(zmean[rows, kend] - zmean[:, 0]) / np.maximum(kend, 1) / b  # z step per sample
    dz = np.where(np.isfinite(dz), dz, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = var_blocks - (line.slope * dz)[:, None] ** 2 * (b * b - 1) / 12.0 * b / (b - 1)
        use = np.isfinite(var)
        var_w = np.maximum(np.where(use, var, 0.0).sum(1) / use.sum(1), 0.0)
        var_lf = np.maximum(line.sigma**2 - var_w / b, 0.0)
        sigma = np.sqrt(var_w + var_lf)
    return Noise(sigma, var_w, var_lf, dz)
