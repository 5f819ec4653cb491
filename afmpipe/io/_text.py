"""Shared parsing of text exports: line splitting, header/table separation, numeric blocks."""

from __future__ import annotations

import io
import re

import numpy as np
import pandas as pd

from ..core.errors import FormatError

__all__ = ["normalize_newlines", "as_bytes_array", "count_byte", "has_lone_cr", "numeric_table",
           "read_columns", "float_table", "split_header", "check_line_length", "MAX_LINE_BYTES"]

#: The longest line [bytes] a text export may have: a data row of a few numbers is < 200 bytes, the
#: longest header line of a real export a few kB. A longer line is a file whose line ends are lost
#: (or not text): it is refused at once instead of being parsed as one giant row.
MAX_LINE_BYTES = 1 << 16


def normalize_newlines(data: bytes) -> bytes:
    """Lone CRs -> LF (a Chiaro export mixes CRLF, CR and LF).

    Pure CRLF files are returned as they are (every reader strips the CR of its lines and pandas reads
    CRLF natively), which saves two passes over the file.
    """
    if not has_lone_cr(data):
        return data
    return data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")


def as_bytes_array(data: bytes) -> np.ndarray:
    """The bytes as a read-only uint8 array (no copy): ``np.count_nonzero(a[i:j] == 10)`` counts the
    LFs of a range ~5x faster than ``bytes.count``."""
    return np.frombuffer(data, dtype=np.uint8)


def count_byte(a: np.ndarray, byte: int, start: int = 0, stop: int | None = None) -> int:
    """How many times ``byte`` occurs in ``a[start:stop]`` (:func:`as_bytes_array`)."""
    return int(np.count_nonzero(a[start:stop] == byte))


def has_lone_cr(data: bytes, a: np.ndarray | None = None) -> bool:
    """Whether ``data`` has CRs other than those of CRLF pairs (as many CRs as LFs counts as pure
    CRLF). ``a``: :func:`as_bytes_array` of ``data``, if made already."""
    if b"\r" not in data:
        return False
    a = as_bytes_array(data) if a is None else a
    return count_byte(a, 13) != count_byte(a, 10)


def check_line_length(data: bytes, path, limit: int = MAX_LINE_BYTES, *, cr: bool = False) -> None:
    """Refuse a text whose longest line exceeds ``limit`` bytes (``cr``: a CR ends a line too).

    One ``rfind`` per ``limit`` bytes: from the start of a line, the last line end within the next
    ``limit`` bytes starts the next look (every line skipped over is shorter than ``limit``); a
    look that finds none while more than ``limit`` bytes remain is a line too long.

    Raises
    ------
    FormatError
        Naming the line and its length.
    """
    n = len(data)
    pos = 0
    while n - pos > limit:
        end = data.rfind(b"\n", pos, pos + limit + 1)
        if cr:
            end = max(end, data.rfind(b"\r", pos, pos + limit + 1))
        if end < 0:
            if cr:  # name the line as counted with every CR a line end
                check_line_length(data.replace(b"\r", b"\n"), path, limit)
            line = data.count(b"\n", 0, pos) + 1
            stop = data.find(b"\n", pos)
            length = (n if stop < 0 else stop) - pos
            raise FormatError(f"line {line} is {length} bytes long (a text export's lines are under "
                              f"{limit}): its line ends are lost, or it is not a text file", path=path,
                              line=line, hint="re-export the file (its rows must be one per line)")
        pos = end + 1


def split_header(data: bytes, is_table_start) -> tuple[list[str], int, int]:
    """Header lines (decoded latin-1, stripped of line ends) up to the first line accepted by
    ``is_table_start(line_bytes)``; returns (lines, byte offset of that line, its 1-based number)."""
    pos, n, lines = 0, len(data), []
    while pos < n:
        end = data.find(b"\n", pos)
        end = n if end < 0 else end
        line = data[pos:end]
        if is_table_start(line):
            return lines, pos, len(lines) + 1
        lines.append(line.decode("latin-1").rstrip("\r\n"))
        pos = end + 1
    return lines, n, len(lines) + 1


def read_columns(block: bytes, **options) -> dict:
    """pandas' C parser on a block of bytes -> {column name: array}, without building a DataFrame.

    ``pandas.read_csv`` pays a fixed ~0.4 ms per call beyond its tokenizer (probing the CPUs for a
    parallel read that a buffer never gets, then assembling the DataFrame: index, block manager,
    consolidation), which is most of the time of a small file. With ``iterator=True`` the CPU probe
    is skipped, and the reader's engine returns the parsed columns directly; the parse itself
    (tokenizer, type inference, ``comment``, ``names``, ``index_col=False``, its errors and
    ``ParserWarning``) is the same code. Should a pandas release move the engine or change what it
    returns, the block is parsed again by the public ``read_csv``.

    Raises
    ------
    ValueError, pandas.errors.ParserError, pandas.errors.EmptyDataError, UnicodeDecodeError, ...
        What ``pandas.read_csv`` raises on the same bytes and options.
    """
    with pd.read_csv(io.BytesIO(block), engine="c", iterator=True, **options) as reader:
        read = getattr(getattr(reader, "_engine", None), "read", None)
        if read is not None:
            try:
                got = read()
            except StopIteration:  # nothing after an empty first read
                return {}
            # (index, columns, {name: array}) in pandas 2.x; any other shape, or no engine: a fresh
            # public read (the engine may have consumed the block)
            if isinstance(got, tuple) and len(got) == 3 and isinstance(got[2], dict):
                columns, data = got[1], got[2]
                if all(c in data for c in columns):
                    return {c: data[c] for c in columns}
    frame = pd.read_csv(io.BytesIO(block), engine="c", **options)
    return {c: frame[c].to_numpy() for c in frame.columns}


def float_table(cols: dict, use: list) -> np.ndarray:
    """Columns ``use`` of :func:`read_columns`' output as one float array (rows x cols); ValueError
    or TypeError if one of them is not numeric."""
    arrays = [cols[c] for c in use]
    out = np.empty((len(arrays[0]) if arrays else 0, len(arrays)))
    for j, a in enumerate(arrays):
        if getattr(a, "dtype", np.dtype(object)).kind not in "fiub":
            raise ValueError(f"column {j} is not numeric")
        out[:, j] = a
    return out


def numeric_table(
    block: bytes,
    *,
    sep: str,
    ncols: int | None,
    path,
    first_line: int,
    decimal: str = ".",
    usecols: list[int] | None = None,
    allow_ragged: bool = False,
) -> np.ndarray:
    """A block of numbers -> float array (rows x cols) via pandas' C parser.

    Empty fields become NaN (``allow_ragged``: short rows too). A non-numeric field or a row with a
    wrong number of fields raises a FormatError naming the line.
    """
    if not block.strip():
        raise FormatError("no data rows", path=path, line=first_line, hint="the file is truncated")
    try:
        # no usecols/names/dtype: each costs more than reading the whole row and choosing after
        frame = read_columns(block, sep=sep, header=None, decimal=decimal, skip_blank_lines=True)
    except (ValueError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError, OverflowError,
            IndexError) as exc:
        line, what = _locate(block, sep, ncols, decimal, first_line, usecols)
        raise FormatError(what or f"the numeric block cannot be parsed ({exc})", path=path, line=line,
                          hint="the file is damaged or not in the stated format") from None
    names = list(frame)
    n_have = len(names)
    cols = list(range(n_have)) if usecols is None else list(usecols)
    bad_width = (ncols is not None and n_have != ncols) or (cols and max(cols) >= n_have)
    arr = None
    if not bad_width:
        try:  # only the used columns (an unused one may hold text, e.g. a segment column)
            arr = float_table(frame, [names[c] for c in cols])
            cols = list(range(len(cols)))
        except (ValueError, TypeError):
            arr = None
    if arr is None:
        line, what = _locate(block, sep, ncols, decimal, first_line, usecols)
        if what is None and bad_width:
            what = f"{n_have} columns, expected {ncols if ncols is not None else max(cols) + 1}"
        raise FormatError(what or "a value is not a number", path=path, line=line,
                          hint="the file is damaged or not in the stated format")
    if usecols is not None and cols != list(range(arr.shape[1])):
        arr = arr[:, cols]
    if arr.size == 0:
        raise FormatError("no data rows", path=path, line=first_line, hint="the file is truncated")
    return arr


def _locate(block: bytes, sep: str, ncols, decimal: str, first_line: int, usecols) -> tuple[int, str | None]:
    text = block.decode("latin-1")
    splitter = re.compile(sep) if len(sep) > 1 else None
    for i, line in enumerate(text.split("\n")):
        s = line.strip("\r\n")
        if not s.strip():
            continue
        fields = splitter.split(s.strip()) if splitter else s.split(sep)
        if ncols is not None and len(fields) > ncols:
            return first_line + i, f"{len(fields)} fields, expected {ncols}"
        cols = usecols if usecols is not None else range(len(fields))
        for c in cols:
            if c >= len(fields):
                continue
            v = fields[c].strip()
            if not v:
                continue
            try:
                float(v.replace(decimal, ".") if decimal != "." else v)
            except ValueError:
                return first_line + i, f"field {c + 1} {v[:30]!r} is not a number"
    return first_line, None
