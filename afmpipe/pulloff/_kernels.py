"""The compiled kernels of the pull-off: every step of one curve in one pass while its rows are in cache.

:func:`pulloff_rows` runs the steps of the algorithm (the sections of :mod:`afmpipe.pulloff`) on
each curve in turn, writing a few numbers per curve (:data:`COLUMNS`); :mod:`afmpipe.pulloff.core`
turns them into the flags and the uncertainty. Each step is one function of one curve, the one
copy of that step:

* :func:`_block_row` -- the one pass over the retract: fine-block means of force and height and
  the coarse means made of them (:mod:`.blocks`).
* :func:`_not_detached`, :func:`_tail_variance`, :func:`_free_baseline`, :func:`_level_only`,
  :func:`_noise` -- the free part, its robust line (the last rise, the robust (Huber) line from
  Tukey's resistant start, the trimmed recovery, the far half's line), its level alone where its
  slope cannot be carried to the pull-off, and the noise (:mod:`.baseline`).
* :func:`_deepest_block`, :func:`_window_level` -- the deepest level at full resolution
  (:mod:`.levels`): the window detrended by the free baseline, the ringing test and the window's
  noise, the running mean and the bottom region, the sharp jump ending it, and the local line /
  parabola / hinge fit.
* :func:`_events` -- the rupture events (:mod:`.events`): the coarse test and the fine look.
* :func:`_contact`, :func:`_saturated` -- repulsive contact and the detector rails (:mod:`.flags`).
* :func:`approach_means` -- the approach's ends (:mod:`.segments`; it reads the approach, not the
  retract).

The tuning constants come in as one argument, the settings vector ``P`` (:data:`SETTINGS`,
:func:`settings_vector`), never as globals: numba freezes a global into the machine code it caches
on disk and keys that cache on this file alone. numba compiles the kernels on first use and caches
them (``cache=True``), so only the first process on a machine pays the compile time; importing this
module imports numba (0.3-0.5 s), so it is imported only when a pull-off is computed.

``error_model="numpy"``: a division by zero gives inf or NaN, as in NumPy, where the result is then
masked. ``nogil``: the chunks of a force map run on threads
(:func:`afmpipe.pulloff.core._map_chunks`); a kernel itself is serial (a ``prange`` over blocks of
64 curves, each with its own scratch rows, gave the same results and the same time as this thread
pool on the shared 2-core machine, and cost 30 s more compiling on a machine's first run).

References
----------
[numba] (``njit``); [Tukey 1977] (the resistant line); [Huber 1981] (the M-estimator, IRLS);
[Hoare 1961] (quickselect); [Savitzky & Golay 1964] (local polynomial fits); see
``docs/references.md``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["pulloff_rows", "COLUMNS", "WINDOW_RESULTS", "SETTINGS", "settings_vector", "approach_means"]

#: The tuning constants of :mod:`afmpipe.pulloff.settings` the kernels use, in the order of the
#: settings vector every kernel takes as its argument ``P`` (:func:`settings_vector`). They are
#: arguments, not globals: numba would freeze a global into the machine code it caches on disk, and
#: its cache is keyed on this file only, so a changed setting would leave stale compiled kernels.
SETTINGS = (
    "FINE", "BELOW_DATA_SIGMA", "BOTTOM_FRACTION", "CONTACT_FRACTION", "CONTACT_SIGMA",
    "CURVATURE_SIGMA", "FAR_HALF_SIGMA", "FREE_SIGMA", "GROW_ROUNDS", "HUBER_C", "JUMP_FRACTION",
    "JUMP_SIGMA", "LEVER_SPANS", "LF_EXTRAPOLATION", "LOCAL_NOISE", "MIN_FREE_BLOCKS",
    "RAIL_QUANTISATION", "RAIL_RUN", "SEED_BLOCKS", "SMOOTH_NOISE", "WELL_MODEL", "WINDOW_ANCHOR",
    "WINDOW_BLOCKS", "COARSE_SHARE"
)
(
    _FINE, _BELOW_DATA_SIGMA, _BOTTOM_FRACTION, _CONTACT_FRACTION, _CONTACT_SIGMA, _CURVATURE_SIGMA,
    _FAR_HALF_SIGMA, _FREE_SIGMA, _GROW_ROUNDS, _HUBER_C, _JUMP_FRACTION, _JUMP_SIGMA, _LEVER_SPANS,
    _LF_EXTRAPOLATION, _LOCAL_NOISE, _MIN_FREE_BLOCKS, _RAIL_QUANTISATION, _RAIL_RUN, _SEED_BLOCKS,
    _SMOOTH_NOISE, _WELL_MODEL, _WINDOW_ANCHOR, _WINDOW_BLOCKS, _COARSE_SHARE
) = range(len(SETTINGS))


def settings_vector() -> np.ndarray:
    """The settings vector ``P``: :data:`SETTINGS` read from :mod:`afmpipe.pulloff.settings` now (a
    setting changed in this process changes the next result)."""
    from . import settings

    return np.array([float(getattr(settings, name)) for name in SETTINGS])


_JIT = {"cache": True, "error_model": "numpy", "nogil": True}
_SQRT6, _SQRT_2_PI = math.sqrt(6.0), math.sqrt(2.0 / math.pi)  # mean |N(0, 6)| = sqrt(6) sqrt(2/pi)


@njit(**_JIT)
def _clip(x, lo, hi):  # pragma: no cover - compiled
    """``np.clip`` of a scalar (NaN stays NaN; ``hi`` wins where lo > hi)."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


# ------------------------------------------------------------------------------------------ blocks
@njit(**_JIT)
def _block_row(yr, zr, i, bf, nf, fine, fmean, fz, bmean, zmean, bmean0, zmean0, bvalid):  # pragma: no cover
    """The one pass over row ``i``'s retract: its fine-block means of force (``nf`` blocks of ``bf``
    samples; NaN where a block holds a NaN) and height (the mean of the block's first and last
    sample: z is smooth within a block), and the coarse blocks of ``fine`` fine ones (their force
    mean, their height from the first and last fine block; ``bvalid`` where both are finite, NaN
    force where not, and finite copies ``bmean0`` / ``zmean0``, 0 where invalid). Returns ``kend``,
    the last valid coarse block (0 for none)."""
    nb = nf // fine
    for j in range(nf):
        s = 0.0
        base = j * bf
        for k in range(bf):
            s += yr[i, base + k]
        fmean[j] = s / bf
        fz[j] = 0.5 * (zr[i, base] + zr[i, base + bf - 1])
    kend = 0
    for k in range(nb):
        s = 0.0
        for q in range(fine):
            s += fmean[k * fine + q]
        zk = 0.5 * (fz[k * fine] + fz[k * fine + fine - 1])
        valid = np.isfinite(s / fine) and np.isfinite(zk)
        bvalid[k] = valid
        bmean[k] = s / fine if valid else np.nan
        zmean[k] = zk
        bmean0[k] = bmean[k] if valid else 0.0
        zmean0[k] = zk if valid else 0.0
        if valid:
            kend = k
    for j in range(nf):  # the coarse means were made of the raw fine ones, as the definition says
        if not (np.isfinite(fmean[j]) and np.isfinite(fz[j])):
            fmean[j] = np.nan
            fz[j] = np.nan
    return kend


@njit(**_JIT)
def _deepest_block(fmean, fz, y0, slope, x0, k_free, nf, fine):  # pragma: no cover - compiled
    """The fine block lowest below the baseline ``y0 + slope (z - x0)`` among those before the free
    part (and its first fine block, which may hold the final jump), the whole retract where no part
    is attached (``k_free`` 0): (kf, its depth below the baseline)."""
    lim = fine * k_free + 1 if k_free > 0 else nf
    best, at, v_at = np.inf, 0, fmean[0] - (y0 + slope * (fz[0] - x0))
    for j in range(min(lim, nf)):
        v = fmean[j] - (y0 + slope * (fz[j] - x0))
        if np.isfinite(v) and v < best:
            best, at, v_at = v, j, v
    return at, -v_at


# ------------------------------------------------------------------------------- the window (2-3)
@njit(**_JIT)
def _window(yr, zr, i, w0, width, last_valid, y0, slope, x0, y, ok, yd, c, cn):  # pragma: no cover
    """Fill row ``i``'s window: raw samples ``y`` (the row's nearest sample outside it), ``ok``,
    ``yd`` detrended by the baseline (0 where invalid), cumulative sums ``c`` and counts ``cn``; in
    the same pass, the mean magnitude of the second differences of ``yd`` (a ringing lever's, a
    jump's or a kink's) and the least valid sample with its count (the bottom's rail,
    :func:`_rail_length`). Returns (z0, dzw: the height at the first column and per column, the
    ringing, the least sample, its count)."""
    lr = yr.shape[1]
    ia = min(max(w0, 0), last_valid)
    ib = min(max(w0 + width - 1, 0), last_valid)
    za, zb = zr[i, ia], zr[i, ib]
    dzw = (zb - za) / (ib - ia) if ib > ia else 0.0
    z0 = za - (ia - w0) * dzw
    b0 = y0 + slope * (z0 - x0)
    db = slope * dzw
    c[0] = 0.0
    cn[0] = 0.0
    ring = 0.0
    low, count = np.inf, 0
    for j in range(width):
        col = w0 + j
        v = yr[i, min(max(col, 0), lr - 1)]
        good = (0 <= col) and (col < lr) and np.isfinite(v)
        y[j] = v
        ok[j] = good
        yd[j] = (v - b0) - db * j if good else 0.0
        c[j + 1] = c[j] + yd[j]
        cn[j + 1] = cn[j] + (1.0 if good else 0.0)
        if j >= 2:
            ring += abs((yd[j] - yd[j - 1]) - (yd[j - 1] - yd[j - 2]))
        if good:
            if v < low:
                low, count = v, 1
            elif v == low:
                count += 1
    return z0, dzw, ring / max(width - 2, 1), low, count


@njit(**_JIT)
def _select(buf, cnt, k):  # pragma: no cover - compiled
    """The ``k``-th smallest of the first ``cnt`` entries of ``buf`` by quickselect [Hoare 1961],
    reordering them so that those after position ``k`` are not smaller (no NaN among them)."""
    left, right = 0, cnt - 1
    while left < right:
        pivot = buf[(left + right) // 2]
        i, j = left, right
        while i <= j:
            while buf[i] < pivot:
                i += 1
            while buf[j] > pivot:
                j -= 1
            if i <= j:
                buf[i], buf[j] = buf[j], buf[i]
                i += 1
                j -= 1
        if k <= j:
            right = j
        elif k >= i:
            left = i
        else:
            break
    return buf[k]


@njit(**_JIT)
def _least_from(buf, start, cnt):  # pragma: no cover - compiled
    """The least of ``buf[start:cnt]``."""
    v = np.inf
    for q in range(start, cnt):
        if buf[q] < v:
            v = buf[q]
    return v


@njit(**_JIT)
def _median_select(buf, cnt):  # pragma: no cover - compiled
    """Median of the first ``cnt`` entries of ``buf`` (reordered in place; NaN if none): the lower
    middle value by quickselect and the upper one as the least value after it."""
    if cnt == 0:
        return np.nan
    lo_k = (cnt - 1) // 2
    vlo = _select(buf, cnt, lo_k)
    if cnt % 2 == 1:
        return vlo
    return 0.5 * (vlo + _least_from(buf, lo_k + 1, cnt))


@njit(**_JIT)
def _window_noise(yd, ok, width, buf):  # pragma: no cover - compiled
    """Noise of one sample from the window's second differences: 1.4826 x MAD / sqrt 6."""
    cnt = 0
    for j in range(width - 2):
        if ok[j] and ok[j + 1] and ok[j + 2]:
            buf[cnt] = abs(yd[j + 2] - 2 * yd[j + 1] + yd[j])
            cnt += 1
    sd = 1.4826 * _median_select(buf, cnt) / math.sqrt(6.0)
    return sd if np.isfinite(sd) else 0.0


@njit(**_JIT)
def _halfwidth(sigma, depth, width, P):  # pragma: no cover - compiled
    """Half-width of the running mean whose noise is ``SMOOTH_NOISE`` x the depth: 1..width/8."""
    w = np.ceil((sigma / (P[_SMOOTH_NOISE] * max(depth, 0.0))) ** 2)
    w = min(w, float(width)) if np.isfinite(w) else float(width)
    return int(_clip((w - 1) // 2, 1.0, float(max(1, width // 8))))


@njit(**_JIT)
def _bottom_region(c, cn, ok, width, hw, sigma, s, P):  # pragma: no cover - compiled
    """The running mean of ``2 hw + 1`` samples (``s``, +inf where invalid) and the run around its
    minimum within ``BOTTOM_FRACTION`` of its depth (or two of its sigmas): (first, last, depth)."""
    h = min(hw, (width - 1) // 2)
    i0, low = 0, np.inf
    for j in range(width):
        lo, hi = max(j - h, 0), min(j + h + 1, width)
        k = cn[hi] - cn[lo]
        v = (c[hi] - c[lo]) / k if (k > 0 and ok[j]) else np.inf
        s[j] = v
        if v < low or j == 0:  # the first least (a register, not a reload of s[i0])
            i0, low = j, v
    depth = -low
    thr = low + max(P[_BOTTOM_FRACTION] * max(depth, 0.0), 2 * sigma / math.sqrt(2 * hw + 1))
    first, last = 0, width - 1
    for j in range(i0 - 1, -1, -1):
        if not s[j] <= thr:
            first = j + 1
            break
    for j in range(i0 + 1, width):
        if not s[j] <= thr:
            last = j - 1
            break
    return first, last, depth


@njit(**_JIT)
def _mean_between(c, cn, width, lo, hi):  # pragma: no cover - compiled
    """Mean of the valid detrended samples in columns [lo, hi) (NaN where none)."""
    lo, hi = min(max(lo, 0), width), min(max(hi, 0), width)
    k = cn[hi] - cn[lo]
    return (c[hi] - c[lo]) / k if k > 0 else np.nan


@njit(**_JIT)
def _jump_end(c, cn, width, last, hw, depth, sigma_w, P):  # pragma: no cover - compiled
    """The largest step (mean of the next h samples minus the mean of the last h, h = hw + 1)
    within h samples of the region's end: (p, the last attached sample; whether it is sharp)."""
    h = hw + 1
    best, p_best = -np.inf, last - h
    for p in range(last - h, last + h + 1):
        if p + 1 - h < 0 or p + h >= width:
            continue
        step = _mean_between(c, cn, width, p + 1, p + 1 + h) - _mean_between(c, cn, width, p + 1 - h, p + 1)
        if np.isfinite(step) and step > best:
            best, p_best = step, p
    sharp = (best > P[_JUMP_FRACTION] * depth) and (best > P[_JUMP_SIGMA] * sigma_w * math.sqrt(2.0 / h))
    return p_best, sharp


# ------------------------------------------------------------------------------- local fits (5)
@njit(**_JIT)
def _power_sums(yd, ok, width, first, last, centre, scale, out):  # pragma: no cover - compiled
    """Sums over the region [first, last] (valid samples): of u^p (p = 0..4), of y u^p (p = 0..2)
    and of y^2, u = (column - centre) / scale, into ``out[0:8]``. The raw moments are taken about
    the window's middle and moved to u by the binomial expansion (no cancellation of the offset)."""
    mid = 0.5 * (width - 1)
    r = out[9:14]
    ry = out[14:17]
    r[:] = 0.0
    ry[:] = 0.0
    yy = 0.0
    for j in range(max(first, 0), min(last, width - 1) + 1):
        if not ok[j]:
            continue
        x = j - mid
        v = yd[j]
        xp = 1.0
        for p in range(5):
            r[p] += xp
            if p < 3:
                ry[p] += v * xp
            xp *= x
        yy += v * v
    cc = centre - mid
    for p in range(5):
        out[p] = _shifted(r, p, cc) / scale**p
    for p in range(3):
        out[5 + p] = _shifted(ry, p, cc) / scale**p
    out[8] = yy


@njit(**_JIT)
def _shifted(r, p, cc):  # pragma: no cover - compiled
    """sum_k C(p, k) (-cc)^(p-k) r_k: the p-th moment about ``cc`` from raw moments about 0."""
    acc = 0.0
    binom = 1.0
    for k in range(p + 1):
        acc += binom * (-cc) ** (p - k) * r[k]
        binom = binom * (p - k) / (k + 1)
    return acc


@njit(**_JIT)
def _line_fit(sm, ua, ue):  # pragma: no cover - compiled
    """The least-squares line's minimum over [ua, ue] (at an end): (value, at, var, rss, slope)."""
    s0, s1, s2, t0, t1, yy = sm[0], sm[1], sm[2], sm[5], sm[6], sm[8]
    sxx = s2 - s1 * s1 / s0
    a1 = (t1 - s1 * t0 / s0) / sxx if sxx > 0 else 0.0
    a0 = t0 / s0 - a1 * s1 / s0
    at = ue if a1 < 0 else ua
    var = 1.0 / s0 + (at - s1 / s0) ** 2 / (sxx if sxx > 0 else np.inf)
    rss = yy - a0 * t0 - a1 * (t1 - s1 * a0) - a1 * a0 * s1
    return a0 + a1 * at, at, var, rss, a1


@njit(**_JIT)
def _parabola_fit(sm, ua, ue, sigma_w, P):  # pragma: no cover - compiled
    """The least-squares parabola's vertex (or lower end) over [ua, ue], from the cofactors of the
    normal equations' Hankel matrix: (value, at, var, rss, curves upward by CURVATURE_SIGMA s.e.);
    NaN where the matrix is singular or the region has fewer than 5 samples."""
    s0, s1, s2, s3, s4, t0, t1, t2, yy = sm[0], sm[1], sm[2], sm[3], sm[4], sm[5], sm[6], sm[7], sm[8]
    c00, c01, c02 = s2 * s4 - s3 * s3, s2 * s3 - s1 * s4, s1 * s3 - s2 * s2
    c11, c12, c22 = s0 * s4 - s2 * s2, s1 * s2 - s0 * s3, s0 * s2 - s1 * s1
    det = s0 * c00 + s1 * c01 + s2 * c02
    if not ((s0 >= 5) and np.isfinite(det) and (abs(det) > 1e-12 * abs(s0 * s2 * s4))):
        return np.nan, np.nan, np.nan, np.nan, False
    i00, i01, i02, i11, i12, i22 = c00 / det, c01 / det, c02 / det, c11 / det, c12 / det, c22 / det
    a0 = i00 * t0 + i01 * t1 + i02 * t2
    a1 = i01 * t0 + i11 * t1 + i12 * t2
    a2 = i02 * t0 + i12 * t1 + i22 * t2
    uv = np.nan
    if a2 > 0:
        uv = _clip(-a1 / (2 * a2), ua, ue)
    if not np.isfinite(uv):
        lo = a0 + a1 * ua + a2 * ua * ua
        hi = a0 + a1 * ue + a2 * ue * ue
        uv = ua if lo < hi else ue
    value = a0 + a1 * uv + a2 * uv * uv
    var = i00 + 2 * uv * i01 + uv * uv * (2 * i02 + i11) + 2 * uv**3 * i12 + uv**4 * i22
    rss = yy - (a0 * t0 + a1 * t1 + a2 * t2)
    curved = a2 > P[_CURVATURE_SIGMA] * sigma_w * math.sqrt(max(i22, 0.0))
    return value, uv, var, rss, curved


@njit(**_JIT)
def _add_moments(sums, u, v):  # pragma: no cover - compiled
    """Add one sample to the least-squares sums ``u^0..4`` and ``v u^0..2`` of a parabola in ``u``."""
    sums[0] += 1.0
    sums[1] += u
    sums[2] += u * u
    sums[3] += u**3
    sums[4] += u**4
    sums[5] += v
    sums[6] += v * u
    sums[7] += v * u * u


@njit(**_JIT)
def _hinge_fit(yd, ok, width, first, last, centre, scale, scratch):  # pragma: no cover - compiled
    """A kinked bottom: a line falling to a kink and a parabola rising from it, continuous there,
    the kink at each valid sample of the region in turn, the best by residual sum of squares (the
    left and right normal equations decouple but for the value at the kink: a Schur complement).
    Returns (level, at [u], var, rss), NaN where no kink gives a falling left and rising right."""
    tot = scratch[0:8]  # sums over the region of u^0..4 and y u^0..2 (for the right side)
    tot[:] = 0.0
    yy = 0.0
    for j in range(width):
        if ok[j] and first <= j <= last:
            u = (j - centre) / scale
            v = yd[j]
            _add_moments(tot, u, v)
            yy += v * v
    left = scratch[8:16]  # the same sums left of the candidate kink
    left[:] = 0.0
    best_rss, best = np.inf, (np.nan, np.nan, np.nan, np.nan)
    for j in range(width):
        inside = ok[j] and first <= j <= last
        k = (j - centre) / scale
        if inside:
            lv0, lv1, lv2, lv5, lv6 = left[0], left[1], left[2], left[5], left[6]
            l1 = lv1 - k * lv0
            l2 = left[2] - 2 * k * lv1 + k * k * lv0
            ly = lv6 - k * lv5
            r0, r1u, r2u, r3u, r4u = (tot[0] - lv0, tot[1] - lv1, tot[2] - lv2, tot[3] - left[3],
                                      tot[4] - left[4])
            ry0, ry1, ry2 = tot[5] - lv5, tot[6] - lv6, tot[7] - left[7]
            r1 = r1u - k * r0
            r2 = r2u - 2 * k * r1u + k * k * r0
            r3 = r3u - 3 * k * r2u + 3 * k * k * r1u - k**3 * r0
            r4 = r4u - 4 * k * r3u + 6 * k * k * r2u - 4 * k**3 * r1u + k**4 * r0
            r1y = ry1 - k * ry0
            r2y = ry2 - 2 * k * ry1 + k * k * ry0
            det_r = r2 * r4 - r3 * r3
            ig1, ig2 = (r4 * r1 - r3 * r2) / det_r, (r2 * r2 - r3 * r1) / det_r
            ih1, ih2 = (r4 * r1y - r3 * r2y) / det_r, (r2 * r2y - r3 * r1y) / det_r
            schur = tot[0] - l1 * l1 / l2 - (r1 * ig1 + r2 * ig2)
            cval = (tot[5] - l1 * ly / l2 - (r1 * ih1 + r2 * ih2)) / schur
            bl = (ly - l1 * cval) / l2
            br, cr = ih1 - ig1 * cval, ih2 - ig2 * cval
            rss = yy - cval * tot[5] - bl * ly - br * r1y - cr * r2y
            dip = _clip(-br / (2 * cr) if br < 0 else 0.0, 0.0, max(1.0 - k, 0.0))
            level = cval + br * dip + cr * dip * dip
            valid = ((lv0 >= 2) and (r0 >= 4) and (bl < 0) and ((br >= 0) or (cr > 0)) and np.isfinite(rss)
                     and (schur > 0) and np.isfinite(level))
            if valid and rss < best_rss:
                best_rss, best = rss, (level, k + dip, 1.0 / schur, rss)
            u = k
            v = yd[j]
            _add_moments(left, u, v)
    return best


@njit(**_JIT)
def _local_fit(yd, ok, width, first, last, sharp, sigma_w, sm, P):  # pragma: no cover - compiled
    """The level from the region's samples (:func:`afmpipe.pulloff.levels.deepest_level`): past a
    sharp jump, the line (the parabola where it curves upward significantly) to half a sample past
    the last attached sample; in a well, the parabola or the hinge, whichever leaves the smaller
    residuals after a penalty of ln(n) white-noise variances for the kink. Returns (value, at
    [column], var, slope per sample)."""
    centre = 0.5 * (first + last)
    scale = max(0.5 * (last - first), 1.0)
    _power_sums(yd, ok, width, first, last, centre, scale, sm)
    ua = (first - centre) / scale
    ue = (last - centre) / scale + (0.5 if sharp else 0.0) / scale
    value, at, var, rss, slope = _line_fit(sm, ua, ue)
    pv, pa, pvar, prss, curved = _parabola_fit(sm, ua, ue, sigma_w, P)
    if curved and np.isfinite(pv):
        value, at, var, rss = pv, pa, pvar, prss
    if not sharp:
        hv, ha, hvar, hrss = _hinge_fit(yd, ok, width, first, last, centre, scale, sm[17:33])
        penalty = sigma_w**2 * math.log(max(sm[0], 2.0))
        base_rss = rss if np.isfinite(rss) else np.inf
        if np.isfinite(hv) and hrss + penalty < base_rss:
            value, at, var = hv, ha, hvar
    return value, centre + at * scale, var, slope / scale


# --------------------------------------------------------------------------------- the level (1-5)
#: The per-curve outputs of :func:`window_level`, in the order of its result array's columns.
WINDOW_RESULTS = ("depth", "z", "var", "sharp", "z_jump", "noise", "rail_run")


@njit(**_JIT)
def _window_level(yr, zr, i, kend, b, bf, kf, line, sigma, var_w, var_lf, depth0, fit, P, ws, ok,
                  sm, out):  # pragma: no cover - compiled
    """The deepest attached level of row ``i`` at full resolution (:mod:`afmpipe.pulloff.levels`).

    Parameters
    ----------
    yr, zr, i
        The retracts (contact -> free) and the row; ``kend`` its last valid coarse block, ``b`` /
        ``bf`` the coarse / fine block size.
    kf
        The deepest fine block.
    line
        The free baseline ``y0 + slope (z - x0)`` (its first three entries).
    sigma, var_w, var_lf
        The free part's noise sigma and its white and low-frequency variances.
    depth0
        The deepest fine block's depth below the baseline.
    fit
        Method ``"fit"`` (True) or ``"min"`` (False).
    P
        The settings vector (:func:`settings_vector`).
    ws, ok, sm
        Scratch: 6 rows of the window's width + 1, one boolean row, 33 sums.
    out
        Receives the 7 values of :data:`WINDOW_RESULTS` (``sharp`` as 0/1; ``rail_run`` the longest
        run of valid samples equal to the window's least, 0 where fewer than ``RAIL_RUN`` are: the
        bottom's rail for :func:`_saturated`).
    """
    width = int(P[_WINDOW_BLOCKS]) * b
    ys, yd, c, cn, s, buf = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5]
    w0 = kf * bf + bf // 2 - int(P[_WINDOW_ANCHOR] * width)
    last_valid = (kend + 1) * b - 1
    z0, dzw, ring, low, n_low = _window(yr, zr, i, w0, width, last_valid, line[0], line[1], line[2], ys, ok,
                                        yd, c, cn)
    # the noise at the bottom: the window's own where it is LOCAL_NOISE times the free part's
    sig, sig_w = sigma, math.sqrt(var_w)
    if not ring < P[_LOCAL_NOISE] * sigma * _SQRT6 * _SQRT_2_PI:
        local = _window_noise(yd, ok, width, buf)
        if local > P[_LOCAL_NOISE] * sigma:
            sig, sig_w = local, local
    hw = _halfwidth(sig, depth0, width, P)
    first, last, depth_s = _bottom_region(c, cn, ok, width, hw, sig, s, P)
    p, sharp = _jump_end(c, cn, width, last, hw, depth_s, sig_w, P)
    sharp = sharp and p >= first
    if sharp:
        last = p
    if fit:
        deepest = np.inf
        for j in range(first, last + 1):
            if ok[j] and yd[j] < deepest:
                deepest = yd[j]
        value, at, fvar, lslope = _local_fit(yd, ok, width, first, last, sharp, sig_w, sm, P)
        half_step = 0.5 * abs(lslope) if sharp else 0.0
        floor = deepest - P[_BELOW_DATA_SIGMA] * sig - half_step
        level = np.nan if (np.isnan(value) or np.isnan(floor)) else (value if value > floor else floor)
        extra = lslope**2 / 12.0 if sharp else (P[_WELL_MODEL] * level) ** 2
        var = var_w * fvar + var_lf + extra
    else:
        at, level = 0, np.inf
        for j in range(0, last + 1):
            if ok[j] and yd[j] < level:
                at, level = j, yd[j]
        var = var_w + var_lf
    if not np.isfinite(level):
        level = np.nan
    out[0] = -level
    out[1] = z0 + at * dzw
    out[2] = var
    out[3] = 1.0 if sharp else 0.0
    out[4] = z0 + (last + 0.5) * dzw if sharp else np.nan
    out[5] = sig
    out[6] = _rail_length(ys, ok, width, 1.0, low, n_low, P)


# --------------------------------------------------------------------- the free baseline (4)
@njit(**_JIT)
def _nanmin2(a, b):  # pragma: no cover - compiled
    """``np.minimum`` of two scalars (NaN propagates)."""
    if a != a or b != b:
        return np.nan
    return a if a < b else b


@njit(**_JIT)
def _nanmax2(a, b):  # pragma: no cover - compiled
    """``np.maximum`` of two scalars (NaN propagates)."""
    if a != a or b != b:
        return np.nan
    return a if a > b else b


@njit(**_JIT)
def _fmax(a, b):  # pragma: no cover - compiled
    """``np.fmax`` of two scalars (a NaN gives way to the other)."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a > b else b


@njit(**_JIT)
def _masked_median(a, mask, buf):  # pragma: no cover - compiled
    """Median of ``a`` over ``mask`` (NaN if empty), ordered as a row of the masked values among
    +inf pads for the others (NaN last), as a sorted row of them would give (NumPy's sort): the
    mean of the middle two of the masked count."""
    nb = a.shape[0]
    cnt = 0
    m1 = 0
    for k in range(nb):
        if mask[k]:
            cnt += 1
            if a[k] == a[k]:
                buf[m1] = a[k]
                m1 += 1
    if cnt == 0:
        return np.nan
    npad = nb - cnt
    lo, hi = (cnt - 1) // 2, cnt // 2
    if lo < m1:
        vlo = _select(buf, m1, lo)
        if hi == lo:
            vhi = vlo
        elif hi < m1:
            vhi = _least_from(buf, lo + 1, m1)
        else:
            vhi = np.inf if hi < m1 + npad else np.nan
    else:
        vlo = np.inf if lo < m1 + npad else np.nan
        vhi = np.inf if hi < m1 + npad else np.nan
    return 0.5 * (vlo + vhi)


@njit(**_JIT)
def _resistant_start(x, y, mask, buf, left, right):  # pragma: no cover - compiled
    """Tukey's resistant line: through the medians of y in the first and the second half of the
    masked points, x at the halves' means. Returns (y0, slope, x0), zeros where undefined."""
    nb = mask.shape[0]
    first, last = 0, nb - 1
    for k in range(nb):
        if mask[k]:
            first = k
            break
    for k in range(nb - 1, -1, -1):
        if mask[k]:
            last = k
            break
    mid = (first + last + 1) / 2.0
    nl = xl = nr = xr = 0.0
    for k in range(nb):
        left[k] = False
        right[k] = False
        if mask[k]:
            if k < mid:
                left[k] = True
                nl += 1.0
                xl += x[k]
            else:
                right[k] = True
                nr += 1.0
                xr += x[k]
    xl, xr = xl / nl, xr / nr
    yl, yr = _masked_median(y, left, buf), _masked_median(y, right, buf)
    slope = (yr - yl) / (xr - xl)
    x0 = 0.5 * (xl + xr)
    y0 = 0.5 * (yl + yr)
    if np.isfinite(slope) and np.isfinite(y0) and np.isfinite(x0):
        return y0, slope, x0
    return 0.0, 0.0, 0.0


@njit(**_JIT)
def _robust_line(x, y, mask, y0, slope, x0, start, fk, bk, line, P):  # pragma: no cover - compiled
    """One Huber IRLS round [Huber 1981] of a straight line over ``mask`` (x, y finite), started
    from Tukey's resistant line (``start`` False) or from (y0, slope, x0), with the scale fixed at
    1.4826 x the MAD of the start's residuals, so that a few outlying blocks at the edge (a late
    rupture, a ringing) cannot lever the line. Writes
    (y0, slope, x0, sw, sxx, sigma, rsigma) into ``line``; ``fk`` / ``bk`` are scratch rows
    (:data:`_SCRATCH`)."""
    nb = x.shape[0]
    buf, r, ar, w = fk[0], fk[2], fk[3], fk[4]
    if not start:
        y0, slope, x0 = _resistant_start(x, y, mask, buf, bk[1], bk[2])
    n = 0.0
    sx = 0.0
    for k in range(nb):
        if mask[k]:
            n += 1.0
            sx += x[k]
    xm = sx / n if n > 0 else 0.0
    a0 = y0 + slope * (xm - x0)
    for k in range(nb):
        r[k] = ((y[k] - a0) - slope * (x[k] - xm)) * (1.0 if mask[k] else 0.0)
        ar[k] = abs(r[k])
    rsigma = 1.4826 * _masked_median(ar, mask, buf)
    scale = (rsigma if (np.isfinite(rsigma) and rsigma > 0) else np.inf) * P[_HUBER_C]
    sw = swx = swy = swxx = swxy = 0.0
    for k in range(nb):
        mf = 1.0 if mask[k] else 0.0
        w[k] = _nanmin2(mf, (scale if mask[k] else 0.0) / _nanmax2(abs(r[k]), 1e-300))
        xc = x[k] - xm
        wx = w[k] * xc
        sw += w[k]
        swx += wx
        swy += w[k] * y[k]
        swxx += wx * xc
        swxy += wx * y[k]
    dx0 = swx / sw
    sxx = swxx - swx * dx0
    slope = (swxy - dx0 * swy) / sxx
    y0 = swy / sw
    if not np.isfinite(slope):
        slope = 0.0
    x0 = xm + dx0
    a0 = y0 - slope * dx0
    swrr = 0.0
    for k in range(nb):
        rk = ((y[k] - a0) - slope * (x[k] - xm)) * (1.0 if mask[k] else 0.0)
        swrr += (w[k] * rk) * rk
    sigma = math.sqrt(swrr / sw * n / max(n - 2, 1.0))
    line[0], line[1], line[2], line[3], line[4], line[5], line[6] = y0, slope, x0, sw, sxx, sigma, rsigma


@njit(**_JIT)
def _far_line_at(zmean0, bmean0, bvalid, kend, out):  # pragma: no cover - compiled
    """The line through the means of the two quarters of the far half of the valid blocks, at every
    block (-inf where undefined): where the free baseline runs if the far half is free."""
    nb = zmean0.shape[0]
    h0 = (kend + 1) // 2
    h1 = (h0 + kend + 1) // 2
    na = za = ya = nbb = zb = yb = 0.0
    for k in range(nb):
        if bvalid[k] and h0 <= k < h1:
            na += 1.0
            za += zmean0[k]
            ya += bmean0[k]
        if bvalid[k] and h1 <= k <= kend:
            nbb += 1.0
            zb += zmean0[k]
            yb += bmean0[k]
    za, zb, ya, yb = za / na, zb / nbb, ya / na, yb / nbb
    slope = (yb - ya) / (zb - za) if zb != za else 0.0
    for k in range(nb):
        v = ya + slope * (zmean0[k] - za)
        out[k] = v if np.isfinite(v) else -np.inf


@njit(**_JIT)
def _last_rise(bmean, zmean0, bmean0, bvalid, kend, sig_bw, event_sigma, event_fraction,
               farline, P):  # pragma: no cover - compiled
    """The block of the last rise of the block means (a lag-2 difference) that starts below the far
    end's level: the final detachment, found without a baseline (-1: none); and the last block of
    the run from the start above that level by the same threshold (the end of the contact line;
    -1: none).

    A rise counts when it and the depth it starts from (below the level of the last two blocks)
    exceed ``event_sigma`` sigmas of a lag-2 difference of white block noise and ``event_fraction``
    of the deepest block's depth below that level (the rupture events' own thresholds). Among the
    last two blocks only a rise of half that depth counts (a detachment at the very end of the ramp,
    not the low-frequency wander of the far end's own level). A block of the contact line's run lies
    above the far half's line too (:func:`_far_line_at`): a baseline tilted down toward the far end
    lies above the far end's level all along, and is no contact line.
    """
    nb = bmean.shape[0]
    far = 0.5 * (bmean[max(kend - 1, 0)] + bmean[kend])
    low = np.inf
    for k in range(nb):
        if bvalid[k] and bmean[k] < low:
            low = bmean[k]
    depth = far - low
    thr = _fmax(event_sigma * math.sqrt(2.0) * sig_bw, event_fraction * abs(depth))
    _far_line_at(zmean0, bmean0, bvalid, kend, farline)
    late_from = max(kend - (P[_SEED_BLOCKS] - 1), 0)  # late: k + 2 > late_from
    k_rise, k_above = -1, -1
    running = True
    for k in range(nb):
        late = k + 2 > late_from
        if 1 <= k <= nb - 2 and k < kend:
            d = bmean[k + 1] - bmean[k - 1]
            rise = (d > thr) and (bmean[k - 1] < far - thr)
            if rise and ((not late) or d >= 0.5 * depth):
                k_rise = k
        level = _fmax(far, farline[k])
        running = running and (bmean[k] > level + thr) and not late
        if running:
            k_above = k
    return k_rise, k_above


@njit(**_JIT)
def _trim_tail(zmean0, bmean0, bvalid, kend, line, k_free, sig_bw, fk, bk, P):  # pragma: no cover - compiled
    """The free part less a slow recovery at its start: from its far half back to the block after
    the last one that lies more than ``FREE_SIGMA`` sigmas off ``line``, the sigma being the blocks'
    robust scatter about it in the far half (which has settled; its low-frequency wander is part
    of the scatter) and the slope's share of the prediction at most that much again. The far half
    always stays. Returns the free part's new first block."""
    nb = zmean0.shape[0]
    half = k_free + (kend - k_free + 1) // 2
    buf, resid, aresid, far = fk[0], fk[5], fk[6], bk[3]
    for k in range(nb):
        resid[k] = bmean0[k] - (line[0] + line[1] * (zmean0[k] - line[2]))
        aresid[k] = abs(resid[k])
        far[k] = bvalid[k] and k >= k_free and k >= half
    scatter = 1.4826 * _masked_median(aresid, far, buf)
    scale = _fmax(scatter if np.isfinite(scatter) else 0.0, sig_bw)
    sxx = line[4] if line[4] > 0 else np.inf
    last_bad = -1
    for k in range(nb):
        if bvalid[k] and k_free <= k < half:
            lever = _nanmin2((zmean0[k] - line[2]) ** 2 / sxx, 1.0)
            psd = scale * math.sqrt(1.0 + 1.0 / _nanmax2(line[3], 1e-300) + lever)
            if aresid[k] > P[_FREE_SIGMA] * psd:
                last_bad = k
    return max(last_bad + 1, k_free)


@njit(**_JIT)
def _wander(z, y, mask, sig_bw, u):  # pragma: no cover - compiled
    """The low-frequency wander of the blocks of ``mask``: their RMS residual about a parabola (which
    takes up a recovery's smooth curve, not a random walk's turns) beyond the white noise."""
    nb = z.shape[0]
    n = sz = 0.0
    for k in range(nb):
        if mask[k]:
            n += 1.0
            sz += z[k]
    z0 = sz / n
    suu = 0.0
    for k in range(nb):
        u[k] = 0.0
        if mask[k]:
            u[k] = z[k] - z0
            suu += u[k] * u[k]
    scale = math.sqrt(suu / n)
    div = scale if scale > 0 else 1.0
    a = np.zeros((3, 3))
    t = np.zeros(3)
    for k in range(nb):
        if mask[k]:
            uk = u[k] / div
            col = (1.0, uk, uk * uk)
            for p in range(3):
                t[p] += col[p] * y[k]
                for q in range(3):
                    a[p, q] += col[p] * col[q]
    ok = abs(np.linalg.det(a)) > 1e-12
    rms2 = 0.0
    if ok and n > 4:
        coef = np.linalg.solve(a, t)
        for k in range(nb):
            if mask[k]:
                uk = u[k] / div
                rms2 += (y[k] - (coef[0] + coef[1] * uk + coef[2] * uk * uk)) ** 2
        rms2 /= max(n - 3, 1.0)
    return math.sqrt(max(rms2 - sig_bw**2, 0.0))


@njit(**_JIT)
def _far_half_line(zmean0, bmean0, bvalid, plain, k_free, n_free, sig_bw, fk, bk, line_far,
                   line, P):  # pragma: no cover - compiled
    """The line of the free part's far half where its near half lies below it by more than
    ``FAR_HALF_SIGMA`` times the far half's block scatter and its wander (a recovery still under way
    when the free part starts: carried back to the pull-off, the whole part's slope would take it
    for a tilt); else ``plain``. Only curves whose free part starts below ``plain`` itself are
    tried. Writes ``line``."""
    nb = zmean0.shape[0]
    line[:] = plain
    if n_free < 4:
        return
    half = k_free + n_free // 2
    buf, resid, aresid = fk[0], fk[5], fk[6]
    far, near, start, both = bk[3], bk[4], bk[5], bk[6]
    for k in range(nb):
        far[k] = bvalid[k] and k >= half
        near[k] = bvalid[k] and k >= k_free and not far[k]
        start[k] = near[k] and k < k_free + max(n_free // 4, 1)
        resid[k] = bmean0[k] - (plain[0] + plain[1] * (zmean0[k] - plain[2]))
    if not _masked_median(resid, start, buf) < -sig_bw:
        return
    _robust_line(zmean0, bmean0, far, 0.0, 0.0, 0.0, False, fk, bk, line_far, P)
    for k in range(nb):
        resid[k] = bmean0[k] - (line_far[0] + line_far[1] * (zmean0[k] - line_far[2]))
        aresid[k] = abs(resid[k])
        both[k] = far[k] or near[k]
    scatter = _fmax(1.4826 * _masked_median(aresid, far, buf), sig_bw)
    wander = _wander(zmean0, bmean0, both, sig_bw, fk[7])
    if _masked_median(resid, near, buf) < -P[_FAR_HALF_SIGMA] * math.sqrt(scatter**2 + wander**2):
        line[:] = line_far


@njit(**_JIT)
def _free_baseline(bmean, zmean0, bmean0, bvalid, kend, sig_bw, event_sigma, event_fraction, P, fk, bk,
                   first, line_far, line, plain):  # pragma: no cover - compiled
    """The free part and its baseline, of one curve's coarse blocks.

    The free part starts one block after the last rise of the block means that starts below the
    far end's level (the final detachment, :func:`_last_rise`) and after the last block above that
    level (the contact line, in a curve without adhesion), less a slow recovery at its start
    (:func:`_trim_tail`, refitting the robust line each round). The line is the robust line of the
    free part (less its first block where it is long enough), or of its far half where the near
    half still recovers (:func:`_far_half_line`); :func:`_level_only` keeps its level alone where it
    is too short to carry a slope to the pull-off. ``sig_bw`` is the white noise of a block mean.

    Writes ``line`` and ``plain`` (the robust line of the whole free part, whose difference from
    ``line`` counts in the uncertainty), each (y0, slope, x0, sw, sxx, sigma, rsigma); ``fk`` /
    ``bk`` are scratch rows, ``first`` / ``line_far`` scratch lines. Returns (k_free: the free
    part's first block, too_few: fewer than ``MIN_FREE_BLOCKS`` free blocks, or the last rise
    among the last ones).
    """
    nb = bmean.shape[0]
    mask = bk[0]
    seed = max(kend - (int(P[_SEED_BLOCKS]) - 1), 0)
    k_rise, k_above = _last_rise(bmean, zmean0, bmean0, bvalid, kend, sig_bw, event_sigma, event_fraction,
                                 fk[1], P)
    k_free = min(max(k_rise, k_above) + 1, seed)
    for rnd in range(int(P[_GROW_ROUNDS])):
        for k in range(nb):
            mask[k] = bvalid[k] and k >= k_free
        _robust_line(zmean0, bmean0, mask, first[0], first[1], first[2], rnd > 0, fk, bk, first, P)
        k_free = _trim_tail(zmean0, bmean0, bvalid, kend, first, k_free, sig_bw, fk, bk, P)
    n_free = 0
    for k in range(nb):
        if bvalid[k] and k >= k_free:
            n_free += 1
    min_free = int(P[_MIN_FREE_BLOCKS])
    gap = 1 if n_free >= 2 * min_free + 2 else 0
    for k in range(nb):
        mask[k] = bvalid[k] and k >= k_free + gap
    _robust_line(zmean0, bmean0, mask, first[0], first[1], first[2], True, fk, bk, plain, P)
    _far_half_line(zmean0, bmean0, bvalid, plain, k_free, n_free, sig_bw, fk, bk, line_far, line, P)
    return k_free, (n_free < min_free) or (k_rise >= seed)


# ------------------------------------------------------------------------------------------- rows
@njit(**_JIT)
def _not_detached(bmean, zmean, bvalid, kend):  # pragma: no cover - compiled
    """Whether the probe never let go: the lowest block is the last one and the force still falls
    there at more than half the rate of the contact line at the start (the ramp ended in contact)."""
    km, low = 0, np.inf
    for k in range(bmean.shape[0]):
        v = bmean[k] if bvalid[k] else np.inf
        if v < low:
            km, low = k, v
    k2 = min(2, kend)
    s_start = (bmean[k2] - bmean[0]) / (zmean[k2] - zmean[0])
    ke2 = max(kend - 2, 0)
    s_end = (bmean[kend] - bmean[ke2]) / (zmean[kend] - zmean[ke2])
    return (km >= kend) and (s_start < 0) and (s_end < 0.5 * s_start)


@njit(**_JIT)
def _noise(zmean, kend, b, slope, sigma_line, var_blocks):  # pragma: no cover - compiled
    """Noise at full resolution (:mod:`afmpipe.pulloff.baseline`): the within-block variance of the
    last blocks ``var_blocks`` less the baseline's tilt across a block (the white part), plus the
    excess variance of the free block means about the line (``sigma_line``: the low-frequency part).
    Returns (sigma, var_w, var_lf)."""
    dz = abs(zmean[kend] - zmean[0]) / max(kend, 1) / b  # z step per sample
    if not np.isfinite(dz):
        dz = 0.0
    tilt = (slope * dz) ** 2 * (b * b - 1) / 12.0 * b / (b - 1)
    total, used = 0.0, 0
    for q in range(var_blocks.shape[0]):
        v = var_blocks[q] - tilt
        if np.isfinite(v):
            total = v if used == 0 else total + v
            used += 1
    var_w = _nanmax2(total / used if used > 0 else np.nan, 0.0)
    var_lf = _nanmax2(sigma_line**2 - var_w / b, 0.0)
    return math.sqrt(var_w + var_lf), var_w, var_lf


@njit(**_JIT)
def _line_end(v, ok, m, at, half):  # pragma: no cover - compiled
    """The least-squares line through the valid ``v[:m]`` against the column (counted from
    ``half``), at column ``at``: the weights ``1/n + (u - u0)(at - u0) / Sxx``; NaN for none."""
    cnt = su = 0.0
    for j in range(m):
        if ok[j]:
            cnt += 1.0
            su += j - half
    u0 = su / cnt
    sxx = 0.0
    for j in range(m):
        if ok[j]:
            du = (j - half) - u0
            sxx += du * du
    lever = ((at - half) - u0) / sxx if sxx > 0 else 0.0
    acc = 0.0
    for j in range(m):
        if ok[j]:
            acc += (1.0 / cnt + ((j - half) - u0) * lever) * v[j]
    return acc if cnt > 0 else np.nan


@njit(**_JIT)
def approach_means(y, z, first, n_app, width, m, m_max):  # pragma: no cover - compiled
    """Per curve, the approach's ends (:func:`afmpipe.pulloff.segments.approach_rows`): the mean
    force and height of ``width`` samples at its start and at its middle (the far baseline's two
    points; valid samples only, NaN for none), and the line through its last ``m`` samples at the
    last one (force and height). Returns N x 6: far y, far z, mid y, mid z, end y, end z."""
    n, length = y.shape
    out = np.empty((n, 6))
    half = 0.5 * (m_max - 1)
    ty = np.empty(m_max)
    tz = np.empty(m_max)
    tok = np.empty(m_max, dtype=np.bool_)
    for i in range(n):
        for q in range(2):
            start = first[i] if q == 0 else first[i] + n_app[i] // 2 - width
            sy = sz = cnt = 0.0
            for j in range(width):
                col = start + j
                if 0 <= col < length and np.isfinite(y[i, col]) and np.isfinite(z[i, col]):
                    sy += y[i, col]
                    sz += z[i, col]
                    cnt += 1.0
            out[i, 2 * q] = sy / cnt
            out[i, 2 * q + 1] = sz / cnt
        start = first[i] + n_app[i] - m[i]
        for j in range(m_max):
            col = start + j
            inside = 0 <= col < length
            ty[j] = y[i, col] if inside else 0.0
            tz[j] = z[i, col] if inside else 0.0
            tok[j] = inside and j < m[i] and np.isfinite(ty[j]) and np.isfinite(tz[j])
        out[i, 4] = _line_end(ty, tok, m_max, m[i] - 1.0, half)
        out[i, 5] = _line_end(tz, tok, m_max, m[i] - 1.0, half)
    return out


# ------------------------------------------------------------------------------ saturation (7)
@njit(**_JIT)
def _rail_run(y, ok, m, lowest, P):  # pragma: no cover - compiled
    """The longest run of valid ``y[:m]`` equal to their least (``lowest``) or greatest; 0 where fewer
    than ``RAIL_RUN`` samples equal it (no rail to look at closely). One pass finds the extreme and
    counts its samples (the greatest as the least of -y: negation is exact); only a row with enough
    of them is passed over again for the run (:func:`_rail_length`)."""
    sign = 1.0 if lowest else -1.0
    ext, count = np.inf, 0
    for j in range(m):
        if ok[j]:
            v = sign * y[j]
            if v < ext:
                ext, count = v, 1
            elif v == ext:
                count += 1
    return _rail_length(y, ok, m, sign, ext, count, P)


@njit(**_JIT)
def _rail_length(y, ok, m, sign, ext, count, P):  # pragma: no cover - compiled
    """The longest run of valid ``y[:m]`` with ``sign y`` equal to ``ext`` (the least of them, found
    ``count`` times); 0 where ``count`` is under ``RAIL_RUN``."""
    if count < P[_RAIL_RUN]:
        return 0.0
    run = best = 0
    for j in range(m):
        if ok[j] and sign * y[j] == ext:
            run += 1
            best = max(best, run)
        else:
            run = 0
    return float(best)


@njit(**_JIT)
def _equal_run(yr, i, start, width, lr):  # pragma: no cover - compiled
    """The longest run of equal neighbours among row ``i``'s valid samples in [start, start + width)
    (pairs of consecutive columns both inside the row and finite): the export's quantisation."""
    run = best = 0
    for j in range(width - 1):
        a, b = start + j, start + j + 1
        inside = (0 <= a) and (b < lr)
        if inside and np.isfinite(yr[i, a]) and np.isfinite(yr[i, b]) and yr[i, a] == yr[i, b]:
            run += 1
            if run > best:
                best = run
        else:
            run = 0
    return best


@njit(**_JIT)
def _saturated(yr, i, kend, b, rail_bottom, P, head, ok):  # pragma: no cover - compiled
    """A detector rail on row ``i`` (:mod:`afmpipe.pulloff.flags`): the bottom's run ``rail_bottom``
    (from :func:`_window_level`) or the run of samples equal to the greatest of the retract's first
    two blocks, at least ``RAIL_RUN`` long and ``RAIL_QUANTISATION`` times the longest run of equal
    neighbours in the last two blocks (plus one). ``head`` / ``ok``: scratch of ``2 b``."""
    lr = yr.shape[1]
    m = min(2 * b, lr)
    for j in range(m):
        head[j] = yr[i, j]
        ok[j] = np.isfinite(head[j])
    run_top = _rail_run(head, ok, m, False, P)
    if run_top == 0.0 and rail_bottom == 0.0:
        return False
    same = _equal_run(yr, i, max(kend - 1, 0) * b, 2 * b, lr)
    need = max(P[_RAIL_RUN], P[_RAIL_QUANTISATION] * (same + 1))
    return rail_bottom >= need or run_top >= need


# ---------------------------------------------------------------------------------- contact (7)
@njit(**_JIT)
def _contact_line(zmean0, bmean0, bvalid, span, depth, sig_b, P):  # pragma: no cover - compiled
    """Whether the coarse blocks before ``span`` fall along a least-squares line (a contact line) over
    at least three blocks, by ``2 CONTACT_SIGMA`` sigmas of the fall and by more than ``depth``."""
    nb = zmean0.shape[0]
    sw = swx = swy = 0.0
    for k in range(nb):
        w = 1.0 if (bvalid[k] and k < span) else 0.0
        sw += w
        swx += w * zmean0[k]
        swy += w * bmean0[k]
    x0 = swx / sw
    y0 = swy / sw
    sxx = swdx = swdxy = 0.0
    for k in range(nb):
        w = 1.0 if (bvalid[k] and k < span) else 0.0
        wdx = w * (zmean0[k] - x0)
        sxx += wdx * (zmean0[k] - x0)
        swdx += wdx
        swdxy += wdx * bmean0[k]
    slope = (swdxy - y0 * swdx) / sxx
    if not np.isfinite(slope):
        slope = 0.0
    dz = zmean0[min(span, nb - 1)] - zmean0[0]
    fall = -slope * dz
    sd = sig_b * abs(dz) / math.sqrt(sxx if sxx > 0 else np.inf)
    return (span >= 3) and (fall > 2 * P[_CONTACT_SIGMA] * sd) and (fall > depth)


@njit(**_JIT)
def _contact(yr, zr, i, m, mm, fz, zmean0, bmean0, bvalid, b, line, end_force, end_baseline, m_app, var_w,
             var_lf, kf, depth, level, P, ty, tok):  # pragma: no cover - compiled
    """Repulsive contact of row ``i`` (:mod:`afmpipe.pulloff.flags`, whose docstring gives the tests):
    the start of the retract (the line through its first ``m`` samples at the first; ``mm`` the
    largest ``m`` of the call, the scratch rows' ``ty`` / ``tok`` length) against the free baseline
    at the deepest level and the approach's baseline; the approach's end against its own baseline;
    a contact line down to the deepest level. ``line`` as :func:`_free_baseline`'s. Returns
    (contact force, touched, touched by the approach alone)."""
    lr = yr.shape[1]
    half = 0.5 * (mm - 1)
    cnt = 0
    for j in range(mm):
        ty[j] = yr[i, j] if j < lr else 0.0
        tok[j] = j < lr and j < m and np.isfinite(ty[j]) and np.isfinite(zr[i, j])
        cnt += 1 if tok[j] else 0
    start = _line_end(ty, tok, mm, 0.0, half)
    y0, slope, x0, sw, sxx, sigma = line[0], line[1], line[2], line[3], line[4], line[5]
    z_ref = fz[kf]  # the baseline where the level is (a noisy slope carried to the start
    if not np.isfinite(z_ref):  # would move the reference by much)
        z_ref = zmean0[0]
    above_ret = start - _fmax(y0 + slope * (z_ref - x0), end_baseline)
    above_app = end_force - end_baseline
    dep = depth if np.isfinite(depth) else 0.0
    adhesion = _fmax(dep, level if np.isfinite(level) else 0.0)
    least = P[_CONTACT_FRACTION] * max(adhesion, 0.0)
    # the approach's far baseline is a line through two blocks carried to the end: twice as far
    # from the middle block as from the far one (a variance of about 5 block variances)
    var_app = 4 * var_w / m_app + var_lf + 5 * (var_w / b + var_lf)
    app = above_app > _fmax(P[_CONTACT_SIGMA] * math.sqrt(var_app), least)
    lever = (z_ref - x0) ** 2 / (sxx if sxx > 0 else np.inf)
    var_ref = sigma**2 * (1.0 / _nanmax2(sw, 1e-300) + lever) + P[_LF_EXTRAPOLATION] * var_lf
    sd_start = math.sqrt(4 * var_w / cnt + var_lf + var_ref)
    falls = (above_ret > _fmax(sd_start, least)) and _contact_line(
        zmean0, bmean0, bvalid, kf // int(P[_FINE]), depth, math.sqrt(var_w / b + var_lf), P)
    touched = app or (above_ret > _fmax(P[_CONTACT_SIGMA] * sd_start, least)) or falls
    return _fmax(above_ret, above_app), touched, app


# ------------------------------------------------------------------------------------ noise (4)
@njit(**_JIT)
def _tail_variance(yr, i, kend, b, n_tail, var):  # pragma: no cover - compiled
    """Row ``i``'s variance of the valid samples within each of its last ``n_tail`` coarse blocks
    (into ``var``; raw moments about each block's first valid sample, so an offset does not cancel;
    NaN for fewer than two samples), and the white noise of one sample from the quieter block (the
    least finite, non-negative variance; NaN for none): a jump in one would inflate their mean
    variance, and a quantised export defeats estimates from sample steps."""
    lr = yr.shape[1]
    least = np.inf
    start = max(kend - (n_tail - 1), 0) * b
    for q in range(n_tail):
        first = np.nan
        s = ss = 0.0
        cnt = 0
        for k in range(b):
            col = start + q * b + k
            if col < lr and np.isfinite(yr[i, col]):
                if cnt == 0:
                    first = yr[i, col]
                d = yr[i, col] - first
                s += d
                ss += d * d
                cnt += 1
        v = (ss - s * s / cnt) / (cnt - 1)
        var[q] = v
        if np.isfinite(v) and v >= 0 and v < least:
            least = v
    return math.sqrt(least) if np.isfinite(least) else np.nan


@njit(**_JIT)
def _level_only(line, zmean0, bmean0, bvalid, kend, k_free, z_to, P, buf, mask):  # pragma: no cover
    """The free part's median block level without a slope (:mod:`afmpipe.pulloff.baseline`), written
    into ``line``, where the part is too short for its slope to be carried to ``z_to`` (the deepest
    level): farther than ``LEVER_SPANS`` times its length (plus a block) from its centre. Returns
    whether the level alone was taken."""
    nb = bmean0.shape[0]
    span = zmean0[kend] - zmean0[min(k_free, kend)]
    reach = abs(line[2] - z_to)
    if not reach > P[_LEVER_SPANS] * (abs(span) + abs(zmean0[1] - zmean0[0])):
        return False
    for k in range(nb):
        mask[k] = bvalid[k] and k >= k_free
    level = _masked_median(bmean0, mask, buf)
    line[0] = level if np.isfinite(level) else line[0]
    line[1] = 0.0
    line[4] = np.inf
    return True


# ----------------------------------------------------------------------------------- events (6)
@njit(**_JIT)
def _single_rise(bmean, zmean, line, k_free, thr, share, br):  # pragma: no cover - compiled
    """Whether a curve's coarse blocks less the baseline (written into ``br``) show at most one rise
    that could be an event (:mod:`afmpipe.pulloff.events`): a lag-2 rise or a second difference of
    ``share`` x ``thr``, from a block below the baseline by as much, before two blocks into the free
    part, in one run of at most three blocks. Their only event is the deepest level's own jump,
    and the fine blocks need no look."""
    nb = bmean.shape[0]
    for k in range(nb):
        br[k] = bmean[k] - (line[0] + line[1] * (zmean[k] - line[2]))
    low = share * thr
    lim = k_free + 2 if k_free > 0 else nb
    runs = total = 0
    prev = False
    for k in range(1, nb - 1):
        lag2 = br[k + 1] - br[k - 1]
        bend = br[k + 1] - 2 * br[k] + br[k - 1]
        cand = ((lag2 > low) or (bend > low)) and (br[k - 1] < -low) and k < lim
        if cand:
            total += 1
            if not prev:
                runs += 1
        prev = cand
    return runs <= 1 and total <= 3


@njit(**_JIT)
def _rises(fr, fine, ev):  # pragma: no cover - compiled
    """At each fine-block boundary j (between blocks j-1 and j) of ``fr`` (the fine-block means less
    the baseline): the mean of the next ``fine`` blocks minus the mean of the previous ones (the
    level's step, into ``ev[0]``), the same with each side a line extrapolated to the boundary (a
    step on a slope: a stretching neck, a contact line; ``ev[1]``), the mean before it (``ev[2]``)
    and the line before it at the boundary (``ev[3]``); NaN where a side is short or holds an
    invalid block. From running sums of the blocks and of the blocks times their index."""
    nf = fr.shape[0]
    w = fine
    c0, c1, cn, mean, slope = ev[4], ev[5], ev[6], ev[7], ev[8]
    c0[0] = c1[0] = cn[0] = 0.0
    for j in range(nf):
        ok = np.isfinite(fr[j])
        v = fr[j] if ok else 0.0
        c0[j + 1] = c0[j] + v
        c1[j + 1] = c1[j] + v * j
        cn[j + 1] = cn[j] + (1.0 if ok else 0.0)
    m = nf - w + 1
    xbar, sxx = w / 2.0, w * (w * w - 1) / 12.0
    for t in range(m):
        s0 = c0[t + w] - c0[t]
        s1 = c1[t + w] - c1[t] - t * s0
        if cn[t + w] - cn[t] != w:
            s0 = s1 = np.nan
        # the least-squares line through points 0.5 .. w-0.5, at 0 (after) and at w (before, mirrored)
        slope[t] = (s1 + 0.5 * s0 - xbar * s0) / sxx
        mean[t] = s0 / w
    for j in range(nf):
        am = mean[j] if j < m else np.nan
        al = mean[j] - xbar * slope[j] if j < m else np.nan
        bm = mean[j - w] if j >= w else np.nan
        bl = mean[j - w] + xbar * slope[j - w] if j >= w else np.nan
        ev[0, j], ev[1, j], ev[2, j], ev[3, j] = am - bm, al - bl, bm, bl


@njit(**_JIT)
def _fine_events(fmean, fz, line, k_free, kf, f_crit, thr_m, thr_l, fine, ev):  # pragma: no cover
    """The fine-block look of the events (:mod:`afmpipe.pulloff.events`) on one curve: an event is a
    boundary where the level's or the lines' rise (:func:`_rises`) exceeds its threshold from below
    the baseline, before one coarse block into the free part, the largest within ``fine`` blocks
    either side (of equal neighbours, the first: a quantised export). Returns (count, f_last: the
    adhesion before the last rupture, z_last: its height, whether the last is the deepest level's
    own jump). ``ev``: 10 scratch rows of ``nf + 1``."""
    nf = fmean.shape[0]
    fr = ev[9]
    for j in range(nf):
        fr[j] = fmean[j] - (line[0] + line[1] * (fz[j] - line[2]))
    _rises(fr[:nf], fine, ev)
    score = ev[4]  # the running sums are spent: their rows hold the scores
    lim = fine * (k_free + 1) if k_free > 0 else nf
    for j in range(nf):
        sc = _fmax(ev[0, j] / thr_m, ev[1, j] / thr_l)
        cond = (sc > 1) and (ev[2, j] < -thr_m) and j < lim
        score[j] = sc if cond else -np.inf
    count, jp = 0, 0
    for j in range(nf):  # a peak: finite, the largest within `fine` either side, not its left twin
        v = score[j]
        if not np.isfinite(v) or (j > 0 and v == score[j - 1]):
            continue
        top = True
        for q in range(max(j - fine, 0), min(j + fine + 1, nf)):
            if score[q] > v:
                top = False
                break
        if top:
            count += 1
            jp = j
    deepest_last = count == 0 or (jp - kf <= fine + 1)
    if deepest_last:
        return count, f_crit, np.nan, True
    z_jump = 0.5 * (fz[max(jp - 1, 0)] + fz[jp])
    # the adhesion before the last rupture: the line through the blocks before it, at the boundary
    # (a stretching tooth is deepest where it ruptures; the rupture may lie in block jp - 1)
    return count, _fmax(-ev[3, jp], -ev[3, max(jp - 1, 0)]), z_jump, False


# ------------------------------------------------------------------------------- one curve, fused
#: The per-curve values :func:`pulloff_rows` writes, in the order of its output's columns (the
#: deepest level's first, as :data:`WINDOW_RESULTS`).
COLUMNS = WINDOW_RESULTS + ("kf", "block_depth", "y0", "slope", "x0", "sw", "sxx", "line_sigma", "plain_at",
                            "flat", "sigma", "var_w", "var_lf", "n_events", "f_last", "z_last",
                            "last_is_deepest", "contact_force", "touched", "touched_app", "stuck", "too_few",
                            "saturated")
_N_TAIL = 2  # blocks at the far end whose within-block variance gives the white noise


@njit(**_JIT)
def _events(fmean, fz, bmean, zmean, line, k_free, kf, f_crit, sig_f, event_sigma, event_fraction, fine,
            P, br, ev):  # pragma: no cover - compiled
    """The rupture events of one curve (:mod:`afmpipe.pulloff.events`): their thresholds, the coarse
    test (:func:`_single_rise`) and, where it sees more than one rise, the fine look
    (:func:`_fine_events`). Returns (count, f_last, z_last, last_is_deepest)."""
    sig = sig_f if np.isfinite(sig_f) else 0.0
    least = event_fraction * abs(f_crit if np.isfinite(f_crit) else 0.0)
    edge_gain = math.sqrt(1.0 / fine + (fine / 2.0) ** 2 / (fine * (fine * fine - 1) / 12.0))
    thr_m = _nanmax2(event_sigma * math.sqrt(2.0 / fine) * sig, least)
    thr_l = _nanmax2(event_sigma * math.sqrt(2.0) * edge_gain * sig, least)
    count, f_last, z_last, deepest_last = 1, f_crit, np.nan, True
    if not _single_rise(bmean, zmean, line, k_free, thr_m, P[_COARSE_SHARE], br):
        count, f_last, z_last, deepest_last = _fine_events(fmean, fz, line, k_free, kf, f_crit, thr_m, thr_l,
                                                           fine, ev)
    if np.isfinite(f_crit) and f_crit > 0:
        count = max(count, 1)
    return count, f_last, z_last, deepest_last


@njit(**_JIT)
def _scratch(b, nb, fine, width, mm):  # pragma: no cover - compiled
    """The scratch rows of one curve's steps (:func:`_curve`), allocated once per thread."""
    nf = nb * fine
    return (np.empty(nf), np.empty(nf), np.empty((5, nb)), np.empty(nb, dtype=np.bool_),
            np.empty((8, nb)),  # the baseline's rows: median buffer, far line, residuals, weights, ...
            np.empty((7, nb), dtype=np.bool_),  # its masks
            np.empty((4, 7)),  # lines: the first round's, the far half's, the baseline, the plain line
            np.empty(_N_TAIL), np.empty((6, width + 1)), np.empty(width, dtype=np.bool_),
            np.empty(33),  # the power sums (9), their raw moments (8), the hinge's sums (16)
            np.empty(7), np.empty(2 * b), np.empty(2 * b, dtype=np.bool_), np.empty(mm),
            np.empty(mm, dtype=np.bool_), np.empty((10, nf + 1)))


@njit(**_JIT)
def _curve(i, yr, zr, b, nb, fit, event_sigma, event_fraction, m_ret, m_app, end_force, end_baseline, mm, P,
           row, scratch):  # pragma: no cover - compiled
    """Every step of the pull-off on curve ``i`` (:func:`pulloff_rows`), its values into ``row``."""
    fmean, fz, coarse, bvalid, fk, bk, lines, var_blocks, ws, wok, sm, lev, head, hok, ty, tok, ev = scratch
    bmean, zmean, bmean0, zmean0, br = coarse[0], coarse[1], coarse[2], coarse[3], coarse[4]
    first, line_far, line, plain = lines[0], lines[1], lines[2], lines[3]
    fine = int(P[_FINE])
    bf, nf = b // fine, nb * fine
    kend = _block_row(yr, zr, i, bf, nf, fine, fmean, fz, bmean, zmean, bmean0, zmean0, bvalid)
    stuck = _not_detached(bmean, zmean, bvalid, kend)
    sig_bw = _tail_variance(yr, i, kend, b, _N_TAIL, var_blocks) / math.sqrt(b)  # a block mean's
    sig_bw = sig_bw if np.isfinite(sig_bw) else 0.0  # white noise
    k_free, too_few = _free_baseline(bmean, zmean0, bmean0, bvalid, kend, sig_bw, event_sigma, event_fraction,
                                     P, fk, bk, first, line_far, line, plain)
    kf0, _ = _deepest_block(fmean, fz, line[0], line[1], line[2], k_free, nf, fine)
    flat = _level_only(line, zmean0, bmean0, bvalid, kend, k_free, fz[kf0], P, fk[0], bk[0])
    sigma, var_w, var_lf = _noise(zmean, kend, b, line[1], line[5], var_blocks)
    kf, depth0 = _deepest_block(fmean, fz, line[0], line[1], line[2], k_free, nf, fine)
    _window_level(yr, zr, i, kend, b, bf, kf, line, sigma, var_w, var_lf, depth0, fit, P, ws, wok, sm, lev)
    f_crit = lev[0]
    count, f_last, z_last, deepest_last = _events(fmean, fz, bmean, zmean, line, k_free, kf, f_crit,
                                                  math.sqrt(var_w / bf + var_lf), event_sigma, event_fraction,
                                                  fine, P, br, ev)
    force, touched, by_app = _contact(yr, zr, i, m_ret[i], mm, fz, zmean0, bmean0, bvalid, b, line,
                                      end_force[i], end_baseline[i], m_app[i], var_w, var_lf, kf, depth0,
                                      f_crit, P, ty, tok)
    row[:7] = lev
    row[7], row[8] = kf, depth0
    row[9:15] = line[:6]
    row[15] = plain[0] + plain[1] * (lev[1] - plain[2])
    row[16], row[17], row[18], row[19] = flat, sigma, var_w, var_lf
    row[20], row[21], row[22], row[23] = count, f_last, z_last, deepest_last
    row[24], row[25], row[26], row[27], row[28] = force, touched, by_app, stuck, too_few
    row[29] = _saturated(yr, i, kend, b, lev[6], P, head, hok)


@njit(**_JIT)
def pulloff_rows(yr, zr, b, nb, fit, event_sigma, event_fraction, m_ret, m_app, end_force, end_baseline, P,
                 out):  # pragma: no cover - compiled
    """Every step of the pull-off on each curve in turn, while its rows are in the CPU cache.

    Parameters
    ----------
    yr, zr
        The retracts (N x Lr, contact -> free), each analysed as ``nb`` coarse blocks of ``b``
        samples.
    fit
        Method ``"fit"`` (True) or ``"min"`` (False).
    event_sigma, event_fraction
        The smallest rupture event (:func:`afmpipe.pulloff.pulloff_arrays`).
    m_ret, m_app
        Samples compared for contact at the retract's start and the approach's end.
    end_force, end_baseline
        The approach's end and its far baseline there (NaN without an approach).
    P
        The settings vector (:func:`settings_vector`).
    out
        N x len(:data:`COLUMNS`), receives the per-curve values (flags as 0/1).

    Notes
    -----
    The steps (:func:`_curve`), in the order of :mod:`afmpipe.pulloff`: the block pass
    (:func:`_block_row`), ``not_detached`` (:func:`_not_detached`), the far end's noise
    (:func:`_tail_variance`), the free baseline (:func:`_free_baseline`), its level alone where its
    slope cannot be carried (:func:`_level_only`), the noise (:func:`_noise`), the deepest block
    and level (:func:`_deepest_block`, :func:`_window_level`), the events (:func:`_events`),
    contact (:func:`_contact`) and saturation (:func:`_saturated`). The scratch rows are allocated
    once per call (:func:`_scratch`).
    """
    n = yr.shape[0]
    mm = 1
    for i in range(n):
        mm = max(mm, m_ret[i])
    scratch = _scratch(b, nb, int(P[_FINE]), int(P[_WINDOW_BLOCKS]) * b, mm)
    for i in range(n):
        _curve(i, yr, zr, b, nb, fit, event_sigma, event_fraction, m_ret, m_app, end_force, end_baseline, mm,
               P, out[i], scratch)
