"""The force-curve Dataset: one schema that every reader returns and every step reads.

Dimensions ``curve`` and ``sample``. The samples of all curves lie end to end along ``sample`` (a
CF *contiguous ragged array*): curve ``i`` holds samples ``offset[i] : offset[i] + length[i]`` with
``offset = cumsum(length) - length`` (:func:`sample_offsets`); ``length`` is the CF count variable
(``sample_dimension = "sample"``). Memory and the store grow with the samples, not with the number
of curves times the longest one. Read a curve with :func:`curve_values`, select curves with
:func:`select_curves` (``isel(curve=...)`` alone would not take their samples along), and get
vectorisable blocks with :func:`by_length`. Datasets in the older padded layout (per-sample
variables on ``(curve, sample)``, NaN / segment -1 beyond ``length``; stores of schema 1, hand-made
test data) are accepted by :func:`by_length` and turned into the ragged layout by :func:`as_ragged`.
SI units in ``attrs`` (CF style ``units``, ``long_name``).

Per sample (``sample``)
    ``piezo_height`` [m]      piezo (z) position, larger = farther from the sample
    ``deflection_raw``        the rawest deflection the file holds, in ``raw_unit`` (V, m or N)
    ``force`` [N]             calibrated force, positive = repulsive (``calibrate``)
    ``segment`` (int8)        0 approach, 1 dwell, 2 retract (-1: padding, padded layout only)
    ``time`` [s]              time since the curve's start (NaN where the file has none)
Per curve (curve)
    ``length``                the curve's samples (the ragged array's count variable)
    ``acquired``              acquisition time, UTC (NaT where unknown)
    ``raw_unit``              "V", "m" or "N"
    ``spring_constant`` [N/m], ``spring_constant_source`` ("file", "manifest" or "none")
    ``sensitivity`` [m/V], ``sensitivity_source``
    ``file``, ``file_sha256``, ``format``, ``index_in_file``
    ``grid_i``, ``grid_j`` (int, -1 if not a map), ``grid_x``, ``grid_y`` [m] (NaN if not a map)

After alignment (:mod:`afmpipe.align`): ``rh`` [percent], ``temperature`` [K], ``rh_spread``
[percent], ``plateau`` (int, -1 in transitions), and the ``quality`` bits below.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Iterator
from types import MappingProxyType

import numpy as np
import xarray as xr

__all__ = [
    "SEGMENTS",
    "SEGMENT_PADDING",
    "QUALITY_FLAGS",
    "SAMPLE_VARIABLES",
    "quality_attrs",
    "calibrate",
    "force_factor",
    "is_ragged",
    "sample_offsets",
    "curve_values",
    "select_curves",
    "by_length",
    "as_ragged",
    "as_padded",
    "per_sample",
]

#: The per-sample variables of the schema.
SAMPLE_VARIABLES = ("piezo_height", "deflection_raw", "force", "segment", "time")

#: Segment labels and their codes.
SEGMENTS = MappingProxyType({"approach": 0, "dwell": 1, "retract": 2})
SEGMENT_PADDING = -1

#: Quality bits of a curve (CF ``flag_masks``); the pull-off step and alignment set them. What each
#: means: ``no_retract`` no retract samples; ``no_free_baseline`` too little free part after the
#: final detachment (or a retract too short to analyse); ``not_detached`` the ramp ended in contact;
#: ``saturated`` the detector hit its rail; ``multiple_events`` more than one rupture event;
#: ``low_snr`` S/N below the threshold; ``rh_transition`` taken while the RH was moving; ``no_rh``
#: no RH log near the curve; ``uncalibrated`` no spring constant / sensitivity; ``no_contact``
#: neither the approach nor the retract reached repulsive contact; ``no_adhesion`` no adhesion
#: above the noise. Which bits keep a curve out of the humidity fit is :mod:`afmpipe.quality`'s.
QUALITY_FLAGS = MappingProxyType(
    {
        "no_retract": 1,
        "no_free_baseline": 2,
        "not_detached": 4,
        "saturated": 8,
        "multiple_events": 16,
        "low_snr": 32,
        "rh_transition": 64,
        "no_rh": 128,
        "uncalibrated": 256,
        "no_contact": 512,
        "no_adhesion": 1024,
        # set when the curves are read: a hole in the retract (missing or non-finite samples, a jump
        # of the piezo) where a pull-off could hide
        "data_gap": 4096,
    }
)


def quality_attrs() -> dict:
    """CF attributes of the ``quality`` bit-mask variable."""
    return {
        "long_name": "quality flags",
        "flag_masks": np.array(list(QUALITY_FLAGS.values()), dtype=np.uint16),
        "flag_meanings": " ".join(QUALITY_FLAGS),
    }


def force_factor(raw_unit: np.ndarray, spring_constant: np.ndarray, sensitivity: np.ndarray) -> np.ndarray:
    """Newtons per raw unit, per curve: V -> sens*k, m -> k, N -> 1 (NaN where a value is missing).

    Parameters
    ----------
    raw_unit
        ``"V"``, ``"m"`` or ``"N"`` per curve; any other unit gives NaN.
    spring_constant
        k [N/m] per curve.
    sensitivity
        Deflection sensitivity s [m/V] per curve.

    Returns
    -------
    ndarray
        F per raw unit, per curve.

    References
    ----------
    [Butt 2005] (the optical lever: deflection = s V, Hooke's law F = k deflection).
    """
    raw_unit = np.asarray(raw_unit).astype(str)
    k = np.asarray(spring_constant, dtype=float)
    s = np.asarray(sensitivity, dtype=float)
    return np.select(
        [raw_unit == "V", raw_unit == "m", raw_unit == "N"],
        [s * k, k, np.ones_like(k)],
        default=np.nan,
    )


def calibrate(
    curves: xr.Dataset,
    spring_constant: float | np.ndarray | None = None,
    sensitivity: float | np.ndarray | None = None,
    source: str = "manual",
) -> xr.Dataset:
    """Recompute ``force`` from ``deflection_raw`` (no file is re-read).

    F = V * s * k for raw volts, d * k for raw metres, F itself for raw newtons.

    Parameters
    ----------
    curves
        A force-curve Dataset.
    spring_constant, sensitivity
        New values [N/m], [m/V] (scalars or one per curve); None keeps the current ones.
    source
        Recorded as the new values' source.

    References
    ----------
    [Butt 2005] (calibration of the optical lever and the spring constant).
    """
    out = curves.copy()
    n = out.sizes["curve"]
    for name, value in (("spring_constant", spring_constant), ("sensitivity", sensitivity)):
        if value is not None:
            out[name] = ("curve", np.broadcast_to(np.asarray(value, float), n).copy(), out[name].attrs)
            out[f"{name}_source"] = ("curve", np.full(n, source, dtype=object))
    factor = force_factor(out["raw_unit"].values, out["spring_constant"].values, out["sensitivity"].values)
    raw = out["deflection_raw"]
    out["force"] = (raw.dims, raw.values * per_sample(out, factor), {"units": "N", "long_name": "force"})
    return out


# ------------------------------------------------------------------------------ the ragged layout
def is_ragged(ds: xr.Dataset) -> bool:
    """Whether the per-sample variables lie on ``sample`` alone (the contiguous ragged layout)."""
    for name in SAMPLE_VARIABLES:
        if name in ds.variables:
            return ds[name].dims == ("sample",)
    return True  # no per-sample variable: nothing is padded


def _lengths(ds: xr.Dataset) -> np.ndarray:
    if "length" in ds:
        return ds["length"].values.astype(np.int64)
    return np.full(ds.sizes.get("curve", 0), ds.sizes.get("sample", 0), dtype=np.int64)


def sample_offsets(ds: xr.Dataset) -> np.ndarray:
    """The index of each curve's first sample along ``sample`` (ragged layout).

    >>> ds = xr.Dataset({"length": ("curve", [3, 1, 2])})
    >>> sample_offsets(ds).tolist()
    [0, 3, 4]
    """
    lengths = _lengths(ds)
    return np.cumsum(lengths) - lengths


def per_sample(ds: xr.Dataset, values: np.ndarray) -> np.ndarray:
    """A per-curve array broadcast to the per-sample variables' shape (either layout)."""
    values = np.asarray(values)
    if is_ragged(ds):
        return np.repeat(values, _lengths(ds))
    return values[:, None]


def curve_values(ds: xr.Dataset, name: str, i: int) -> np.ndarray:
    """The samples of curve ``i`` in the per-sample variable ``name`` (either layout, padding cut)."""
    n = int(_lengths(ds)[i])
    if is_ragged(ds):
        start = int(sample_offsets(ds)[i])
        return ds[name].values[start : start + n]
    return ds[name].values[i, :n]


def _gather(offsets: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The sample indices of curves at ``offsets`` with ``lengths``, end to end."""
    total = int(lengths.sum())
    starts = np.cumsum(lengths) - lengths
    return np.repeat(offsets - starts, lengths) + np.arange(total, dtype=np.int64)


def select_curves(ds: xr.Dataset, idx) -> xr.Dataset:
    """The curves ``idx`` (in that order) with their samples: ``isel(curve=idx)`` for the ragged layout.

    >>> ds = xr.Dataset({"length": ("curve", [3, 1, 2]), "force": ("sample", [0., 1, 2, 3, 4, 5])})
    >>> select_curves(ds, [2, 0])["force"].values.tolist()
    [4.0, 5.0, 0.0, 1.0, 2.0]
    """
    idx = np.asarray(idx, dtype=np.int64).reshape(-1)
    if not is_ragged(ds):
        out = ds.isel(curve=idx)
        n = int(_lengths(out).max()) if idx.size else 0
        return out.isel(sample=slice(0, n))
    lengths = _lengths(ds)
    take = _gather(sample_offsets(ds)[idx], lengths[idx])
    return ds.isel(curve=idx, sample=take)


def by_length(ds: xr.Dataset, names) -> Iterator[tuple[np.ndarray, dict[str, np.ndarray]]]:
    """The curves in blocks of one length: ``(indices, {name: array n_block x length})`` (either
    layout), for code vectorised over curves of one length. A block of every curve of a uniform
    ragged set (or of a padded set) is a view, else a copy of that block's samples only."""
    lengths = _lengths(ds)
    n = lengths.size
    ragged = is_ragged(ds)
    offsets = sample_offsets(ds) if ragged else None
    for lg in np.unique(lengths):
        idx = np.flatnonzero(lengths == lg)
        lg = int(lg)
        block = {}
        for name in names:
            values = ds[name].values
            if not ragged:
                rows = slice(None) if idx.size == n else idx
                block[name] = values[rows, :lg]
            elif idx.size == n:
                block[name] = values[: n * lg].reshape(n, lg)
            else:
                block[name] = values[offsets[idx][:, None] + np.arange(lg)]
        yield idx, block


def as_ragged(ds: xr.Dataset) -> xr.Dataset:
    """The Dataset in the contiguous ragged layout (a padded one converted; a ragged one as it is)."""
    if is_ragged(ds):
        return ds
    lengths = _lengths(ds)
    width = ds.sizes.get("sample", 0)
    keep = np.arange(width)[None, :] < lengths[:, None]
    out = ds.drop_dims("sample")
    for name, var in ds.data_vars.items():
        if var.dims == ("curve", "sample"):
            out[name] = xr.Variable(("sample",), var.values[keep], dict(var.attrs))
    out["length"] = xr.Variable(("curve",), lengths, {**ds["length"].attrs, **_LENGTH_ATTRS}
                                if "length" in ds else dict(_LENGTH_ATTRS))
    return out


def as_padded(ds: xr.Dataset, idx=None) -> xr.Dataset:
    """Curves ``idx`` (default: all) in the padded layout: per-sample variables on ``(curve, sample)``,
    NaN (segment -1) beyond each curve's ``length``. For code that draws or exports a few curves; its
    memory is the number of curves times the longest one, so never pad a whole session.

    >>> ds = xr.Dataset({"length": ("curve", [2, 1]), "force": ("sample", [1.0, 2.0, 3.0])})
    >>> as_padded(ds)["force"].values.tolist()
    [[1.0, 2.0], [3.0, nan]]
    """
    if not is_ragged(ds):
        return ds if idx is None else select_curves(ds, idx)
    sub = ds if idx is None else select_curves(ds, idx)
    lengths = _lengths(sub)
    width = int(lengths.max()) if lengths.size else 0
    keep = np.arange(width)[None, :] < lengths[:, None]
    out = sub.drop_dims("sample")
    for name, var in sub.data_vars.items():
        if var.dims == ("sample",):
            fill = SEGMENT_PADDING if var.dtype.kind == "i" else np.nan
            dtype = var.dtype if var.dtype.kind in "iu" else np.result_type(var.dtype, np.float64)
            arr = np.full((lengths.size, width), fill, dtype=dtype)
            arr[keep] = var.values
            out[name] = xr.Variable(("curve", "sample"), arr, dict(var.attrs))
    return out


#: CF attributes of the count variable of the ragged layout.
_LENGTH_ATTRS = {"long_name": "number of samples of the curve", "sample_dimension": "sample"}


class _CurvesModule(types.ModuleType):
    """This module, callable: ``afmpipe.curves(store)`` is :func:`afmpipe.study.curves` (every session's
    curves with a ``session`` coordinate), while ``afmpipe.curves`` stays the home of the curve schema."""

    def __call__(self, store, sessions=None) -> xr.Dataset:
        from .study import curves

        return curves(store, sessions)


sys.modules[__name__].__class__ = _CurvesModule
