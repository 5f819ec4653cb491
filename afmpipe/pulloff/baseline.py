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

__all__ = ["Line", "not_detached", "free_baseline", "Noise", "tail_noise", "noise", "level_only"]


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


def level_only(blk: Blocks, line: Line, k_free: np.ndarray, z_to: np.ndarray) -> Line:
    """The free part's median level without a slope where the part is too short for its slope to be
    carried to ``z_to`` (the deepest level): farther than ``LEVER_SPANS`` times its own length from
    its centre (compiled: :func:`afmpipe.pulloff._kernels.level_only`). Returns (line, where the
    level alone was taken)."""
    from ._kernels import level_only as compiled

    f = np.ascontiguousarray
    lines, short = compiled(_columns(line), blk.zmean0, blk.bmean0, blk.bvalid, f(blk.kend, dtype=np.int64),
                            f(k_free, dtype=np.int64), f(z_to, dtype=float))
    return Line(*lines.T), short


def _columns(line: Line) -> np.ndarray:
    """The line as N x 7 columns (the compiled kernels' form)."""
    return np.column_stack([np.asarray(c, dtype=float) for c in line])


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


def tail_noise(blk: Blocks) -> tuple[np.ndarray, np.ndarray]:
    """Per curve: the variance of the samples within each of the last two valid blocks (N x 2, the
    tilt within a block not yet removed), and the white noise of one sample from the quieter of
    them (a jump in one would inflate their mean variance; a quantised export defeats estimates
    from sample steps). Compiled: :func:`afmpipe.pulloff._kernels.tail_variance`."""
    from ._kernels import tail_variance

    return tail_variance(blk.yr, np.ascontiguousarray(blk.kend, dtype=np.int64), blk.b, _NT)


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
