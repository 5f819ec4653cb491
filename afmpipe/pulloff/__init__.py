"""Pull-off force F_crit from the retract segment of each curve, vectorised over curves.

The definition
--------------
Force (positive = repulsive) against piezo height z (larger = farther from the sample), the retract
in the order the samples were taken: the contact line (the force falls as the piezo pulls away),
the attached part below the baseline (adhesion: one level with a sharp jump-off, a smooth well, or
the teeth of a sawtooth as a neck or tether stretches and ruptures), the final detachment, and the
free part, where the lever follows the baseline ``B(z) = a + b z`` (tilt and a drift linear in time
are both linear in z along a ramp at constant speed) plus noise::

    F ^
      |\\  contact line
      | \\
    --+--\\-----------------------------------------------  B(z), free baseline (fitted far out)
      |   \\          _/|    |‾‾|___   ... free part
      |    \\      __/  |    |   ‾‾ ‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾‾
      |     \\  __/     |____|    <- the last rupture: f_last, detach_height
      |      \\/        <- the deepest attached level L at deepest_height: F_crit = B - L
      +------------------------------------------------------------> z

    F_crit = B(z*) - L(z*) > 0   [N],   z* = deepest_height

the maximum adhesion: the free baseline minus the **deepest attached force level** before the final
detachment (the deepest tooth of a sawtooth, not its last, shallower one), estimated robustly
against noise from a local fit to the samples at the bottom, never below what the samples show.
A curve without adhesion above the noise has F_crit NaN, never <= 0. References: [Butt 2005].

*JPK Data Processing.* Its "adhesion" is the baseline-corrected minimum of the retract (the
baseline an offset, or offset and tilt, fitted to a chosen far range). F_crit is that quantity with
the minimum taken robustly (a local fit instead of one sample, whose noise biases the minimum deep
by 2-3 sigma) and the far range found by the curve itself (where the free lever starts); method
``"min"`` is JPK DP's convention with our tilted baseline. *nanite* [nanite]: the same signs
(compressive force positive) and segment names; nanite's force offset is the approach's mean before
the contact point, ours the retract's own free part, because drift and hysteresis make the two
baselines differ (by several noise sigmas on QI data).

The algorithm (one chunk of curves of one length at a time)
-----------------------------------------------------------
1. **Calibration**: the rawest deflection (``deflection_raw``) is processed in its own unit and the
   results multiplied by newtons per raw unit (:func:`afmpipe.curves.force_factor`): F_crit is
   linear in the deflection, so this is exact and saves a pass over the data.
2. **Segments** (:mod:`.segments`): the retract moved to the front, oriented contact -> free; the
   approach's far baseline and its last samples (a missing approach is noted: ``n_approach = 0``).
3. **Blocks** (:mod:`.blocks`): one pass gives fine-block means (blocks of ~retract/128 samples);
   coarse blocks (~retract/32) are made of them.
4. **Free baseline and noise** (:mod:`.baseline`): the free part starts after the last rise of the
   coarse block means that starts below the far end's level (the final detachment, found without a
   baseline), less a slow recovery at its start; the baseline is its robust (Huber) line, or the
   line of its far half where the near half still recovers, or its level alone where it is too
   short to carry a slope to the pull-off; the noise sigma from the within-block variance and the
   blocks' scatter about the line.
5. **Deepest level** (:mod:`.levels`): the deepest fine block below the baseline before the free
   part, a full-resolution window around it, a noise-scaled running mean to find the bottom
   region, a sharp jump ending it, and a local line or parabola fitted to the region's samples.
6. **Events** (:mod:`.events`): every rise of the fine-block means that starts below the baseline:
   the count, the last (final detachment) and the adhesion just before it.
7. **Flags** (:mod:`.flags` and :mod:`.core`): contact, saturation and the rest below.

All of steps 3-7 run for one curve after another in one compiled function
(:func:`afmpipe.pulloff._kernels.pulloff_rows`, cached on disk: only a machine's first process
compiles it) while the curve's rows are in the CPU cache; NumPy then forms the flags and the
uncertainty from its few numbers per curve. The tuning constants of :mod:`.settings` reach the
compiled code as an argument, so a changed setting takes effect at once. numba is imported on the
first pull-off, never by ``afmpipe --help``.

Noise sigma: the baseline residual standard deviation at full resolution (white within-block
variance plus the excess variance of the free block means). S/N = F_crit / sigma. ``f_crit_err``
combines the baseline's prediction variance at z*, the local fit's variance (and, past a sharp jump,
the half-step's) and the low-frequency noise between the free part and z*.

The bias of the deepest-level estimator (the local fit on a noise-selected region) is measured on
the generator by ``afmpipe bench pulloff`` (column ``bias``) and is bounded in
``tests/test_pulloff.py``.

Quality bits (:data:`afmpipe.curves.QUALITY_FLAGS`, OR-ed into any existing ``quality``):
``no_retract`` (no retract samples), ``no_free_baseline`` (fewer than 3 free blocks after the final
detachment, or a retract too short to analyse), ``not_detached`` (the ramp ended in contact),
``saturated`` (a detector rail at the bottom or at the top of contact; not an export's rounding),
``multiple_events`` (more than one rupture), ``low_snr`` (S/N below ``min_snr``), ``uncalibrated``
(no spring constant / sensitivity), ``no_contact`` (neither the approach nor the retract's start
reached repulsive contact), ``no_adhesion`` (F_crit below 2 noise sigmas). F_crit is NaN where it
is undefined: no retract, no free baseline, not detached, no contact, no adhesion, uncalibrated.
Which flags keep a curve out of the humidity fit is :mod:`afmpipe.quality`'s policy.

The modules are internal; the public names are those below.

References
----------
[Butt 2005] (the pull-off force and the parts of a force curve); [nanite], [afmformats] (the
force-curve conventions: baseline, segments); see ``docs/references.md``.
"""

from __future__ import annotations

from .core import RESULT_KEYS, pulloff_arrays
from .extract import CARRIED_VARIABLES, RESULT_ATTRS, extract_pulloff
from .settings import DEFAULT_EVENT_FRACTION, DEFAULT_EVENT_SIGMA, DEFAULT_METHOD, DEFAULT_MIN_SNR, METHODS

__all__ = [
    "extract_pulloff",
    "pulloff_arrays",
    "METHODS",
    "DEFAULT_METHOD",
    "DEFAULT_MIN_SNR",
    "DEFAULT_EVENT_FRACTION",
    "DEFAULT_EVENT_SIGMA",
    "CARRIED_VARIABLES",
    "RESULT_ATTRS",
    "RESULT_KEYS",
]
