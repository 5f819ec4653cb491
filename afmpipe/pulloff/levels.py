"""The deepest attached level: where the retract lies lowest below the free baseline before the final
detachment, estimated from the samples at full resolution.

Sections, in order (:func:`deepest_level` runs them):

1. the deepest fine block below the baseline, among those before the free part (``deepest_block``);
2. a window of ``WINDOW_BLOCKS`` coarse blocks around it, at full resolution, detrended by the free
   baseline (``bottom_window``);
3. a running mean whose width makes its noise ``SMOOTH_NOISE`` of the depth (``running_mean``) and
   the bottom region: the samples around its minimum where it lies within ``BOTTOM_FRACTION`` of the
   depth (``bottom_region``);
4. a sharp jump ending the region (a rise of half the depth within a few samples: the probe let go
   between two samples) moves the region's end to the last attached sample (``jump_end``);
5. a local fit to the raw samples of the region (``local_fit``): a straight line, or a parabola
   where its curvature is significant; its minimum over the region (extended half a sample step past
   a sharp jump: the instability lies, on average, half-way to the next sample) is the level. It is
   never placed more than ``BELOW_DATA_SIGMA`` noise sigmas below the deepest sample of the region.

Method ``"min"`` takes the deepest raw sample of the window up to the region's end instead.

Section 1 is a compiled loop over each curve's fine-block means
(:func:`afmpipe.pulloff._kernels.deepest_block`), sections 2-5 one over the window's samples
(:func:`afmpipe.pulloff._kernels.window_level`).

References
----------
[Butt 2005] (the pull-off and the jump-off of the lever); [Savitzky & Golay 1964] (local polynomial
fits to noisy samples); see ``docs/references.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .baseline import Line
from .blocks import Blocks

__all__ = ["Level", "deepest_block", "deepest_level"]


def deepest_block(blk: Blocks, line: Line, k_free: np.ndarray):
    """The fine block lowest below the baseline ``line`` among those before the free part (and its
    first fine block, which may hold the final jump); the whole retract where no part is attached.

    Returns (kf, its depth below the baseline).
    """
    from ._kernels import deepest_block as compiled

    f = np.ascontiguousarray
    return compiled(blk.fmean, blk.fz, f(line.y0, dtype=float), f(line.slope, dtype=float),
                    f(line.x0, dtype=float), f(k_free, dtype=np.int64), blk.nf)


class Level(NamedTuple):
    """The deepest attached level per curve, in the detrended frame (the baseline is 0 there)."""

    depth: np.ndarray  # baseline minus the level at its height: F_crit (before the flags)
    z: np.ndarray  # height of the deepest level
    var: np.ndarray  # variance of the local estimate (the white noise's part)
    sharp: np.ndarray  # a sharp jump ends the bottom
    z_jump: np.ndarray  # height of that jump (half a step past the last attached sample); NaN if smooth
    kf: np.ndarray  # the deepest fine block
    block_depth: np.ndarray  # its depth below the baseline (the same for either method)
    noise: np.ndarray  # the noise sigma at the bottom: the free part's, or the window's if larger
    rail_run: np.ndarray  # the longest run of the window's samples at its least (0: under RAIL_RUN)



def deepest_level(blk: Blocks, line: Line, k_free: np.ndarray, sigma: np.ndarray,
                  var_w: np.ndarray, var_lf: np.ndarray, method: str) -> Level:
    """The deepest attached level of each curve of a chunk (the sections of the module docstring).

    Parameters
    ----------
    blk, line, k_free
        The chunk's blocks, its free baseline and the first free coarse block of each curve.
    sigma, var_w, var_lf
        The noise sigma and its white and low-frequency variances (the latter does not average out
        over the region).
    method
        ``"fit"`` or ``"min"`` (:data:`afmpipe.pulloff.METHODS`).
    """
    from ._kernels import window_level

    kf, depth0 = deepest_block(blk, line, k_free)
    f = np.ascontiguousarray
    out = window_level(blk.yr, blk.zr, f(blk.kend, dtype=np.int64), blk.b, blk.bf,
                              f(kf, dtype=np.int64), f(line.y0, dtype=float), f(line.slope, dtype=float),
                              f(line.x0, dtype=float), f(sigma, dtype=float), f(var_w, dtype=float),
                              f(var_lf, dtype=float), f(depth0, dtype=float), method == "fit")
    depth, z, var, sharp, z_jump, noise, rail_run = out.T
    return Level(depth, z, var, sharp.astype(bool), z_jump, kf, depth0, noise, np.ascontiguousarray(rail_run))
