"""The pull-off methods, the public defaults and every tuning constant of the algorithm, in one place.

The constants are dimensionless (multiples of the noise sigma, fractions of the depth, counts of
blocks or samples); each says what it is for. The values were set on the generator
(:mod:`afmpipe.synth`) and checked on the real curves of other labs' instruments (see the README's
pull-off section and ``tests/test_pulloff_real.py``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from types import MappingProxyType

__all__ = [
    "METHODS",
    "DEFAULT_METHOD",
    "DEFAULT_MIN_SNR",
    "DEFAULT_EVENT_FRACTION",
    "DEFAULT_EVENT_SIGMA",
]

#: Methods offered: name -> one-line description.
METHODS: Mapping[str, str] = MappingProxyType({
    "fit": "deepest attached level from a local line or parabola fitted to the samples at the bottom "
    "(half a sample step past a sharp jump), never below the samples; robust tilted free baseline",
    "min": "raw deepest sample before the final detachment; robust tilted free baseline",
})
DEFAULT_METHOD = "fit"
#: S/N below which a curve gets the ``low_snr`` quality bit.
DEFAULT_MIN_SNR = 5.0
#: Smallest rupture event counted: this fraction of F_crit and this multiple of the fine-block noise.
DEFAULT_EVENT_FRACTION = 0.1
DEFAULT_EVENT_SIGMA = 5.0

# ---------------------------------------------------------------------------------------- blocks
#: Coarse blocks per retract (typical): a coarse block is about 1/32 of the retract, 4..64 samples.
N_BLOCKS = 32
MAX_BLOCK = 64
#: Fine blocks per coarse block (the events and the search for the deepest level use fine blocks).
FINE = 4
#: Curves per chunk of the vectorised core (the work arrays then stay in the CPU cache).
CHUNK = 1024
#: Threads working on chunks at once (a force map of 10^4 curves is ten chunks): the machine's
#: cores, at most 4, or ``AFMPIPE_PULLOFF_THREADS``. On a 2-core machine busy with other work two
#: threads still took 15 % off the map's time; ``1`` runs the chunks one after another.
def _threads() -> int:
    value = os.environ.get("AFMPIPE_PULLOFF_THREADS", "")
    try:
        return max(1, int(value))
    except ValueError:  # unset or not a number: the default
        return max(1, min(os.cpu_count() or 1, 4))


THREADS = _threads()
#: Fewest coarse blocks a retract must have to be analysed.
MIN_BLOCKS = 6

# -------------------------------------------------------------------------------------- baseline
#: Huber's constant (in robust sigmas) of the free baseline's IRLS.
HUBER_C = 1.5
#: Coarse blocks at the far end that are always free (unless a jump lies among them).
SEED_BLOCKS = 2
#: Rounds of trimming a slow recovery off the free part's start (each refits the line).
GROW_ROUNDS = 1
#: A block belongs to the free part while it lies within this many sigmas of the line.
FREE_SIGMA = 4.0
#: The free part's far half alone gives the line where its near half lies this many block sigmas
#: below it (a recovery still under way).
FAR_HALF_SIGMA = 3.0
#: The free part's slope is carried to the deepest level no farther than this many times the free
#: part's own length from its centre; beyond, its level alone is the baseline.
LEVER_SPANS = 1.3
#: Fewest free blocks for a baseline (else ``no_free_baseline``); the seed's two blocks must also
#: agree with each other (a jump inside them leaves no free part).
MIN_FREE_BLOCKS = 2
#: The low-frequency noise between the free part and the pull-off, relative to its residual
#: variance about the baseline (a random walk wanders further from a line fitted elsewhere);
#: calibrated on the generator's random-walk noise so that (F_est - F_true) / f_crit_err has unit
#: spread.
LF_EXTRAPOLATION = 10.0

# ------------------------------------------------------------------------------- the deepest level
#: The fine window around the deepest fine block, in coarse blocks, and where in it that block sits.
WINDOW_BLOCKS = 4
WINDOW_ANCHOR = 0.6
#: The running mean that finds the bottom: its width makes its noise this fraction of the depth.
SMOOTH_NOISE = 0.05
#: The bottom region: where the running mean lies within this fraction of the depth of its minimum
#: (or within 2 of its own sigmas).
BOTTOM_FRACTION = 0.2
#: A sharp jump ends the bottom region: a rise of this fraction of the depth ...
JUMP_FRACTION = 0.5
#: ... and of this many sigmas of the step statistic.
JUMP_SIGMA = 5.0
#: The local parabola replaces the local line where its curvature is this many standard errors.
CURVATURE_SIGMA = 3.0
#: The deepest level is never placed more than this many noise sigmas below the deepest sample.
BELOW_DATA_SIGMA = 3.0
#: A well's local model (parabola or hinge) is good to this fraction of the depth (the bias measured
#: on the generator's wells, ``afmpipe bench pulloff``); it counts in ``f_crit_err``.
WELL_MODEL = 0.003
#: The window's own noise replaces the free part's where it is this many times larger (ringing).
LOCAL_NOISE = 1.5

# ----------------------------------------------------------------------------------------- events
#: The share of the event threshold a coarse rise must reach for the fine blocks to be looked at.
COARSE_SHARE = 0.35

# ------------------------------------------------------------------------------------------ flags
#: No adhesion above the noise: F_crit below this many noise sigmas (F_crit is then NaN).
NO_ADHESION_SNR = 2.0
#: ``low_snr`` also where F_crit is below this many times its own uncertainty (not significant).
MIN_SIGNIFICANCE = 3.0
#: Repulsive contact: the approach's end or the retract's start above its baseline by this many
#: sigmas of the end of a line fitted to the samples compared.
CONTACT_SIGMA = 4.0
#: ... and by this fraction of the adhesion (a trigger force is not a tenth of the pull-off).
CONTACT_FRACTION = 0.1
#: Samples compared at the approach's end and the retract's start: 1/64 of the segment, 2..16 (few
#: enough that a burst of ringing some way into a retract that never touched is not among them).
CONTACT_SAMPLES = (64, 2, 16)
#: Fewest approach samples for the approach's contact test (a 1-point approach is no evidence).
MIN_APPROACH = 8
#: A rail: a run of at least this many equal samples at the extreme ...
RAIL_RUN = 4
#: ... and this many times the longest run of equal samples in the free part (quantisation).
RAIL_QUANTISATION = 3
