"""The segments of each curve the pull-off needs: the retract, oriented contact -> free, and the two
ends of the approach (its far baseline and its last samples, for the contact test).

Segments are blocks in time order (:data:`afmpipe.curves.SEGMENTS`: -1 padding, 0 approach,
1 dwell, 2 retract). A curve may have no approach (a retract-only export): that is noted
(``n_approach = 0``), not an error.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..curves import SEGMENTS
from .settings import CONTACT_SAMPLES, MIN_APPROACH

__all__ = ["retract_block", "Approach", "ApproachPlan", "approach_plan", "approach_rows", "contact_samples"]

_RETRACT = SEGMENTS["retract"]
_APPROACH = SEGMENTS["approach"]


def retract_block(y: np.ndarray, z: np.ndarray, seg: np.ndarray):
    """Retract samples of each row moved to the front and oriented contact -> free.

    The retract is taken as one block from its first sample to its last. Returns (yr, zr, nret,
    first): arrays N x Lr (NaN past each curve's ``nret``), views when every curve has the same
    retract (force maps), a gathered copy otherwise; and the retract's first sample in the row.
    """
    n, length = y.shape
    if n == 0 or length == 0:
        zero = np.zeros(n, dtype=np.int64)
        return np.empty((n, 0)), np.empty((n, 0)), zero, zero
    rows = np.arange(n)
    first = seg.argmax(1)  # the largest code: the first retract sample
    has = seg[rows, first] == _RETRACT
    ends_in_retract = seg[:, -1] == _RETRACT
    last = np.full(n, length - 1)
    odd = np.flatnonzero(has & ~ends_in_retract)
    if odd.size:  # retract followed by something else: find its end the slow way
        r = seg[odd] == _RETRACT
        last[odd] = length - 1 - r[:, ::-1].argmax(1)
    nret = np.where(has, last - first + 1, 0)
    first = np.where(has, first, 0)
    if not has.any():
        return np.empty((n, 0)), np.empty((n, 0)), nret, first
    flip = has & (z[rows, last] < z[rows, first])
    if has.all() and not flip.any() and (first == first[0]).all() and (last == last[0]).all():
        return y[:, first[0] : last[0] + 1], z[:, first[0] : last[0] + 1], nret, first
    lr = int(nret.max())
    j = np.arange(lr)[None, :]
    idx = np.where(flip[:, None], last[:, None] - j, first[:, None] + j)
    inside = j < nret[:, None]
    idx = np.clip(idx, 0, length - 1)
    keep = inside & (np.take_along_axis(seg, idx, axis=1) == _RETRACT)
    yr = np.where(keep, np.take_along_axis(y, idx, axis=1), np.nan)
    zr = np.where(keep, np.take_along_axis(z, idx, axis=1), np.nan)
    return yr, zr, nret, first


def contact_samples(n: np.ndarray) -> np.ndarray:
    """Samples compared for contact at a segment's end: 1/64 of it, 2..16 (:data:`CONTACT_SAMPLES`)."""
    per, lo, hi = CONTACT_SAMPLES
    return np.clip(n // per, lo, hi)


class Approach(NamedTuple):
    """The approach's ends: its sample count, the force at its last sample (from a line through its
    last samples) and where its far baseline (a line through a block at its far end and one at its
    middle) puts it."""

    n: np.ndarray  # approach samples (0: none recorded)
    end_force: np.ndarray  # the line through the last contact_samples(n) samples at the last one (NaN: none)
    end_baseline: np.ndarray  # the far baseline extrapolated to the last sample's height (NaN without)


def _approach_span(seg: np.ndarray, first_retract: np.ndarray | None):
    """(samples, first sample) of each row's approach. Where the approach starts the row and runs up
    to the retract's first sample (no dwell), that sample's index is its length: no pass over the
    segment codes; the other rows the slow way."""
    n = seg.shape[0]
    n_app = np.zeros(n, dtype=np.int64)
    first = np.zeros(n, dtype=np.int64)
    if first_retract is not None and seg.shape[1]:
        rows = np.arange(n)
        fast = (seg[:, 0] == _APPROACH) & (first_retract > 0)
        fast &= seg[rows, np.maximum(first_retract - 1, 0)] == _APPROACH
        n_app[fast] = first_retract[fast]
        slow = np.flatnonzero(~fast)
    else:
        slow = np.arange(n)
    if slow.size:
        is_app = seg[slow] == _APPROACH
        n_app[slow], first[slow] = is_app.sum(1), is_app.argmax(1)
    return n_app, first


class ApproachPlan(NamedTuple):
    """Which samples :func:`approach_rows` averages, per curve: the approach's sample count and first
    sample, the contact samples at its end, and the far blocks' width (one for all curves)."""

    n: np.ndarray
    first: np.ndarray
    m: np.ndarray
    width: int
    m_max: int

    def rows(self, rows) -> ApproachPlan:
        """The plan of some curves (``rows``: a slice or indices), the width kept."""
        return self._replace(n=self.n[rows], first=self.first[rows], m=self.m[rows])


def approach_plan(seg: np.ndarray | None, block: int, first_retract: np.ndarray | None = None,
                  n_rows: int = 0) -> ApproachPlan:
    """The :class:`ApproachPlan` of every curve (``n_rows``: their number when ``seg`` is None); the
    far blocks are ``block`` samples wide, or an eighth of the shortest usable approach."""
    if seg is None or seg.shape[0] == 0:
        zero = np.zeros(n_rows if seg is None else 0, dtype=np.int64)
        return ApproachPlan(zero, zero, zero, 2, 0)
    n_app, first = _approach_span(seg, first_retract)
    ok = n_app >= MIN_APPROACH
    width = max(2, int(min(block, max(int(n_app[ok].min()) // 8, 2)))) if ok.any() else 2
    m = contact_samples(n_app)
    as_int = np.ascontiguousarray
    return ApproachPlan(n_app, as_int(first, dtype=np.int64), as_int(m, dtype=np.int64), width,
                        int(m.max()) if ok.any() else 0)


def approach_rows(y: np.ndarray, z: np.ndarray, plan: ApproachPlan) -> Approach:
    """The approach segment's far baseline and last samples of the curves of ``plan`` (no approach:
    NaN, n = 0); each curve's result depends on its own rows only.

    The approach is the block of samples labelled approach, in time order far -> contact; the line
    through its last ``contact_samples(n)`` samples, at the last one (the turning point), is compared
    with the line through the means of ``plan.width`` samples at its start and at its middle (the far
    part, away from any long-range attraction).
    """
    nan = np.full(y.shape[0], np.nan)
    ok = plan.n >= MIN_APPROACH
    if not ok.any():
        return Approach(plan.n, nan, nan)
    from ._kernels import approach_means

    # the block means at the start and the middle, the line through the last m samples at the last
    ends = approach_means(y, z, plan.first, np.ascontiguousarray(plan.n, dtype=np.int64), plan.width,
                          plan.m, plan.m_max)
    far_y, far_z, mid_y, mid_z, end_y, end_z = ends.T
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (mid_y - far_y) / (mid_z - far_z)
    slope = np.where(np.isfinite(slope), slope, 0.0)
    base = far_y + slope * (end_z - far_z)
    return Approach(plan.n, np.where(ok, end_y, np.nan), np.where(ok, base, np.nan))
