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

The code of these steps is in :mod:`._kernels`: :func:`~._kernels._deepest_block` (section 1) and
:func:`~._kernels._window_level` (sections 2-5), run per curve by :func:`~._kernels.pulloff_rows`.

References
----------
[Butt 2005] (the pull-off and the jump-off of the lever); [Savitzky & Golay 1964] (local polynomial
fits to noisy samples); see ``docs/references.md``.
"""

from __future__ import annotations

__all__: list[str] = []
