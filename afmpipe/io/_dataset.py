"""Raw curves (what a format reader parsed) -> the force-curve Dataset of :mod:`afmpipe.curves`.

Every reader parses its file into a list of :class:`RawCurve` (arrays in SI, deflection in its rawest
unit, the acquisition time as the instrument wrote it) and hands them to :func:`curves_to_dataset`,
which is the one place where

* the calibration is resolved (file values against the manifest's, per ``probe.calibration``),
  with the source of each value recorded per curve; a missing calibration names every missing key
  in one error;
* every curve is checked against :mod:`afmpipe.core.plausibility` (calibration, piezo range,
  deflection, force, duration, number of samples, acquisition time): impossible values reject the
  file with the reason, unusual ones become warnings in the curves' metadata (``warnings``);
* the acquisition time is put on UTC (the manifest's time zone and clock offset,
  :func:`afmpipe.align.instrument_time_to_utc`), the manifest's ``acquired`` filling in a file that
  has none;
* a hole in a retract (non-finite samples, a jump of the piezo) sets the ``data_gap`` quality bit;
* the samples of all curves are laid end to end (the contiguous ragged layout of :mod:`afmpipe.curves`):
  memory grows with the samples, never with the number of curves times the longest.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from ..core import plausibility
from ..core.errors import DataError, MetadataError
from ..curves import QUALITY_FLAGS, SEGMENT_PADDING, SEGMENTS, force_factor, quality_attrs

__all__ = ["RawCurve", "curves_to_dataset", "concat_curves", "SEGMENT_NAMES", "GAP_FACTOR"]

SEGMENT_NAMES = {v: k for k, v in SEGMENTS.items()}

_SAMPLE_ATTRS = {
    "piezo_height": {"units": "m", "long_name": "piezo height (larger = farther from the sample)"},
    "force": {"units": "N", "long_name": "force (positive = repulsive)"},
    "time": {"units": "s", "long_name": "time since the start of the curve"},
    "segment": {
        "long_name": "segment",
        "flag_values": np.array([SEGMENT_PADDING, *SEGMENTS.values()], dtype=np.int8),
        "flag_meanings": "padding " + " ".join(SEGMENTS),
    },
}


@dataclass
class RawCurve:
    """One curve as parsed from a file, before calibration and time alignment.

    Attributes
    ----------
    piezo_height
        Piezo (z) position [m], larger = farther from the sample.
    deflection
        The rawest deflection the file holds, in ``raw_unit``.
    segment
        Segment code per sample (:data:`afmpipe.curves.SEGMENTS`).
    raw_unit
        ``"V"``, ``"m"`` or ``"N"``.
    time
        Time since the curve's start [s], or None.
    acquired
        Acquisition time as the file states it: naive = instrument local clock, or tz-aware.
    spring_constant, sensitivity
        The file's calibration [N/m], [m/V], None where the file has none.
    index_in_file
        Index of the curve in its file (pixel index for maps).
    grid
        ``(i, j, x [m], y [m])`` for maps, None otherwise.
    metadata
        Anything else of interest from the header (JSON-able).
    """

    piezo_height: np.ndarray
    deflection: np.ndarray
    segment: np.ndarray
    raw_unit: str
    time: np.ndarray | None = None
    acquired: datetime | None = None
    spring_constant: float | None = None
    sensitivity: float | None = None
    index_in_file: int = 0
    grid: tuple[int, int, float, float] | None = None
    metadata: dict[str, Any] = field(default_factory=dict)


def _finite_positive(v: float | None) -> float | None:
    if v is None:
        return None
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def _resolve(file_value, manifest_value, mode: str) -> tuple[float, str]:
    file_value = _finite_positive(file_value)
    if manifest_value is not None and (mode == "override" or file_value is None):
        return float(manifest_value), "manifest"
    if file_value is not None:
        return file_value, "file"
    return math.nan, "none"


def _check_curve(c: RawCurve, path: str | None, n: int) -> None:
    for name in ("piezo_height", "deflection", "segment"):
        arr = getattr(c, name)
        if arr is None or np.shape(arr) != (n,):
            raise DataError(
                f"curve {c.index_in_file}: column {name} has {np.size(arr)} values, expected {n}",
                path=path,
                hint="the file is truncated or its columns do not match; re-export it",
            )
    if c.time is not None and np.shape(c.time) != (n,):
        raise DataError(f"curve {c.index_in_file}: time column has the wrong length", path=path)
    if n == 0:
        raise DataError(
            f"curve {c.index_in_file} has no data points", path=path, hint="re-export the curve"
        )
    for name in ("deflection", "piezo_height"):
        if not np.isfinite(getattr(c, name)).any():
            raise DataError(f"curve {c.index_in_file}: {name} holds no finite value (all NaN or inf)",
                            path=path, hint="the export is damaged; re-export the curve")
    if c.raw_unit not in ("V", "m", "N"):
        raise DataError(f"unknown raw deflection unit {c.raw_unit!r}", path=path)


@dataclass
class _Table:
    """The arrays of one file's curves: per sample (every curve end to end) and per curve."""

    lengths: np.ndarray
    height: np.ndarray
    defl: np.ndarray
    seg: np.ndarray
    tm: np.ndarray
    k: np.ndarray
    s: np.ndarray
    k_src: np.ndarray
    s_src: np.ndarray
    acquired: np.ndarray
    raw_unit: np.ndarray
    index: np.ndarray
    grid_i: np.ndarray
    grid_j: np.ndarray
    grid_x: np.ndarray
    grid_y: np.ndarray
    meta: np.ndarray
    quality: np.ndarray
    factor: np.ndarray

    @classmethod
    def allocate(cls, lengths: np.ndarray) -> _Table:
        """Room for curves of these lengths, end to end (per-curve values: NaN, NaT, grid -1)."""
        n_curve, total = len(lengths), int(lengths.sum())
        return cls(
            lengths=lengths,
            height=np.empty(total), defl=np.empty(total),
            seg=np.empty(total, dtype=np.int8), tm=np.full(total, np.nan),
            k=np.empty(n_curve), s=np.empty(n_curve),
            k_src=np.empty(n_curve, dtype=object), s_src=np.empty(n_curve, dtype=object),
            acquired=np.full(n_curve, np.datetime64("NaT", "ns")),
            raw_unit=np.empty(n_curve, dtype=object), index=np.empty(n_curve, dtype=np.int64),
            grid_i=np.full(n_curve, -1, dtype=np.int64), grid_j=np.full(n_curve, -1, dtype=np.int64),
            grid_x=np.full(n_curve, np.nan), grid_y=np.full(n_curve, np.nan),
            meta=np.empty(n_curve, dtype=object), quality=np.zeros(n_curve, dtype=np.uint16),
            factor=np.empty(n_curve),
        )


_CALIBRATION_KEYS = {
    "probe.spring_constant": ('[probe] spring_constant = "40 N/m"', "the spring constant"),
    "probe.deflection_sensitivity": ('[probe] deflection_sensitivity = "50 nm/V"',
                                     "the deflection sensitivity"),
}


def _calibrate(c: RawCurve, probe, path: str) -> tuple[float, str, float, str]:
    """The curve's spring constant and sensitivity with their sources (file / manifest / none), per
    the manifest's ``probe.calibration`` mode; one MetadataError naming every missing key."""
    mode = getattr(probe, "calibration", "override")
    k, k_src = _resolve(c.spring_constant, getattr(probe, "spring_constant", None), mode)
    s, s_src = _resolve(c.sensitivity, getattr(probe, "deflection_sensitivity", None), mode)
    missing = []
    if c.raw_unit in ("V", "m") and k_src == "none":
        missing.append("probe.spring_constant")
    if c.raw_unit == "V" and s_src == "none":
        missing.append("probe.deflection_sensitivity")
    if missing:
        what = " and ".join(_CALIBRATION_KEYS[m][1] for m in missing)
        unit = "in volts" if c.raw_unit == "V" else "a length"
        raise MetadataError(
            f"the deflection is {unit} but neither the file nor the manifest gives {what}",
            path=path,
            key=", ".join(missing),
            hint="add to session.toml: " + "; ".join(_CALIBRATION_KEYS[m][0] for m in missing),
        )
    return k, k_src, s, s_src


#: A retract sample step this many times the curve's median step is a jump of the piezo (a gap).
GAP_FACTOR = 20.0


def _has_gap(height: np.ndarray, defl: np.ndarray, seg: np.ndarray) -> bool:
    """Whether the retract has a hole: a non-finite sample inside it, or a piezo step over
    :data:`GAP_FACTOR` times its median step (samples lost where the pull-off may have been)."""
    r = np.flatnonzero(seg == SEGMENTS["retract"])
    if r.size < 3:
        return False
    inside = slice(int(r[0]), int(r[-1]) + 1)
    h, d = height[inside], defl[inside]
    if not (np.isfinite(h).all() and np.isfinite(d).all()):
        return True
    step = np.abs(np.diff(h))
    typical = _median(step)
    return typical > 0 and float(step.max()) > GAP_FACTOR * typical


def _median(x: np.ndarray) -> float:
    """``np.median`` of a finite 1-d array, by one partition (np.median's generic path costs ~50 us
    a call, more than the rest of a small curve's checks)."""
    n = x.size
    half = n // 2
    if n % 2:
        return float(np.partition(x, half)[half])
    part = np.partition(x, (half - 1, half))
    return 0.5 * (float(part[half - 1]) + float(part[half]))


class _Findings:
    """Unusual values of one file's curves: quantity -> (finding, number of curves, the extreme)."""

    def __init__(self) -> None:
        self.items: dict[str, list[Any]] = {}
        self.refused: dict[str, int] = {}

    def refuse(self, message: str) -> None:
        """A value refused without refusing the curve (an impossible acquisition time)."""
        self.refused[message] = self.refused.get(message, 0) + 1

    def add(self, quantity: str, finding, value: float) -> None:
        if finding is None:
            return
        entry = self.items.setdefault(quantity, [finding, 0, value])
        entry[1] += 1
        if abs(value) > abs(entry[2]):
            entry[2] = value

    def warnings(self, n_curves: int) -> list[list[str]]:
        out = []
        for quantity, (finding, n, extreme) in self.items.items():
            if quantity == "acquired":
                detail = f"{n} of {n_curves} curves, e.g. {finding.value}"
            else:
                detail = (f"{n} of {n_curves} curves, up to {plausibility.display(quantity, extreme)}"
                          if n_curves > 1 else finding.value)
            out.append([f"{finding.label} {finding.message}", detail])
        for message, n in self.refused.items():
            out.append([message, f"{n} of {n_curves} curves"])
        return out


@functools.lru_cache(maxsize=64)
def _force_factor_of(raw_unit: str, k: float, s: float) -> float:
    """:func:`afmpipe.curves.force_factor` of one curve (cached: a map's curves share their values)."""
    return float(force_factor(np.array([raw_unit]), np.array([k]), np.array([s]))[0])


def _plausible(c: RawCurve, k: float, s: float, path: str, findings: _Findings) -> float:
    """The curve against :mod:`afmpipe.core.plausibility`: raise for an impossible value, note unusual
    ones in ``findings``. Returns its force factor (newtons per raw unit, NaN if uncalibrated)."""
    i = c.index_in_file
    where = {"path": path}

    def check(quantity: str, value: float, key: str, **kw) -> None:
        try:
            findings.add(quantity, plausibility.check(quantity, value, key=key, **where, **kw), value)
        except DataError as exc:
            exc.message = f"curve {i}: {exc.message}"
            raise

    check("curve_samples", float(len(c.piezo_height)), "samples")
    for value, quantity, key in ((c.spring_constant, "spring_constant", "spring_constant"),
                                 (c.sensitivity, "deflection_sensitivity", "sensitivity")):
        if value is not None and math.isfinite(float(value)) and float(value) > 0:
            check(quantity, float(value), key)
    h = c.piezo_height[np.isfinite(c.piezo_height)]
    check("piezo_span", float(h.max() - h.min()), "piezo_height")
    d = c.deflection[np.isfinite(c.deflection)]
    peak = float(np.abs(d).max())
    if c.raw_unit == "V":
        check("deflection_volts_peak", peak, "deflection")
    metres = peak * s if c.raw_unit == "V" else peak if c.raw_unit == "m" else math.nan
    if math.isfinite(metres):
        check("deflection_peak", metres, "deflection")
    factor = _force_factor_of(c.raw_unit, float(k), float(s))
    if math.isfinite(factor):
        check("force_peak", peak * factor, "deflection")
    if c.time is not None and np.isfinite(c.time).sum() > 1:
        t = c.time[np.isfinite(c.time)]
        check("curve_duration", float(t.max() - t.min()), "time")
    return factor


def _manifest_time(group) -> datetime | None:
    """The ``acquired`` of the curves' ``[[curves]]`` table (a datetime, or an ISO 8601 string)."""
    value = (getattr(group, "options", None) or {}).get("acquired")
    if value is None or isinstance(value, datetime):
        return value
    try:
        return datetime.fromisoformat(str(value))
    except ValueError:
        raise MetadataError(f"acquired {value!r} is not ISO 8601", key="curves.acquired") from None


def _acquired(c: RawCurve, group, path: str, findings: _Findings, tz: str, offset: float) -> np.datetime64:
    """The curve's acquisition time on UTC (the manifest's ``acquired`` where the file has none).

    A time no AFM can have written (before 1986, more than a day ahead, beyond what ``datetime64[ns]``
    holds: a dead clock battery, a garbled date) is refused, not the curve: it gets no time (so no
    RH, flagged ``no_rh``) and a warning names the key. A manifest ``acquired`` was checked already.
    """
    from ..align import instrument_time_to_utc

    when = c.acquired if c.acquired is not None else _manifest_time(group)
    if when is None:
        return np.datetime64("NaT", "ns")
    key = "acquired" if c.acquired is not None else "curves.acquired"
    try:
        findings.add("acquired", plausibility.check_time(when, key=key, path=path, error=MetadataError), 0.0)
    except MetadataError as exc:
        findings.refuse(f"{key}: {exc.message}: the curve keeps no acquisition time (so no RH)")
        return np.datetime64("NaT", "ns")
    note = _dst_note(when, tz)
    if note:
        findings.refuse(f"{key}: {note}")
    return instrument_time_to_utc(when, tz, offset)


def _dst_note(when: datetime, tz: str) -> str | None:
    """What a DST change made of a naive wall-clock time: a repeated hour (taken as the first pass,
    summer time: one curve's time has no neighbours to resolve it by) or a skipped one."""
    if when.tzinfo is not None or tz in ("UTC", "Etc/UTC"):
        return None
    from datetime import UTC
    from zoneinfo import ZoneInfo

    zone = ZoneInfo(tz)
    first, second = when.replace(tzinfo=zone, fold=0), when.replace(tzinfo=zone, fold=1)
    if first.utcoffset() == second.utcoffset():
        return None
    if first.astimezone(UTC).astimezone(zone).replace(tzinfo=None) != when:
        return (f"{when.isoformat()} falls in the hour a DST change skips in {tz}: the clock does not "
                "follow DST? (then give a fixed zone such as \"Etc/GMT-1\")")
    return (f"{when.isoformat()} falls in the hour a DST change repeats in {tz}: taken as the first pass "
            "(summer time); give the file's UTC offset or a fixed zone to decide")


def _tabulate(raws: Sequence[RawCurve], lengths: np.ndarray, path: str, session, group) -> _Table:
    """The curves into one table, end to end: calibration resolved, values checked, times on UTC."""
    probe = getattr(session, "probe", None)
    tz = getattr(group, "timezone", "UTC")
    offset = float(getattr(group, "clock_offset", 0.0) or 0.0)
    t = _Table.allocate(lengths)
    findings = _Findings()
    start = 0
    for i, c in enumerate(raws):
        n = int(lengths[i])
        rows = slice(start, start + n)
        start += n
        t.height[rows] = c.piezo_height
        t.defl[rows] = c.deflection
        t.seg[rows] = c.segment
        if c.time is not None:
            t.tm[rows] = c.time
        t.k[i], t.k_src[i], t.s[i], t.s_src[i] = _calibrate(c, probe, path)
        t.factor[i] = _plausible(c, t.k[i], t.s[i], path, findings)
        t.acquired[i] = _acquired(c, group, path, findings, tz, offset)
        if _has_gap(t.height[rows], t.defl[rows], t.seg[rows]):
            t.quality[i] |= QUALITY_FLAGS["data_gap"]
        t.raw_unit[i] = c.raw_unit
        t.index[i] = c.index_in_file
        if c.grid is not None:
            t.grid_i[i], t.grid_j[i], t.grid_x[i], t.grid_y[i] = c.grid
    notes = findings.warnings(len(raws))
    n_gap = int(((t.quality & QUALITY_FLAGS["data_gap"]) > 0).sum())
    if n_gap:
        notes.append(["the retract has a hole (missing samples or a jump of the piezo) where the pull-off "
                      "may have been: flagged data_gap", f"{n_gap} of {len(raws)} curves"])
    for i, c in enumerate(raws):
        meta = dict(c.metadata)
        if notes:
            meta["warnings"] = notes
        t.meta[i] = json.dumps(meta, sort_keys=True, default=str)
    return t


def _variable(dims: str | tuple[str, ...], data: np.ndarray, attrs: dict | None = None) -> xr.Variable:
    """``xr.Variable`` of a NumPy array that already fits, without the constructor's coercion."""
    return xr.Variable(dims, data, attrs, fastpath=True)


def _variables(t: _Table, *, name: str, fmt: str, sha256: str) -> dict[str, xr.Variable]:
    """The Dataset's variables (force calibrated from the raw deflection)."""
    n_curve = len(t.lengths)
    # the factor of each curve as _plausible took it (afmpipe.curves.force_factor, one curve at a time)
    force = t.defl * (t.factor[0] if n_curve == 1 else np.repeat(t.factor, t.lengths))
    cs = ("sample",)
    V = _variable

    # fixed-width unicode instead of object arrays: xarray would run every object array through pandas
    return {
        "piezo_height": V(cs, t.height, dict(_SAMPLE_ATTRS["piezo_height"])),
        "deflection_raw": V(cs, t.defl, {"long_name": "raw deflection (unit per curve in raw_unit)",
                                         "units_variable": "raw_unit"}),
        "force": V(cs, force, dict(_SAMPLE_ATTRS["force"])),
        "segment": V(cs, t.seg, dict(_SAMPLE_ATTRS["segment"])),
        "time": V(cs, t.tm, dict(_SAMPLE_ATTRS["time"])),
        "length": V("curve", t.lengths, {"long_name": "number of samples of the curve",
                                         "sample_dimension": "sample"}),
        "acquired": V("curve", t.acquired, {"long_name": "acquisition time (UTC)"}),
        "raw_unit": V("curve", t.raw_unit.astype(str), {"long_name": "unit of deflection_raw"}),
        "spring_constant": V("curve", t.k, {"units": "N/m", "long_name": "cantilever spring constant"}),
        "spring_constant_source": V("curve", t.k_src.astype(str)),
        "sensitivity": V("curve", t.s, {"units": "m/V", "long_name": "deflection sensitivity (InvOLS)"}),
        "sensitivity_source": V("curve", t.s_src.astype(str)),
        "file": V("curve", np.full(n_curve, name, dtype=f"U{max(len(name), 1)}")),
        "file_sha256": V("curve", np.full(n_curve, sha256, dtype="U64")),
        "format": V("curve", np.full(n_curve, fmt, dtype=f"U{max(len(fmt), 1)}")),
        "index_in_file": V("curve", t.index),
        "grid_i": V("curve", t.grid_i),
        "grid_j": V("curve", t.grid_j),
        "grid_x": V("curve", t.grid_x, {"units": "m"}),
        "grid_y": V("curve", t.grid_y, {"units": "m"}),
        "metadata": V("curve", t.meta.astype(str), {"long_name": "other header values (JSON)"}),
        "quality": V("curve", t.quality, quality_attrs()),
    }


def curves_to_dataset(
    raws: Sequence[RawCurve],
    *,
    path: str | Path,
    fmt: str,
    group=None,
    session=None,
    sha256: str = "",
    relpath: str | None = None,
) -> xr.Dataset:
    """Build the force-curve Dataset (schema of :mod:`afmpipe.curves`) from parsed curves.

    Parameters
    ----------
    raws
        The curves of one file.
    path
        The file (for error messages).
    fmt
        Reader name, stored per curve.
    group
        The manifest's :class:`~afmpipe.manifest.FileGroup` (time zone, clock offset, ``acquired``), or
        None (UTC, 0 s).
    session
        The :class:`~afmpipe.manifest.Session` (calibration values and mode), or None.
    sha256
        The file's sha256, stored per curve.
    relpath
        The file name stored per curve (path relative to the session folder); ``path`` by default.

    Raises
    ------
    MetadataError
        If the force cannot be calibrated (the message names every manifest key to add), or an
        acquisition time is impossible.
    DataError
        If a curve is empty or inconsistent, or a value is impossible (:mod:`afmpipe.core.plausibility`).
    """
    path = str(path)
    if not raws:
        raise DataError("the file holds no curves", path=path, hint="check that it is a force-curve export")
    lengths = np.array([len(c.piezo_height) for c in raws], dtype=np.int64)
    for c, n in zip(raws, lengths, strict=True):
        _check_curve(c, path, int(n))
    table = _tabulate(raws, lengths, path, session, group)
    name = relpath if relpath is not None else path
    variables = _variables(table, name=name, fmt=fmt, sha256=sha256)
    return _fast_dataset(variables, {"curve": len(raws), "sample": int(lengths.sum())})


def _fast_dataset(variables: dict, dims: dict) -> xr.Dataset:
    """A Dataset from consistent Variables without xarray's merge/validation pass (10x the cost of
    parsing a small file). Falls back to the public constructor if the private one is gone."""
    direct = getattr(xr.Dataset, "_construct_direct", None)
    if direct is not None:
        try:
            return direct(variables, set(), dict(dims), {}, {})
        except TypeError:
            pass
    return xr.Dataset(variables)


def concat_curves(parts: Sequence[xr.Dataset], attrs: Mapping[str, Any] | None = None) -> xr.Dataset:
    """Concatenate force-curve Datasets: per-curve variables along ``curve``, the samples end to end.

    One ``np.concatenate`` per variable (``xarray.concat`` aligns and copies per part, which costs
    seconds for thousands of files). Variables missing from a part are filled (NaN, -1, "", 0).
    Padded parts (the older layout) are made ragged first.
    """
    from ..curves import as_ragged

    parts = [as_ragged(p) for p in parts if p.sizes.get("curve", 0) > 0]
    if not parts:
        return empty_curves()
    names: list[str] = []
    for p in parts:
        names += [v for v in p.variables if v not in names]
    variables = {}
    for name in names:
        ref = next(p.variables[name] for p in parts if name in p.variables)
        chunks = []
        for p in parts:
            if name in p.variables:
                chunks.append(p.variables[name].values)
            else:
                chunks.append(_filled(ref, p.sizes["curve"], p.sizes.get("sample", 0)))
        if "O" in {c.dtype.kind for c in chunks}:
            chunks = [c.astype(object) for c in chunks]
        data = np.concatenate(chunks, axis=0)
        variables[name] = xr.Variable(ref.dims, data, dict(ref.attrs), fastpath=True)
    dims = {"curve": sum(p.sizes["curve"] for p in parts),
            "sample": sum(p.sizes.get("sample", 0) for p in parts)}
    out = _fast_dataset(variables, dims)
    out.attrs.update(dict(parts[0].attrs))
    if attrs:
        out.attrs.update(attrs)
    return out


def _fill_value(dtype):
    if dtype.kind == "i":
        return SEGMENT_PADDING
    if dtype.kind == "u":
        return 0
    if dtype.kind == "M":
        return np.datetime64("NaT")
    if dtype.kind in "UO":
        return ""
    if dtype.kind == "b":
        return False
    return np.nan


def _filled(ref: xr.Variable, n_curve: int, n_sample: int) -> np.ndarray:
    shape = tuple(n_curve if d == "curve" else n_sample for d in ref.dims)
    return np.full(shape, _fill_value(ref.dtype), dtype=ref.dtype)


def empty_curves() -> xr.Dataset:
    """A force-curve Dataset with no curves."""
    raw = RawCurve(np.arange(4) * 1e-9, np.zeros(4), np.zeros(4, np.int8), "N")
    return curves_to_dataset([raw], path="", fmt="").isel(curve=slice(0, 0), sample=slice(0, 0))
