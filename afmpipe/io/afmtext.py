"""afmpipe's own force-curve text format: reader and writer (the format is documented in the README).

.. code-block:: text

    # afmpipe-force-curve: 1
    # acquired: 2026-03-01T10:15:30.250        (ISO 8601, instrument clock; "+08:00" allowed)
    # spring_constant: 40 N/m                   (optional)
    # deflection_sensitivity: 50 nm/V           (optional; needed when deflection is in V)
    # instrument: CSPM5500                      (optional, free text)
    # columns: time piezo_height deflection segment
    # units: s nm V 1
    0.0000 1500.00 0.00123 approach
    ...

UTF-8, one curve per file, whitespace-separated columns. ``piezo_height`` (larger = farther from the
sample) and ``deflection`` and ``segment`` are required, ``time`` is optional. The deflection's unit
says which calibration applies: volts (x sensitivity x spring constant), a length (x spring constant)
or a force (as is). ``segment`` is ``approach``/``dwell``/``retract`` (or 0/1/2). Unknown header
keys are kept as metadata. A CSPM5500 ASCII export is mapped to this format.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from collections.abc import Mapping, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..core.errors import FormatError, MetadataError
from ..curves import SEGMENTS
from ._dataset import RawCurve
from ._text import check_line_length, read_columns
from ._util import decode_text, guard, parse_quantity, unit_factor

__all__ = ["write_afmtext", "parse_afmtext", "sniff", "MAGIC", "FORMAT"]

FORMAT = "afmtext"
MAGIC = "# afmpipe-force-curve:"
SUPPORTED_VERSIONS = ("1",)

#: segment words accepted by the reader (and 0/1/2)
SEGMENT_WORDS = {
    "approach": 0, "extend": 0, "0": 0,
    "dwell": 1, "pause": 1, "1": 1,
    "retract": 2, "2": 2,
}
_REQUIRED = ("piezo_height", "deflection", "segment")


def sniff(head: bytes, suffix: str) -> bool:
    """True if ``head`` (the first bytes of a file) starts like this format."""
    return head.lstrip(b"\xef\xbb\xbf").startswith(MAGIC.encode())


# ----------------------------------------------------------------------------------------- writing
def _segment_words(seg: np.ndarray) -> np.ndarray:
    """Segment codes (0/1/2) or words -> the words written, checked."""
    if seg.dtype.kind in "iu":
        names = {v: k for k, v in SEGMENTS.items()}
        try:
            return np.array([names[int(c)] for c in seg], dtype=object)
        except KeyError as exc:
            raise ValueError(f"unknown segment code {exc}") from None
    seg_words = np.asarray(seg, dtype=object)
    bad = set(seg_words) - set(SEGMENTS)
    if bad:
        raise ValueError(f"unknown segment labels {sorted(bad)}")
    return seg_words


def _header_lines(acquired, spring_constant, deflection_sensitivity, metadata) -> list[str]:
    """The ``#`` lines before ``# columns:``: magic, acquisition time, calibration, metadata."""
    header = [f"{MAGIC} 1"]
    if acquired is not None:
        header.append(f"# acquired: {acquired.isoformat(timespec='microseconds')}")
    if spring_constant is not None:
        k = spring_constant if isinstance(spring_constant, str) else f"{float(spring_constant)!r} N/m"
        header.append(f"# spring_constant: {k}")
    if deflection_sensitivity is not None:
        s = (
            deflection_sensitivity
            if isinstance(deflection_sensitivity, str)
            else f"{float(deflection_sensitivity) * 1e9!r} nm/V"
        )
        header.append(f"# deflection_sensitivity: {s}")
    for key, value in (metadata or {}).items():
        key = str(key)
        if not re.fullmatch(r"[A-Za-z_][\w.\-]*", key) or key in ("columns", "units", "acquired"):
            raise ValueError(f"metadata key {key!r} is not a plain word or is reserved")
        text = " ".join(str(value).split())
        header.append(f"# {key}: {text}")
    return header


def _unit_factors(height_unit: str, deflection_unit: str) -> tuple[float, float]:
    """SI factors of the display units, checked: a length for heights, V / length / force for the
    deflection."""
    h_kind, h_fac = unit_factor(height_unit)
    d_kind, d_fac = unit_factor(deflection_unit)
    if h_kind != "m":
        raise ValueError(f"height_unit {height_unit!r} is not a length")
    if d_kind not in ("V", "m", "N"):
        raise ValueError(f"deflection_unit {deflection_unit!r} is not a voltage, length or force")
    return h_fac, d_fac


def _display_columns(height, deflection, seg_words, time, height_unit: str, deflection_unit: str):
    """The columns (height and deflection already in their display units) and their units.
    Returns ({name: values}, [unit])."""
    cols: dict[str, Any] = {}
    units = []
    if time is not None:
        t = np.asarray(time, dtype=float)
        if t.shape != height.shape:
            raise ValueError("time must have the length of piezo_height")
        cols["time"] = t
        units.append("s")
    cols["piezo_height"] = height
    units.append(height_unit)
    cols["deflection"] = deflection
    units.append(deflection_unit)
    cols["segment"] = seg_words
    units.append("1")
    return cols, units


def write_afmtext(
    path: str | os.PathLike[str],
    *,
    piezo_height: Sequence[float] | np.ndarray,
    deflection: Sequence[float] | np.ndarray,
    segment: Sequence[str] | Sequence[int] | np.ndarray,
    time: Sequence[float] | np.ndarray | None = None,
    acquired: datetime | None = None,
    spring_constant: float | str | None = None,
    deflection_sensitivity: float | str | None = None,
    deflection_unit: str = "V",
    height_unit: str = "nm",
    metadata: Mapping[str, Any] | None = None,
    digits: int = 10,
) -> Path:
    """Write one force curve in afmpipe's text format.

    All array values are given in SI (the unit's SI base of its kind) and written in the
    display units chosen here.

    Parameters
    ----------
    path
        File to write (overwritten).
    piezo_height
        Piezo height [m], larger = farther from the sample; written in ``height_unit``.
    deflection
        Deflection in the SI unit of ``deflection_unit``'s kind: volts for ``"V"``/``"mV"``,
        metres for ``"nm"``/``"m"``..., newtons for ``"nN"``/``"N"``...; written in ``deflection_unit``.
        The kind decides the calibration the reader applies (V: x sensitivity x k, m: x k, N: none).
    segment
        Per sample: ``"approach"``, ``"dwell"``, ``"retract"`` or the codes 0, 1, 2.
    time
        Time since the curve's start [s], optional (written in s).
    acquired
        Acquisition time on the instrument clock: naive = the instrument's local time (the manifest's
        ``timezone`` applies when read), tz-aware = written with its UTC offset. Optional.
    spring_constant
        [N/m] as a float, or a string with a unit (``"40 N/m"``). Optional.
    deflection_sensitivity
        [m/V] as a float (written in nm/V), or a string with a unit (``"50 nm/V"``). Optional.
    deflection_unit, height_unit
        Units the columns are written in.
    metadata
        Extra header keys (``instrument``, truth values of a generator...): written as
        ``# key: value``; keys must be single words, values one line.
    digits
        Significant digits of the numbers.

    Returns
    -------
    Path
        The written file.
    """
    h = np.asarray(piezo_height, dtype=float)
    d = np.asarray(deflection, dtype=float)
    seg = np.asarray(segment)
    n = h.shape[0]
    if h.ndim != 1 or d.shape != (n,) or seg.shape != (n,):
        raise ValueError("piezo_height, deflection and segment must be 1-d arrays of one length")
    seg_words = _segment_words(seg)
    h_fac, d_fac = _unit_factors(height_unit, deflection_unit)
    header = _header_lines(acquired, spring_constant, deflection_sensitivity, metadata)
    cols, units = _display_columns(h / h_fac, d / d_fac, seg_words, time, height_unit, deflection_unit)
    header.append("# columns: " + " ".join(cols))
    header.append("# units: " + " ".join(units))

    frame = pd.DataFrame(cols)
    body = frame.to_csv(sep=" ", header=False, index=False, float_format=f"%.{int(digits)}g",
                        lineterminator="\n")
    path = Path(path)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(header) + "\n")
        fh.write(body)
    return path


# ----------------------------------------------------------------------------------------- reading
def _split_header(text: str, path) -> tuple[dict[str, tuple[str, int]], int, int]:
    """Header dict key -> (value, line number), the offset of the numeric block, its first line."""
    header: dict[str, tuple[str, int]] = {}
    pos, lineno, n = 0, 0, len(text)
    while pos < n:
        end = text.find("\n", pos)
        end = n if end < 0 else end
        line = text[pos:end].strip()
        if line and not line.startswith("#"):
            break
        lineno += 1
        pos = end + 1
        if not line:
            continue
        body = line[1:].strip()
        if ":" not in body:
            continue  # a plain comment
        key, value = body.split(":", 1)
        key = key.strip()
        if not key:
            continue
        if key in header:
            raise FormatError(f"header key {key!r} appears twice", path=path, line=lineno, key=key)
        header[key] = (value.strip(), lineno)
    return header, min(pos, n), lineno + 1


def _header_end(data: bytes) -> int:
    """Byte offset of the first line that is neither blank nor a ``#`` comment."""
    pos, n = 0, len(data)
    while pos < n:
        end = data.find(b"\n", pos)
        end = n if end < 0 else end
        line = data[pos:end].strip()
        if line and not line.startswith(b"#"):
            return pos
        pos = end + 1
    return n


def _bad_row(block: bytes, names: list[str], numeric: list[str], first_line: int) -> tuple[int, str]:
    """Locate the first row whose numeric fields do not parse (slow path, errors only)."""
    for i, line in enumerate(block.decode("utf-8", "replace").splitlines()):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        fields = s.split()
        if len(fields) != len(names):
            return first_line + i, f"{len(fields)} fields, expected {len(names)} ({' '.join(names)})"
        for name, value in zip(names, fields, strict=True):
            if name in numeric:
                try:
                    float(value)
                except ValueError:
                    return first_line + i, f"{name} value {value[:30]!r} is not a number"
    return first_line, "the numeric block cannot be parsed"


#: A numeric block below this many bytes (~10 k rows) has its segment column read as strings and
#: factorised: pandas' categorical parsing costs a fixed ~0.5 ms that only pays off on large blocks.
_CATEGORY_BYTES = 400_000


def _parse_frame(block: bytes, names: list[str], sep: str) -> dict:
    """pandas' C parser on the block (:func:`~afmpipe.io._text.read_columns`: {name: array});
    ParserWarning as an error (index_col=False): a row with one field too many is an error, never
    read shifted by one field nor cut."""
    seg_dtype = {"segment": "category"} if len(block) >= _CATEGORY_BYTES else {"segment": object}
    with warnings.catch_warnings():
        warnings.simplefilter("error", pd.errors.ParserWarning)
        return read_columns(block, sep=sep, header=None, names=names, comment="#", skip_blank_lines=True,
                            dtype=seg_dtype, index_col=False)


_PARSE_ERRORS = (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError, pd.errors.ParserWarning,
                 OverflowError)


def _numeric(frame: dict, numeric: list[str]) -> bool:
    return all(_kind(frame[c]) in "fiu" for c in numeric)


def _kind(values) -> str:
    """The dtype kind of a parsed column ("O" for pandas' string and categorical arrays)."""
    dtype = getattr(values, "dtype", None)
    return dtype.kind if isinstance(dtype, np.dtype) else "O"


def _frame(block: bytes, names: list[str], numeric: list[str], path, first_line: int) -> dict:
    """The block as a frame: first with a single space as the separator (what the writer writes;
    the C parser's fast path), and where that does not fit (tabs, runs of spaces, a bad row) with
    any whitespace, whose failure is then located by line."""
    try:
        frame = _parse_frame(block, names, " ")
        if _numeric(frame, numeric):
            return frame
    except UnicodeDecodeError:
        pass  # reported by the general pass below
    except _PARSE_ERRORS:
        pass
    try:
        return _parse_frame(block, names, r"\s+")
    except UnicodeDecodeError as exc:
        line = first_line + block.count(b"\n", 0, exc.start)
        raise FormatError("not UTF-8 text", path=path, line=line, hint="re-export the file as text") from None
    except _PARSE_ERRORS:
        line, what = _bad_row(block, names, numeric, first_line)
        raise FormatError(what, path=path, line=line,
                          hint="every data row needs one value per name in '# columns:'") from None


def _read_block(block: bytes, names: list[str], path, first_line: int) -> dict[str, np.ndarray]:
    """The numeric block -> one float array per column and segment codes (pandas' C parser).

    Numeric dtypes are inferred (cheaper than imposing them), segments parsed as categories (large
    blocks) or strings factorised (small ones); a column that is not numeric, a short row or a long
    row is then located by line (slow path, errors only).
    """
    numeric = [c for c in names if c != "segment"]
    frame = _frame(block, names, numeric, path, first_line)
    if len(frame.get("segment", ())) == 0:
        raise FormatError("no data rows after the header", path=path, line=first_line,
                          hint="the file is truncated; re-export it")
    out: dict[str, np.ndarray] = {}
    for c in numeric:
        col = frame[c]
        if _kind(col) not in "fiu":
            line, what = _bad_row(block, names, numeric, first_line)
            raise FormatError(what, path=path, line=line)
        out[c] = np.asarray(col, dtype=np.float64)
    col = frame["segment"]
    if isinstance(col, pd.Categorical):  # the parser built the categories itself
        codes, words = np.asarray(col.codes), col.categories
    else:
        codes, words = pd.factorize(np.asarray(col, dtype=object), use_na_sentinel=True)
    if (codes < 0).any():  # a short row: pandas filled the segment with NaN
        line, what = _bad_row(block, names, numeric, first_line)
        raise FormatError(what, path=path, line=line)
    lookup = np.empty(len(words), dtype=np.int8)
    for i, word in enumerate(words):
        code = SEGMENT_WORDS.get(str(word).lower())
        if code is None:
            row = int(np.flatnonzero(codes == i)[0])
            raise FormatError(f"unknown segment {str(word)[:30]!r} in data row {row + 1}", path=path,
                              key="segment", hint="segments are approach, dwell or retract")
        lookup[i] = code
    out["segment"] = lookup[codes]
    return out


def _check_version(header: dict[str, tuple[str, int]], path) -> None:
    """The magic line and a version this reader knows (popped from ``header``)."""
    if "afmpipe-force-curve" not in header:
        raise FormatError("not an afmpipe force-curve file (no '# afmpipe-force-curve: 1' line)",
                          path=path, line=1)
    version, vline = header.pop("afmpipe-force-curve")
    if version not in SUPPORTED_VERSIONS:
        raise FormatError(f"unsupported format version {version!r}", path=path, line=vline,
                          key="afmpipe-force-curve", hint="this afmpipe reads version 1")


def _column_kinds(header: dict[str, tuple[str, int]], path) -> tuple[list[str], dict[str, tuple[str, float]]]:
    """``# columns:`` and ``# units:`` (popped from ``header``), checked: the names and each
    column's (SI kind, factor)."""
    for key in ("columns", "units"):
        if key not in header:
            raise FormatError(f"the header has no '# {key}:' line", path=path, key=key,
                              hint="see the README for the format")
    names, cline = header.pop("columns")
    names = names.split()
    units, uline = header.pop("units")
    units = units.split()
    if len(units) != len(names):
        raise FormatError(f"{len(units)} units for {len(names)} columns", path=path, line=uline, key="units")
    if len(set(names)) != len(names):
        raise FormatError("a column name appears twice", path=path, line=cline, key="columns")
    for req in _REQUIRED:
        if req not in names:
            raise FormatError(f"no {req!r} column", path=path, line=cline, key="columns",
                              hint="columns: [time] piezo_height deflection segment")
    kinds = {}
    for name, unit in zip(names, units, strict=True):
        try:
            kinds[name] = unit_factor(unit)
        except FormatError as exc:
            raise FormatError(f"column {name}: {exc.message}", path=path, line=uline, key="units") from None
    if kinds["piezo_height"][0] != "m":
        raise FormatError(f"piezo_height unit {units[names.index('piezo_height')]!r} is not a length",
                          path=path, line=uline, key="units")
    if kinds["deflection"][0] not in ("V", "m", "N"):
        unit = units[names.index("deflection")]
        raise FormatError(f"deflection unit {unit!r} is not V, a length or a force",
                          path=path, line=uline, key="units")
    if "time" in kinds and kinds["time"][0] != "s":
        raise FormatError("time unit is not a time", path=path, line=uline, key="units")
    return names, kinds


def _header_values(header: dict[str, tuple[str, int]], path):
    """The remaining header keys: spring constant [N/m], sensitivity [m/V], acquisition time, and
    everything else as metadata. Returns (k, s, acquired, metadata)."""
    k = s = None
    acquired = None
    metadata: dict[str, Any] = {}
    for key, (value, line) in header.items():
        if key == "spring_constant":
            k = parse_quantity(value, "N/m", key=key, path=path, line=line)
        elif key == "deflection_sensitivity":
            s = parse_quantity(value, "m/V", key=key, path=path, line=line)
        elif key == "acquired":
            try:
                acquired = datetime.fromisoformat(value)
            except ValueError:
                raise MetadataError(f"{value[:40]!r} is not an ISO 8601 time", path=path, line=line,
                                    key="acquired", hint="e.g. 2026-03-01T10:15:30.250") from None
        else:
            metadata[key] = value
    for name, v in (("spring_constant", k), ("deflection_sensitivity", s)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise FormatError(f"{name} must be positive", path=path, line=header[name][1], key=name)
    return k, s, acquired, metadata


@guard
def parse_afmtext(
    path: str | os.PathLike[str], data: bytes | None = None, group=None, *, session=None
) -> list[RawCurve]:
    """Parse one afmpipe text file into a :class:`~afmpipe.io._dataset.RawCurve`.

    Parameters
    ----------
    path
        The file (read only when ``data`` is None; also used in error messages).
    data
        The file's bytes, if already read.
    group, session
        Unused (the format is self-describing).

    Raises
    ------
    FormatError
        With the line and header field where the file departs from the format.
    MetadataError
        If the acquisition time is malformed.
    """
    if data is None:
        with open(path, "rb") as fh:
            data = fh.read()
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    check_line_length(data, path)
    # only the header is decoded here; the numeric block goes to pandas as bytes
    hdr_end = _header_end(data)
    text = decode_text(data[:hdr_end], path)
    if b"\x00" in data:
        decode_text(data, path)  # raises, naming the line
    header, offset, first_line = _split_header(text, path)
    _check_version(header, path)
    names, kinds = _column_kinds(header, path)
    columns = _read_block(data[hdr_end:], names, path, first_line)
    k, s, acquired, metadata = _header_values(header, path)
    time = None
    if "time" in names:
        time = columns["time"] * kinds["time"][1]
    raw = RawCurve(
        piezo_height=columns["piezo_height"] * kinds["piezo_height"][1],
        deflection=columns["deflection"] * kinds["deflection"][1],
        segment=columns["segment"],
        raw_unit=kinds["deflection"][0],
        time=time,
        acquired=acquired,
        spring_constant=k,
        sensitivity=s,
        metadata=metadata,
    )
    return [raw]
