"""Row-wise operations on (curve x sample) arrays: one curve a row, every function a loop over rows.

These are the array kernels of the pull-off sections: sums, weighted lines, medians and gathers
per row, over whole chunks of curves; ``line_at`` and ``masked_median`` call their compiled per-row
loops in :mod:`._kernels`. Masked entries are excluded by weights or by ``+inf`` padding.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rowsum", "wls", "line_at", "masked_median", "gather"]


def rowsum(a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """Row sums of ``a`` (or of ``a * b``) without a temporary (einsum)."""
    return np.einsum("ij->i", a) if b is None else np.einsum("ij,ij->i", a, b)


def wls(x: np.ndarray, y: np.ndarray, w: np.ndarray):
    """Weighted straight-line fit per row (x, y finite where w > 0).

    Returns (value at x0, slope, x0 = weighted mean of x, sum of weights, Sxx); the slope is 0
    where it is undefined (fewer than two distinct x).
    """
    sw = rowsum(w)
    with np.errstate(invalid="ignore", divide="ignore"):
        x0 = rowsum(w, x) / sw
        y0 = rowsum(w, y) / sw
        dx = x - x0[:, None]
        wdx = w * dx
        sxx = rowsum(wdx, dx)
        slope = (rowsum(wdx, y) - y0 * rowsum(wdx)) / sxx
    slope = np.where(np.isfinite(slope), slope, 0.0)
    return y0, slope, x0, sw, sxx


def line_at(vals: np.ndarray, ok: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Value at column ``at`` of the least-squares line through each row's valid samples (against the
    column index): the end of a short run of samples, with the noise of a fit instead of one sample
    (compiled: :func:`afmpipe.pulloff._kernels.line_at`; a row's result never depends on the others)."""
    from ._kernels import line_at as compiled

    n = vals.shape[0]
    at = np.ascontiguousarray(np.broadcast_to(np.asarray(at, dtype=float), (n,)))
    return compiled(np.asarray(vals, dtype=float), np.asarray(ok, dtype=bool), at)


def masked_median(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Row medians of ``a`` over ``mask`` (NaN for an empty row), as a sort of each row with +inf
    in the masked-out places would give (compiled: :func:`afmpipe.pulloff._kernels.masked_median_rows`)."""
    from ._kernels import masked_median_rows

    return masked_median_rows(np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(mask, dtype=bool))


def gather(a: np.ndarray, start: np.ndarray, width: int, limit: np.ndarray | None = None):
    """Rows ``a[i, start_i : start_i + width]`` (N x width) and a mask of finite values in [0, limit_i).

    A view where every row starts at the same column (a force map's segments); else one fancy index
    into a sliding-window view of the rows, with the rows whose window runs off either end of the
    row (or past ``limit``) gathered sample by sample. Entries outside the row hold its nearest
    valid sample (masked).
    """
    n, m = a.shape
    if n and (start == start[0]).all() and 0 <= start[0] and start[0] + width <= m and (
            limit is None or (limit >= start[0] + width).all()):  # one column range: a view
        vals = a[:, start[0] : start[0] + width]
        return vals, np.isfinite(vals)
    if n == 0 or m < width:
        return _gather_by_index(a, start, width, limit)
    inside = (start >= 0) & (start + width <= m)
    if limit is not None:
        inside &= start + width <= limit
    windows = np.lib.stride_tricks.sliding_window_view(a, width, axis=1)
    vals = windows[np.arange(n), np.clip(start, 0, m - width)]
    ok = np.isfinite(vals)
    edge = np.flatnonzero(~inside)
    if edge.size:
        vals[edge], ok[edge] = _gather_by_index(a[edge], start[edge], width,
                                                None if limit is None else limit[edge])
    return vals, ok


def _gather_by_index(a: np.ndarray, start: np.ndarray, width: int, limit: np.ndarray | None):
    """:func:`gather` sample by sample (any start, any limit)."""
    n, m = a.shape
    idx = start[:, None] + np.arange(width)[None, :]
    hi = m if limit is None else limit[:, None]
    ok = (idx >= 0) & (idx < hi)
    np.minimum(idx, max(m - 1, 0), out=idx)
    np.maximum(idx, 0, out=idx)
    vals = a[np.arange(n)[:, None], idx] if m else np.zeros(idx.shape)
    ok &= np.isfinite(vals)
    return vals, ok
