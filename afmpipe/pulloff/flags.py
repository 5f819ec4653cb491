"""The tests behind the quality bits that need more than a threshold: contact and saturation.

* **Contact.** A curve touched the sample when its approach ends above the approach's far baseline,
  or its retract starts above its free baseline (and above the approach's baseline, where there is
  an approach), by ``CONTACT_SIGMA`` sigmas of the end of a line through the first (last) 1/64 of
  the segment's samples (2..16) and by ``CONTACT_FRACTION`` of the adhesion; or its retract starts
  above the baseline and falls along a contact line to the deepest level, by more than that
  level's depth. A ramp that stopped
  short of the sample shows neither (only the lever's ringing on the retract): ``no_contact``.
  A retract that starts in contact with no approach recorded is a valid curve.
* **Saturation.** A detector rail is a run of equal samples at the extreme (the retract's minimum
  at the bottom, or its maximum at the start of contact) of at least ``RAIL_RUN`` samples and
  ``RAIL_QUANTISATION`` times the longest run of equal samples in the free part: an export printed
  with few decimals repeats values everywhere, a rail only at the extreme.

References
----------
[Butt 2005] (contact, the contact line and the detector's linear range); see ``docs/references.md``.
"""

from __future__ import annotations

import numpy as np

from .baseline import Line
from .blocks import Blocks
from .levels import Level
from .segments import Approach, contact_samples

__all__ = ["contact", "saturated"]


def contact(blk: Blocks, line: Line, app: Approach, nret: np.ndarray, var_w: np.ndarray,
            var_lf: np.ndarray, kf: np.ndarray, depth: np.ndarray, level: np.ndarray):
    """Repulsive contact per curve: (contact force above the baseline, in the curve's unit; whether
    it is significant; whether the approach alone shows it). The retract's start (the line through
    its first ``contact_samples(nret)`` samples, at the first) is compared with the larger of the
    free baseline at the deepest level (with that extrapolation's uncertainty; carried on to the
    start, a noisy slope would move it far) and the approach's baseline; the approach's end (the
    end of a line: twice the white noise of a mean; the low-frequency noise does not average out)
    with the approach's far baseline (a line through two blocks carried to the end); each by
    ``CONTACT_SIGMA`` sigmas and by ``CONTACT_FRACTION`` of the adhesion (at high S/N a tilt alone
    would lift the start of a ramp that never touched above a few sigma). A retract whose start is
    above the baseline at all and whose coarse blocks fall along a line (over three blocks at
    least, by ``2 CONTACT_SIGMA`` sigmas of the fall and by more than the level's depth) down to
    the deepest level touched too: the evidence of contact when the start alone is within the
    noise (a retract-only export at low S/N; a burst of ringing spans too few blocks). Compiled:
    :func:`afmpipe.pulloff._kernels.contact`."""
    from ._kernels import contact as compiled

    f = np.ascontiguousarray
    lines = np.column_stack([np.asarray(c, dtype=float) for c in line])
    return compiled(blk.yr, blk.zr, f(contact_samples(nret), dtype=np.int64), blk.fz, blk.zmean0, blk.bmean0,
                    blk.bvalid, blk.b, lines, f(app.end_force, dtype=float), f(app.end_baseline, dtype=float),
                    f(contact_samples(app.n), dtype=np.int64), f(var_w, dtype=float), f(var_lf, dtype=float),
                    f(kf, dtype=np.int64), f(depth, dtype=float), f(level, dtype=float))


def saturated(blk: Blocks, lev: Level) -> np.ndarray:
    """Detector saturation at the bottom (the window's least sample) or at the start of contact (the
    greatest of the retract's first two blocks): a run of equal samples a rail explains and the
    export's quantisation does not (module docstring); compiled
    (:func:`afmpipe.pulloff._kernels.saturated`, the bottom's run counted with the window)."""
    from ._kernels import saturated as compiled

    return compiled(blk.yr, np.ascontiguousarray(blk.kend, dtype=np.int64), blk.b, lev.rail_run)
