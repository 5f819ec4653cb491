"""Rupture events: every step of a sawtooth, counted on the fine-block means.

An event is a rise of the force less the baseline at a fine-block boundary (the mean over the next
coarse block's width minus the mean over the previous one, or the same with each side a line, for a
step on a slope) that starts below the baseline; both the rise and the depth it starts from exceed
``event_sigma`` sigmas of the rise and ``event_fraction`` of F_crit. Each event is the largest
rise within one coarse block either side (a smooth flank, or a jump and its ringing, is one
event). The events are
counted from the start of the retract to one coarse block into the free part, so every tooth of a
tether counts, before and after the deepest one; the last is the final detachment.

The code is in :mod:`._kernels`: :func:`~._kernels._events`, the coarse test
:func:`~._kernels._single_rise` (curves with one rise at most need no fine look; its share of the
threshold is ``COARSE_SHARE``) and the fine look :func:`~._kernels._fine_events` with
:func:`~._kernels._rises`, run per curve by :func:`~._kernels.pulloff_rows`.

References
----------
[Butt 2005] (rupture events in retract curves); see ``docs/references.md``.
"""

from __future__ import annotations

__all__: list[str] = []
