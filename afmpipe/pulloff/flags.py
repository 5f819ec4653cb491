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
from .rows import gather, line_at, wls
from .segments import Approach, contact_samples
from .settings import CONTACT_FRACTION, CONTACT_SIGMA, FINE, LF_EXTRAPOLATION

__all__ = ["contact", "saturated"]


def _contact_line(blk: Blocks, kf: np.ndarray, depth: np.ndarray, sig_b: np.ndarray) -> np.ndarray:
    """Whether the coarse blocks from the retract's start to the deepest level's block fall along a
    line (a contact line) over at least three blocks, by ``2 CONTACT_SIGMA`` sigmas of the fall and by
    more than the level's own depth: the evidence of contact when the start alone is within the noise
    (a retract-only export at low S/N). A burst of ringing near the start spans too few blocks."""
    span = kf // FINE
    mask = blk.bvalid & (blk.kidx < span[:, None])
    y0, slope, x0, sw, sxx = wls(blk.zmean0, blk.bmean0, mask.astype(float))
    rows = blk.rows
    with np.errstate(invalid="ignore", divide="ignore"):
        dz = blk.zmean0[rows, np.minimum(span, blk.nb - 1)] - blk.zmean0[:, 0]
        fall = -slope * dz
        sd = sig_b * np.abs(dz) / np.sqrt(np.where(sxx > 0, sxx, np.inf))
        return (span >= 3) & (fall > 2 * CONTACT_SIGMA * sd) & (fall > depth)


def contact(blk: Blocks, line: Line, app: Approach, nret: np.ndarray, var_w: np.ndarray,
            var_lf: np.ndarray, kf: np.ndarray, depth: np.ndarray, level: np.ndarray):
    """Repulsive contact per curve: (contact force above the baseline, in the curve's unit; whether
    it is significant; whether the approach alone shows it). The retract's start is compared with the
    larger of the free baseline at the deepest level (with that extrapolation's uncertainty; carried
    on to the start, a noisy slope would move it far) and the approach's baseline; a retract whose
    start is above the baseline at all and falls along a contact line to the deepest level touched
    too."""
    m = contact_samples(nret)
    mm = int(m.max()) if m.size else 1
    y, ok = gather(blk.yr, np.zeros(len(m), dtype=np.int64), mm, blk.lim)
    z, okz = gather(blk.zr, np.zeros(len(m), dtype=np.int64), mm, blk.lim)
    ok &= okz & (np.arange(mm)[None, :] < m[:, None])
    start = line_at(y, ok, np.zeros(len(m)))
    z_ref = blk.fz[blk.rows, kf]  # the baseline where the level is (a noisy slope carried to the start
    z_ref = np.where(np.isfinite(z_ref), z_ref, blk.zmean0[:, 0])  # would move the reference by much)
    with np.errstate(invalid="ignore", divide="ignore"):
        above_ret = start - np.fmax(line.at(z_ref), app.end_baseline)
        above_app = app.end_force - app.end_baseline
        # the end of a line through m samples has twice the white noise of their mean; the
        # low-frequency noise does not average out; the baseline carried back to the start has
        # the uncertainty of an extrapolation (as f_crit_err's)
        # ... and a contact is at least CONTACT_FRACTION of the adhesion (at high S/N a tilt alone
        # would lift the start of a ramp that never touched above a few sigma)
        adhesion = np.fmax(np.where(np.isfinite(depth), depth, 0.0), np.where(np.isfinite(level), level, 0.0))
        least = CONTACT_FRACTION * np.maximum(adhesion, 0.0)
        # the approach's far baseline is a line through two blocks carried to the end: twice as far
        # from the middle block as from the far one (a variance of about 5 block variances)
        var_app = 4 * var_w / contact_samples(app.n) + var_lf + 5 * (var_w / blk.b + var_lf)
        by_app = above_app > np.fmax(CONTACT_SIGMA * np.sqrt(var_app), least)
        lever = (z_ref - line.x0) ** 2 / np.where(line.sxx > 0, line.sxx, np.inf)
        var_ref = line.sigma**2 * (1.0 / np.maximum(line.sw, 1e-300) + lever) + LF_EXTRAPOLATION * var_lf
        sd_start = np.sqrt(4 * var_w / ok.sum(1) + var_lf + var_ref)
        falls = (above_ret > np.fmax(sd_start, least)) & _contact_line(blk, kf, depth,
                                                                      np.sqrt(var_w / blk.b + var_lf))
        touched = by_app | (above_ret > np.fmax(CONTACT_SIGMA * sd_start, least)) | falls
    return np.fmax(above_ret, above_app), touched, by_app


def saturated(blk: Blocks, lev: Level) -> np.ndarray:
    """Detector saturation at the bottom (the window's least sample) or at the start of contact (the
    greatest of the retract's first two blocks): a run of equal samples a rail explains and the
    export's quantisation does not (module docstring); compiled
    (:func:`afmpipe.pulloff._kernels.saturated`, the bottom's run counted with the window)."""
    from ._kernels import saturated as compiled

    return compiled(blk.yr, np.ascontiguousarray(blk.kend, dtype=np.int64), blk.b, lev.rail_run)
