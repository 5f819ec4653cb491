"""Vendor text exports: JPK Data Processing, Bruker NanoScope ASCII, AFM Workshop CSV (single and
mapping zip), NT-MDT Nova text, Optics11 Chiaro text.

Each reader's quirks are in its docstring; all return :class:`~afmpipe.io._dataset.RawCurve` lists
with heights in metres (larger = farther from the sample) and the rawest deflection the file holds.
Dates come from the file's header only, never from its name or file time.
"""

from __future__ import annotations

import re
import warnings
import zipfile
import zlib
from datetime import datetime, timedelta, timezone
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np

from ..core.errors import FormatError, MetadataError
from ._dataset import RawCurve
from ._text import (
    as_bytes_array,
    check_line_length,
    count_byte,
    float_table,
    has_lone_cr,
    normalize_newlines,
    numeric_table,
    read_columns,
    split_header,
)
from ._util import check_zip_members, decode_text, guard, looks_like_jpk, parse_quantity, unit_factor

__all__ = [
    "parse_jpk_text", "sniff_jpk_text",
    "parse_bruker_ascii", "sniff_bruker_ascii",
    "parse_workshop", "sniff_workshop",
    "parse_ntmdt", "sniff_ntmdt",
    "parse_chiaro", "sniff_chiaro",
    "parse_zip", "sniff_zip",
]

_MAX_ZIP_MEMBER = 512 * 1024 * 1024


def _option(group, name: str, default=None):
    opts = getattr(group, "options", None) or {}
    return opts.get(name, default)


def _bytes(path, data: bytes | None) -> bytes:
    if data is None:
        with open(path, "rb") as fh:
            data = fh.read()
    if b"\x00" in data:
        decode_text(data, path)  # raises a FormatError naming the line
    check_line_length(data, path, cr=True)  # CR-only files count their CRs as line ends
    return data


# ------------------------------------------------------------------------------- JPK text export
# Zone abbreviations seen in JPK exports -> UTC offset [h]. Used only when the manifest's zone does not
# produce the abbreviation itself at that date (an abbreviation alone is ambiguous: IST, CST...).
_ZONE_ABBREVIATIONS = {
    "UTC": 0, "GMT": 0, "WET": 0, "BST": 1, "WEST": 1, "CET": 1, "CEST": 2, "EET": 2, "EEST": 3,
    "MSK": 3, "JST": 9, "KST": 9, "AEST": 10, "AEDT": 11, "NZST": 12, "NZDT": 13,
    "EST": -5, "EDT": -4, "CDT": -5, "MST": -7, "MDT": -6, "PST": -8, "PDT": -7,
}


def sniff_jpk_text(head: bytes, suffix: str) -> bool:
    """``# TEXT EXPORT`` first line, or JPK's ``# xPosition:``/``# springConstant:`` keys."""
    h = head.lstrip(b"\xef\xbb\xbf")
    return h.startswith(b"# TEXT EXPORT") or (h.startswith(b"#") and b"# fancyNames:" in head)


def _jpk_date(text: str, group, path, line: int) -> tuple[datetime | None, str | None]:
    """``Wed Jun 30 12:04:16 BST 2021`` -> a datetime (aware where the zone is known) and a warning."""
    parts = text.split()
    if len(parts) != 6:
        raise MetadataError(f"date {text!r} is not 'Www Mmm dd HH:MM:SS ZZZ yyyy'", path=path, line=line,
                            key="date")
    abbr = parts[4]
    try:
        naive = datetime.strptime(" ".join(parts[:4] + parts[5:]), "%a %b %d %H:%M:%S %Y")
    except ValueError:
        raise MetadataError(f"date {text!r} cannot be parsed", path=path, line=line, key="date") from None
    zone = getattr(group, "timezone", "UTC")
    local = naive.replace(tzinfo=ZoneInfo(zone))
    if local.tzname() == abbr:
        return local, None
    if abbr in _ZONE_ABBREVIATIONS:
        aware = naive.replace(tzinfo=timezone(timedelta(hours=_ZONE_ABBREVIATIONS[abbr])))
        warn = None
        if group is not None and zone != "UTC":
            warn = f"the file's zone {abbr} is not what timezone = {zone!r} gives; the file's {abbr} is used"
        return aware, warn
    return naive, f"unknown zone abbreviation {abbr!r}: the manifest's timezone {zone!r} is used"


def _jpk_tables_in_one_pass(data: bytes, blocks: list[dict]) -> dict[int, np.ndarray]:
    """Every segment's numbers from one pandas call over the whole export (comments skipped).

    Segments may have fewer columns (the pause): pandas pads their rows on the right with NaN, and
    each segment's rows are split off by its line count. Any doubt (blank lines, rows that do not
    add up, text) returns {} and the segments are read one by one with line-precise errors.
    """
    import pandas as pd

    if not blocks:
        return {}
    widths = [len(b["header"].get("columns", ("", 0))[0].split()) for b in blocks]
    if min(widths) == 0:
        return {}
    try:
        with warnings.catch_warnings():  # a row wider than its segment's columns: read one by one
            warnings.simplefilter("error", pd.errors.ParserWarning)
            frame = read_columns(data, sep=" ", header=None, comment="#", names=list(range(max(widths))),
                                 skip_blank_lines=True, index_col=False)
        table = float_table(frame, list(frame))
    except (ValueError, TypeError, pd.errors.ParserError, pd.errors.EmptyDataError, pd.errors.ParserWarning,
            UnicodeDecodeError, OverflowError):
        return {}
    # rows per segment: its lines up to the last non-blank one (blank lines inside -> mismatch -> {})
    rows = [b["n_lines"] + 1 - _trailing_newlines(b["rows"][0]) for b in blocks]
    if sum(rows) != table.shape[0]:
        return {}
    out, start = {}, 0
    for b, n in zip(blocks, rows, strict=True):
        out[id(b)] = table[start : start + n]
        start += n
    return out


def _trailing_newlines(block: bytes) -> int:
    """Line ends in the block's trailing whitespace (its rows are its lines up to the last non-blank
    one: ``block.rstrip().count(b"\n") + 1`` without a second pass over the block)."""
    return block[len(block.rstrip()):].count(b"\n")


_JPK_HEIGHTS = ("height", "measuredHeight", "smoothedMeasuredHeight")
_JPK_SEGMENT_CODES = {"extend": 0, "approach": 0, "pause": 1, "retract": 2}


def _jpk_blocks(data: bytes, path, a: np.ndarray) -> list[dict]:
    """The export cut into blocks: '#' header lines, then numeric rows up to the next header line.

    Each block is ``{"header": {key: (value, line)}, "rows": (bytes, first line), "n_lines": int}``;
    a segment's header holds the keys that came before it (each segment repeats the curve's header;
    ``columns``, ``units``, ``segment``, ``segmentIndex`` are the segment's own). ``a``: ``data`` as
    a uint8 array (:func:`~afmpipe.io._text.as_bytes_array`), which counts each block's lines.
    """
    blocks: list[dict] = []
    hdr: dict[str, tuple[str, int]] = {}
    pos, lineno, n = 0, 0, len(data)
    while pos < n:
        end = data.find(b"\n", pos)
        end = n if end < 0 else end
        lineno += 1
        if data.startswith(b"#", pos):
            text = data[pos + 1:end].decode("latin-1").strip()
            key, sep_, value = text.partition(":")
            if sep_ and key.strip():
                hdr[key.strip()] = (value.strip(), lineno)
            pos = end + 1
            continue
        if not data[pos:end].strip():
            pos = end + 1
            continue
        # numeric rows up to the next header line
        nxt = data.find(b"#", pos)  # one-byte search (memchr); '#' only starts header lines
        while nxt > 0 and data[nxt - 1] != 10:
            nxt = data.find(b"#", nxt + 1)
        block_end = n if nxt < 0 else nxt
        if "segmentIndex" not in hdr and "columns" not in hdr:
            raise FormatError("data rows before any '# columns:' header", path=path, line=lineno)
        n_lines = count_byte(a, 10, pos, block_end)
        blocks.append({"header": hdr, "rows": (data[pos:block_end], lineno), "n_lines": n_lines})
        lineno += n_lines - 1
        hdr = {k: v for k, v in hdr.items() if k not in ("columns", "units", "segment", "segmentIndex")}
        pos = block_end
    if not blocks:
        raise FormatError("no segments with data", path=path, hint="is this a JPK text export?")
    return blocks


def _jpk_curves(blocks: list[dict]) -> list[dict]:
    """Segments grouped into curves: a new ``# index:`` or a segment index 0 starts a curve."""
    curves: list[dict] = []
    for blk in blocks:
        index = blk["header"].get("index", ("0", 0))[0]
        seg_index = blk["header"].get("segmentIndex", ("0", 0))[0]
        if not curves or curves[-1]["index"] != index or seg_index == "0":
            curves.append({"index": index, "header": blk["header"], "segments": []})
        curves[-1]["segments"].append(blk)
    return curves


def _jpk_columns(sg: dict, path) -> tuple[list[str], list[str], int, str]:
    """A segment's columns, their units, its segment code and its height column, checked."""
    h = sg["header"]
    for req in ("columns", "units"):
        if req not in h:
            raise FormatError(f"a segment has no '# {req}:' line", path=path, key=req,
                              line=sg["rows"][1] - 1)
    cols = h["columns"][0].split()
    units = h["units"][0].split()
    if len(cols) != len(units):
        raise FormatError(f"{len(units)} units for {len(cols)} columns", path=path,
                          line=h["units"][1], key="units")
    name = h.get("segment", ("extend", 0))[0].lower()
    code = _JPK_SEGMENT_CODES.get(name)
    if code is None:
        raise FormatError(f"unknown segment {name!r}", path=path, line=h["segment"][1], key="segment")
    hcol = next((x for x in _JPK_HEIGHTS if x in cols), None)
    if hcol is None or "vDeflection" not in cols:
        raise FormatError("a segment lacks a height or vDeflection column", path=path,
                          line=h["columns"][1], key="columns")
    return cols, units, code, hcol


def _jpk_segment(sg: dict, tables: dict[int, np.ndarray], path, t_end: float):
    """One segment's height [m], deflection (in its SI kind), codes and time [s] (continuing from
    ``t_end`` where the file has per-segment times). Returns (height, deflection, kind, codes, time)."""
    h = sg["header"]
    cols, units, code, hcol = _jpk_columns(sg, path)
    block, first = sg["rows"]
    arr = tables.get(id(sg))
    if arr is None or arr.shape[1] < len(cols) or np.isnan(arr[:, : len(cols)]).any():
        arr = numeric_table(block, sep=" ", ncols=len(cols), path=path, first_line=first)
    else:
        arr = arr[:, : len(cols)]
    h_kind, h_fac = unit_factor(units[cols.index(hcol)])
    d_kind, d_fac = unit_factor(units[cols.index("vDeflection")])
    if h_kind != "m":
        raise FormatError(f"{hcol} unit {units[cols.index(hcol)]!r} is not a length", path=path,
                          line=h["units"][1], key="units")
    if d_kind not in ("V", "m", "N"):
        raise FormatError("vDeflection unit is not V, m or N", path=path, line=h["units"][1],
                          key="units")
    if "seriesTime" in cols:
        time = arr[:, cols.index("seriesTime")]
    elif "time" in cols:
        t = arr[:, cols.index("time")]
        time = t - t[0] + t_end
    else:
        time = np.full(arr.shape[0], np.nan)
    return (arr[:, cols.index(hcol)] * h_fac, arr[:, cols.index("vDeflection")] * d_fac, d_kind,
            np.full(arr.shape[0], code, dtype=np.int8), time)


def _jpk_calibration(h: dict, path, k: float | None, s: float | None) -> tuple[float | None, float | None]:
    """A segment header's ``springConstant`` [N/m] and ``sensitivity`` [m/V], else the values so far."""
    if "springConstant" in h:
        k = parse_quantity(h["springConstant"][0] + " N/m", "N/m", key="springConstant", path=path,
                           line=h["springConstant"][1])
    if "sensitivity" in h:
        s = parse_quantity(h["sensitivity"][0] + " m/V", "m/V", key="sensitivity", path=path,
                           line=h["sensitivity"][1])
    return k, s


def _jpk_curve(c: dict, ci: int, tables: dict[int, np.ndarray], path, group) -> RawCurve:
    """One curve of the export from its segments (one deflection unit throughout)."""
    heights, defls, segs, times = [], [], [], []
    k = s = None
    raw_unit = None
    acquired = None
    warnings = []
    t_end = 0.0
    for sg in c["segments"]:
        h = sg["header"]
        height, defl, d_kind, codes, time = _jpk_segment(sg, tables, path, t_end)
        if raw_unit is None:
            raw_unit = d_kind
        elif raw_unit != d_kind:
            raise FormatError("vDeflection changes unit between segments", path=path,
                              line=h["units"][1], key="units")
        k, s = _jpk_calibration(h, path, k, s)
        if acquired is None and "date" in h:
            acquired, warn = _jpk_date(h["date"][0], group, path, h["date"][1])
            if warn:
                warnings.append(warn)
        heights.append(height)
        defls.append(defl)
        segs.append(codes)
        times.append(time)
        t_end = float(time[-1]) if np.isfinite(time[-1]) else t_end
    defl = np.concatenate(defls)
    # the export holds calibrated values: go back to volts where the calibration is in the file
    if raw_unit == "N" and k and s:
        defl, raw_unit = defl / (k * s), "V"
    elif raw_unit == "m" and s:
        defl, raw_unit = defl / s, "V"
    time = np.concatenate(times)
    if np.isfinite(time).all():
        time = time - time[0]
    meta = {"instrument": c["header"].get("data-description.instrument", ("", 0))[0]}
    if warnings:
        meta["warning"] = "; ".join(warnings)
    return RawCurve(
        piezo_height=np.concatenate(heights), deflection=defl, segment=np.concatenate(segs),
        raw_unit=raw_unit or "V", time=time, acquired=acquired, spring_constant=k, sensitivity=s,
        index_in_file=ci, grid=_jpk_grid(c["header"]), metadata=meta,
    )


def _jpk_grid(header: dict) -> tuple[int, int, float, float] | None:
    """A force map's pixel: ``iIndex``, ``jIndex`` and the ``xPosition``/``yPosition`` [m]."""
    if "iIndex" in header and "jIndex" in header:
        return (int(header["iIndex"][0]), int(header["jIndex"][0]),
                float(header.get("xPosition", ("nan", 0))[0]), float(header.get("yPosition", ("nan", 0))[0]))
    return None


@guard
def parse_jpk_text(path, data: bytes | None = None, group=None, *, session=None) -> list[RawCurve]:
    """JPK Data Processing ``TEXT EXPORT``.

    Quirks: CRLF; a general ``# key: value`` header, then per segment its own header block
    (``# segment: extend|pause|retract``, ``# columns:``, ``# units:``, ``# springConstant:``,
    ``# sensitivity:``, ``# date: Wed Jun 30 12:04:16 BST 2021`` with a zone abbreviation);
    segments may have different column sets (the pause has 6, extend/retract 9). ``vDeflection`` is
    in the unit its ``# units:`` entry says (N, m or V); height is ``height`` (else ``measuredHeight``).
    Several curves (``# index:`` blocks) give several curves.
    """
    data = _bytes(path, data)
    if has_lone_cr(data, as_bytes_array(data)):
        data = normalize_newlines(data)  # lone CRs; CRLF alone is handled as it is (stripped per line)
    blocks = _jpk_blocks(data, path, as_bytes_array(data))
    curves = _jpk_curves(blocks)
    tables = _jpk_tables_in_one_pass(data, blocks)
    return [_jpk_curve(c, ci, tables, path, group) for ci, c in enumerate(curves)]


# ------------------------------------------------------------------------ Bruker NanoScope ASCII
_BRUKER_COL = re.compile(r"^(?P<q>[A-Za-z][A-Za-z_]*?)_(?:(?P<u1>nm|um|V|mV|nN|pN|uN)_(?P<d1>Ex|Rt)|"
                         r"(?P<d2>Ex|Rt)_(?P<u2>nm|um|V|mV|nN|pN|uN))$")


def sniff_bruker_ascii(head: bytes, suffix: str) -> bool:
    """One tab-separated header row of ``<quantity>_<unit>_<Ex|Rt>`` names."""
    first = head.split(b"\n", 1)[0].decode("latin-1").strip()
    names = [x for x in first.split("\t") if x]
    return len(names) >= 2 and all(_BRUKER_COL.match(x) for x in names) and any("Defl" in x for x in names)


_BRUKER_HEIGHTS = ("Calc_Ramp", "Ramp", "ZSensor", "Z", "Height_Sensor", "Zsnsr")


@guard
def parse_bruker_ascii(path, data: bytes | None = None, group=None, *, session=None) -> list[RawCurve]:
    """Bruker NanoScope Analysis "ASCII Export" of a force curve.

    Quirks: one header row (``Calc_Ramp_Ex_nm  Calc_Ramp_Rt_nm  Defl_V_Ex  Defl_V_Rt``), a trailing tab
    on every row, CRLF, ``%e`` numbers with 3-digit exponents. No calibration and no date in the file
    (the manifest must give them). The ramp grows toward the sample, so ``piezo_height = -ramp``;
    the retract columns are in time order (starting in contact).
    """
    data = normalize_newlines(_bytes(path, data))
    nl = data.find(b"\n")
    if nl < 0:
        raise FormatError("no data rows after the header row", path=path, line=1)
    names = [x.strip() for x in data[:nl].decode("latin-1").split("\t")]
    trailing = bool(names) and names[-1] == ""
    names_clean = [x for x in names if x]
    parsed = {}
    for ci, name in enumerate(names_clean):
        m = _BRUKER_COL.match(name)
        if m is None:
            raise FormatError(f"column {name!r} is not <quantity>_<unit>_<Ex|Rt>", path=path, line=1,
                              key=name)
        q = m.group("q")
        unit = m.group("u1") or m.group("u2")
        direction = m.group("d1") or m.group("d2")
        parsed[(q, direction)] = (ci, unit)
    ncols = len(names) if trailing else len(names_clean)
    arr = numeric_table(data[nl + 1:], sep="\t", ncols=ncols, path=path, first_line=2,
                        usecols=list(range(len(names_clean))))
    hq = next((q for q in _BRUKER_HEIGHTS if (q, "Ex") in parsed), None)
    dq = next((q for q in ("Defl", "Deflection", "TM_Defl") if (q, "Ex") in parsed), None)
    if hq is None or dq is None or (hq, "Rt") not in parsed or (dq, "Rt") not in parsed:
        raise FormatError("needs ramp and deflection columns for both Ex and Rt", path=path, line=1,
                          key="columns")
    segs_h, segs_d, codes = [], [], []
    d_kind = None
    for direction, code in (("Ex", 0), ("Rt", 2)):
        hi, hu = parsed[(hq, direction)]
        di, du = parsed[(dq, direction)]
        h_kind, h_fac = unit_factor(hu)
        kind, d_fac = unit_factor(du)
        d_kind = kind
        h = arr[:, hi]
        d = arr[:, di]
        ok = np.isfinite(h) & np.isfinite(d)
        segs_h.append(-h[ok] * h_fac)
        segs_d.append(d[ok] * d_fac)
        codes.append(np.full(int(ok.sum()), code, dtype=np.int8))
    return [RawCurve(
        piezo_height=np.concatenate(segs_h), deflection=np.concatenate(segs_d),
        segment=np.concatenate(codes), raw_unit=d_kind or "V",
        metadata={"columns": names_clean},
    )]


# --------------------------------------------------------------------------------- AFM Workshop
# linear: the quantity is stripped after the match (no two quantifiers share the blanks)
_WS_COL = re.compile(r"^(Extend|Retract)[ \t]([^()]*)\(([^)]*)\)$")


def sniff_workshop(head: bytes, suffix: str) -> bool:
    """``Force-Distance Curve`` first line and an ``Extend Z-Sense(nm)`` column row."""
    return head.lstrip(b"\xef\xbb\xbf").startswith(b"Force-Distance Curve")


def _ws_date(date: str, time: str, path, line: int) -> datetime:
    for dfmt in ("%A, %B %d, %Y", "%d %B %Y", "%B %d, %Y", "%Y-%m-%d", "%A, %d %B %Y"):
        try:
            d = datetime.strptime(date.strip(), dfmt)
            break
        except ValueError:
            continue
    else:
        raise MetadataError(f"date {date!r} cannot be parsed", path=path, line=line, key="Date")
    for tfmt in ("%I:%M:%S %p", "%H:%M:%S", "%I:%M %p", "%H:%M"):
        try:
            t = datetime.strptime(time.strip(), tfmt)
            break
        except ValueError:
            continue
    else:
        raise MetadataError(f"time {time!r} cannot be parsed", path=path, line=line + 1, key="Time")
    return d.replace(hour=t.hour, minute=t.minute, second=t.second)


def _ws_header(lines: list[str]) -> dict[str, tuple[str, int]]:
    """``Key: value`` header lines -> {key: (value, line)}."""
    header: dict[str, tuple[str, int]] = {}
    for ln, line in enumerate(lines, start=1):
        if ":" in line:
            key, value = line.split(":", 1)
            header[key.strip()] = (value.strip(), ln)
    return header


def _ws_columns(names: list[str], path, first: int) -> dict[tuple[str, str], tuple[int, str]]:
    """``Extend Z-Sense(nm)`` column names -> {(direction, quantity): (index, unit)}."""
    cols = {}
    for ci, name in enumerate(names):
        m = _WS_COL.match(name)
        if m is None:
            if name:
                raise FormatError(f"column {name!r} is not 'Extend|Retract <quantity>(<unit>)'", path=path,
                                  line=first, key=name)
            continue
        cols[(m.group(1), m.group(2).strip())] = (ci, m.group(3))
    return cols


def _ws_segments(arr: np.ndarray, cols: dict, path, first: int):
    """Extend and retract: height [m] (``-Z-Sense``), deflection in its SI kind, segment codes.
    Returns (height, deflection, codes, kind)."""
    hs, ds, codes = [], [], []
    kinds = set()
    for direction, code in (("Extend", 0), ("Retract", 2)):
        hkey = next((q for q in ("Z-Sense", "Z Sense", "Z", "Z-Drive") if (direction, q) in cols), None)
        dkey = next((q for q in ("T-B", "Force", "Deflection") if (direction, q) in cols), None)
        if hkey is None or dkey is None:
            raise FormatError(f"no {direction} Z-Sense / T-B (or Force) columns", path=path, line=first,
                              key="columns")
        hi, hu = cols[(direction, hkey)]
        di, du = cols[(direction, dkey)]
        h_kind, h_fac = unit_factor(hu)
        d_kind, d_fac = unit_factor(du)
        if h_kind != "m" or d_kind not in ("V", "m", "N"):
            raise FormatError(f"unexpected units {hu!r}/{du!r}", path=path, line=first, key="columns")
        kinds.add(d_kind)
        h, d = arr[:, hi], arr[:, di]
        ok = np.isfinite(h) & np.isfinite(d)
        hs.append(-h[ok] * h_fac)  # Z-Sense grows toward the sample
        ds.append(d[ok] * d_fac)
        codes.append(np.full(int(ok.sum()), code, dtype=np.int8))
    if len(kinds) != 1:
        raise FormatError("extend and retract deflection have different units", path=path, line=first)
    return np.concatenate(hs), np.concatenate(ds), np.concatenate(codes), kinds.pop()


def _ws_calibration(header: dict, path, meta: dict) -> tuple[float | None, float | None]:
    """``Force Constant, nN/nm`` -> k [N/m]; ``Light Lever Gain, mV/nm`` -> sensitivity 1/gain [m/V]
    (software 4); notes the software's default values in ``meta``."""
    k = s = None
    if "Force Constant, nN/nm" in header:
        v, ln = header["Force Constant, nN/nm"]
        k = parse_quantity(f"{v} nN/nm", "N/m", key="Force Constant", path=path, line=ln)
    if "Light Lever Gain, mV/nm" in header:
        v, ln = header["Light Lever Gain, mV/nm"]
        gain = parse_quantity(f"{v} V/m", "V/m", key="Light Lever Gain", path=path, line=ln) * 1e6
        if gain > 0:
            s = 1.0 / gain
    if k == 1.0 and s is not None and abs(s - 1e-6) < 1e-18:
        meta["note"] = "the header's Force Constant and Light Lever Gain are the software defaults (1.0)"
    return k, s


def _ws_grid(header: dict, path, meta: dict) -> tuple[int, int, float, float] | None:
    """A mapping point's position (``X, um`` / ``Y, um``), its grid indices set later by the zip."""
    x = y = np.nan
    if "X, um" in header and "Y, um" in header:
        x = parse_quantity(header["X, um"][0] + " um", "m", key="X", path=path, line=header["X, um"][1])
        y = parse_quantity(header["Y, um"][0] + " um", "m", key="Y", path=path, line=header["Y, um"][1])
    if meta.get("Mode", "").lower() == "mapping":
        return (-1, -1, x, y)
    return None


def _workshop_one(path, data: bytes) -> RawCurve:
    data = normalize_newlines(data)
    lines, off, first = split_header(data, lambda b: b.startswith((b"Extend", b"Retract")))
    if off >= len(data):
        raise FormatError("no 'Extend ...,Retract ...' column row", path=path,
                          hint="is this an AFM Workshop force-distance CSV?")
    header = _ws_header(lines)
    nl = data.find(b"\n", off)
    nl = len(data) if nl < 0 else nl
    names = [x.strip() for x in data[off:nl].decode("latin-1").split(",")]
    cols = _ws_columns(names, path, first)
    arr = numeric_table(data[nl + 1:], sep=",", ncols=len(names), path=path, first_line=first + 1)
    height, defl, codes, kind = _ws_segments(arr, cols, path, first)
    meta: dict = {}
    k, s = _ws_calibration(header, path, meta)
    acquired = None
    if "Date" in header and "Time" in header:
        acquired = _ws_date(header["Date"][0], header["Time"][0], path, header["Date"][1])
    for key in ("Mode", "Point", "Software Version", "File Format"):
        if key in header:
            meta[key] = header[key][0]
    return RawCurve(
        piezo_height=height, deflection=defl, segment=codes, raw_unit=kind, acquired=acquired,
        spring_constant=k, sensitivity=s, grid=_ws_grid(header, path, meta), metadata=meta,
    )


@guard
def parse_workshop(path, data: bytes | None = None, group=None, *, session=None) -> list[RawCurve]:
    """AFM Workshop force-distance CSV.

    Quirks: a ``Key:<TAB>value`` header (``Date: Wednesday, August 1, 2018`` / ``Time: 1:06:09 PM``
    in 12-hour form, or ``15 January 2021`` / ``13:11:45``), then ``Extend Z-Sense(nm),Extend T-B(V),
    Retract Z-Sense(nm),Retract T-B(V)`` (or ``Force(nN)``), CRLF. Z-Sense grows toward the sample
    (``piezo_height = -Z``). Software 4 adds ``Force Constant, nN/nm`` and ``Light Lever Gain, mV/nm``
    (sensitivity = 1/gain). Mapping files carry the point's ``X, um`` / ``Y, um``.
    """
    return [_workshop_one(path, _bytes(path, data))]


# --------------------------------------------------------------------------------------- NT-MDT
_NUM_COMMA = rb"-?\d+(,\d+)?([eE][-+]?\d+)?"
_NTMDT_ROW = re.compile(rb"^\s*" + _NUM_COMMA + rb"\t" + _NUM_COMMA + rb"\t" + _NUM_COMMA + rb"\s*$")


def sniff_ntmdt(head: bytes, suffix: str) -> bool:
    """No header: three tab-separated numbers with decimal commas per line."""
    lines = [x for x in head.split(b"\n")[:5] if x.strip()]
    return bool(lines) and all(_NTMDT_ROW.match(x) for x in lines[: max(1, len(lines) - 1)])


def _crop_constant_start(height: np.ndarray, defl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop the constant padding at the start of an NT-MDT column (keep its last point)."""
    change = np.flatnonzero(defl != defl[0])
    if change.size == 0:
        return height, defl
    start = max(int(change[0]) - 1, 0)
    return height[start:], defl[start:]


@guard
def parse_ntmdt(path, data: bytes | None = None, group=None, *, session=None) -> list[RawCurve]:
    """NT-MDT Nova text export.

    Quirks: no header and no metadata at all; tab-separated with decimal commas; CRLF; columns height [nm],
    DFL approach [nA], DFL retract [nA] (the approach column is stored far-to-near reversed); constant
    padding at the start of the columns. The DFL signal is a photodiode current: the ``[[curves]]``
    table must give ``dfl_sensitivity = "61 nm/nA"`` (deflection per current) and the probe a spring
    constant; the deflection is then stored in metres.
    """
    data = normalize_newlines(_bytes(path, data))
    arr = numeric_table(data, sep="\t", ncols=None, path=path, first_line=1, decimal=",")
    if arr.shape[1] != 3:
        raise FormatError(f"{arr.shape[1]} columns, expected 3 (height, DFL approach, DFL retract)",
                          path=path, line=1)
    sens_text = _option(group, "dfl_sensitivity")  # SI from the manifest, or a string with its unit
    if sens_text is None:
        raise MetadataError(
            "an NT-MDT text file holds its deflection as a photodiode current and no sensitivity",
            path=path, key="curves.dfl_sensitivity",
            hint='add to its [[curves]] table: dfl_sensitivity = "61 nm/nA"',
        )
    sens = (float(sens_text) if isinstance(sens_text, (int, float))
            else parse_quantity(str(sens_text), "m/A", key="curves.dfl_sensitivity", path=path))
    h = arr[:, 0] * 1e-9
    ha, da = _crop_constant_start(h, arr[:, 1] * 1e-9)
    hr, dr = _crop_constant_start(h, arr[:, 2] * 1e-9)
    height = np.concatenate([ha[::-1], hr])
    defl_a = np.concatenate([da[::-1], dr])
    segment = np.concatenate([np.zeros(ha.size, np.int8), np.full(hr.size, 2, np.int8)])
    return [RawCurve(piezo_height=height, deflection=defl_a * sens, segment=segment, raw_unit="m",
                     metadata={"dfl_sensitivity_m_per_A": sens})]


# --------------------------------------------------------------------------------------- Chiaro
def sniff_chiaro(head: bytes, suffix: str) -> bool:
    """``Date<TAB>dd/dd/dddd<TAB>Time`` first line, or the Chiaro ``Device:`` line."""
    return bool(re.match(rb"Date\t\d{1,2}/\d{1,2}/\d{4}\tTime\t", head)) or b"Device:\tChiaro" in head


def _chiaro_date(date: str, time: str, group, path, line: int) -> tuple[datetime | None, str | None]:
    m = re.fullmatch(r"(\d{1,2})/(\d{1,2})/(\d{4})", date.strip())
    if m is None or not re.fullmatch(r"\d{1,2}:\d{2}:\d{2}", time.strip()):
        raise MetadataError(f"date {date!r} {time!r} is not dd/dd/yyyy hh:mm:ss", path=path, line=line,
                            key="Date")
    a, b, year = (int(x) for x in m.groups())
    order = str(_option(group, "date_order", "")).upper()
    if order not in ("", "DMY", "MDY"):
        raise MetadataError(f"date_order {order!r} must be 'DMY' or 'MDY'", key="curves.date_order")
    if not order:
        if a > 12 >= b:
            order = "DMY"
        elif b > 12 >= a:
            order = "MDY"
        elif a == b:
            order = "DMY"
        else:
            return None, (f"the date {date} is ambiguous (DD/MM or MM/DD): the curve has no acquisition "
                          "time; set date_order = \"DMY\" or \"MDY\" in its [[curves]] table")
    day, month = (a, b) if order == "DMY" else (b, a)
    try:
        hh, mm, ss = (int(x) for x in time.split(":"))
        return datetime(year, month, day, hh, mm, ss), None
    except ValueError:
        raise MetadataError(f"date {date} {time} is not a valid date ({order})", path=path, line=line,
                            key="Date") from None


@guard
def _is_chiaro_columns(line: bytes) -> bool:
    return line.startswith(b"Time (s)\t")


def _chiaro_split(raw: bytes) -> tuple[bytes, bytes]:
    """(the header with its line ends normalised, through the column row's line end; the raw rows
    after it). Where no column row is found, the whole text normalised and no rows."""
    at = raw.find(b"Time (s)\t")
    while at > 0 and raw[at - 1] not in (10, 13):
        at = raw.find(b"Time (s)\t", at + 1)
    if at < 0:
        return normalize_newlines(raw), b""
    end = min((i for i in (raw.find(b"\n", at), raw.find(b"\r", at)) if i >= 0), default=len(raw))
    end += 2 if raw.startswith(b"\r\n", end) else 1
    return normalize_newlines(raw[:end]), raw[end:]


def parse_chiaro(path, data: bytes | None = None, group=None, *, session=None) -> list[RawCurve]:
    """Optics11 Chiaro nanoindenter text export.

    Quirks: ISO-8859-1 (µ is 0xB5); mixed CRLF / CR / LF line endings; ``Date<TAB>12/05/2025`` is
    ambiguous between DD/MM and MM/DD: the ``[[curves]]`` option ``date_order = "DMY"|"MDY"`` decides,
    otherwise an ambiguous date is left unset and the curve says so in its metadata (never guessed).
    ``k (N/m)`` in the header; ``Cantilever (nm)`` is the deflection (raw, metres), ``Load (uN)`` =
    k x cantilever; ``Piezo (nm)`` grows toward the sample (``piezo_height = -piezo``). No segment
    column: approach up to the piezo's maximum, retract after it.
    """
    raw = _bytes(path, data)
    head, rows = _chiaro_split(raw)
    lines, off, first = split_header(head, _is_chiaro_columns)
    if off >= len(head):
        raise FormatError("no 'Time (s)<TAB>Load (uN)...' column row", path=path,
                          hint="is this a Chiaro text export?")
    nl = head.find(b"\n", off)
    nl = len(head) if nl < 0 else nl
    names = [x.strip() for x in head[off:nl].decode("latin-1").split("\t")]
    want = {"time": "Time (s)", "piezo": "Piezo (nm)", "cantilever": "Cantilever (nm)", "load": "Load (uN)"}
    idx = {}
    for key, name in want.items():
        if name not in names:
            if key == "load":
                continue
            raise FormatError(f"no {name!r} column", path=path, line=first, key="columns")
        idx[key] = names.index(name)
    try:  # pandas' C parser ends a line at CR, LF or CRLF alike: the rows need no normalising
        arr = numeric_table(head[nl + 1:] + rows, sep="\t", ncols=len(names), path=path, first_line=first + 1)
    except FormatError:  # ... but the error's line number is counted on the normalised text
        norm = normalize_newlines(raw)
        start = norm.find(b"\n", split_header(norm, _is_chiaro_columns)[1]) + 1
        arr = numeric_table(norm[start:], sep="\t", ncols=len(names), path=path, first_line=first + 1)
    header: dict[str, tuple[str, int]] = {}
    acquired, warn = None, None
    for ln, line in enumerate(lines, start=1):
        fields = [x.strip() for x in line.split("\t")]
        if fields[0] == "Date" and len(fields) >= 4 and fields[2] == "Time":
            acquired, warn = _chiaro_date(fields[1], fields[3], group, path, ln)
        elif len(fields) >= 2 and fields[0]:
            header[fields[0]] = (fields[1], ln)
    k = None
    if "k (N/m)" in header:
        k = parse_quantity(header["k (N/m)"][0] + " N/m", "N/m", key="k (N/m)", path=path,
                           line=header["k (N/m)"][1])
    piezo = arr[:, idx["piezo"]] * 1e-9
    if not np.isfinite(piezo).any():
        raise FormatError("the Piezo column holds no numbers", path=path, line=first + 1)
    turn = int(np.nanargmax(piezo))
    segment = np.full(piezo.size, 2, dtype=np.int8)
    segment[: turn + 1] = 0
    meta = {"device": header.get("Device:", ("Chiaro", 0))[0]}
    if "Tip radius (um)" in header:
        meta["tip_radius_um"] = header["Tip radius (um)"][0]
    if warn:
        meta["warning"] = warn
    return [RawCurve(
        piezo_height=-piezo, deflection=arr[:, idx["cantilever"]] * 1e-9, segment=segment, raw_unit="m",
        time=arr[:, idx["time"]], acquired=acquired, spring_constant=k, metadata=meta,
    )]


# ------------------------------------------------------------------------------------------ zip
def sniff_zip(head: bytes, suffix: str) -> bool:
    """A zip archive that is not a JPK file (those are zips too, and are recognised by their members)."""
    return head.startswith(b"PK\x03\x04") and suffix == ".zip" and not looks_like_jpk(head)


_ZIP_MEMBER_READERS = (
    (sniff_workshop, parse_workshop),
    (sniff_chiaro, parse_chiaro),
    (sniff_jpk_text, parse_jpk_text),
    (sniff_bruker_ascii, parse_bruker_ascii),
)


@guard
def parse_zip(path, data: bytes | None = None, group=None, *, session=None) -> list[RawCurve]:
    """A zip of text exports (AFM Workshop mapping: one CSV per point; a zipped Chiaro export).

    Members are read in name order; each is parsed by the reader its content matches. For a map the
    grid indices come from the sorted distinct X and Y positions of the points.
    """
    import io

    path = Path(path)
    data = data if data is not None else path.read_bytes()
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, ValueError) as exc:
        raise FormatError(f"not a readable zip archive ({exc})", path=path) from None
    raws: list[RawCurve] = []
    with zf:
        members = [i for i in zf.infolist() if not i.is_dir() and not i.filename.startswith("__MACOSX")]
        members.sort(key=lambda i: i.filename)
        if not members:
            raise FormatError("the zip archive is empty", path=path)
        check_zip_members(members, path)
        for info in members:
            if info.file_size > _MAX_ZIP_MEMBER:
                raise FormatError(f"member {info.filename} is too large ({info.file_size} bytes)", path=path)
            try:
                blob = zf.read(info)
            except (zipfile.BadZipFile, RuntimeError, OSError, EOFError, NotImplementedError, ValueError,
                    zlib.error) as exc:
                raise FormatError(f"member {info.filename} cannot be extracted ({exc})", path=path) from None
            where = f"{path}!{info.filename}"
            suffix = Path(info.filename).suffix.lower()
            for sniff, parse in _ZIP_MEMBER_READERS:
                if sniff(blob[:8192], suffix):
                    member_raws = parse(where, blob, group, session=session)
                    break
            else:
                raise FormatError(f"member {info.filename} is not a format afmpipe reads", path=path)
            for r in member_raws:
                r.index_in_file = len(raws)
                r.metadata["member"] = info.filename
                raws.append(r)
    grids = [r.grid for r in raws if r.grid is not None]
    if grids and len(grids) == len(raws):
        xs = sorted({g[2] for g in grids})
        ys = sorted({g[3] for g in grids})
        for r in raws:
            _, _, x, y = r.grid
            r.grid = (xs.index(x), ys.index(y), x, y)
    return raws
