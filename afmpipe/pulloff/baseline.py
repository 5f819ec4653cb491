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

The code of these steps is in :mod:`._kernels`: :func:`~._kernels._free_baseline` (with
:func:`~._kernels._last_rise`, :func:`~._kernels._robust_line`, :func:`~._kernels._trim_tail`,
:func:`~._kernels._far_half_line`), :func:`~._kernels._level_only`, :func:`~._kernels._tail_variance`,
:func:`~._kernels._noise` and :func:`~._kernels._not_detached`, run per curve by
:func:`~._kernels.pulloff_rows`.

References
----------
[Tukey 1977] (the resistant line); [Huber 1981] (the M-estimator, IRLS); [Butt 2005] (the free part
of a force curve); see ``docs/references.md``.
"""

from __future__ import annotations

__all__: list[str] = []
