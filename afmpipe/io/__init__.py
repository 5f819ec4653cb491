"""Force-curve readers behind one registry that picks the reader by content as well as suffix.

:func:`read_curves` is the entry point: one file -> the force-curve Dataset of :mod:`afmpipe.curves`
(calibrated, acquisition time in UTC), or a :class:`~afmpipe.core.errors.FormatError` /
:class:`~afmpipe.core.errors.MetadataError` / :class:`~afmpipe.core.errors.DataError` saying what is wrong.

A reader is a :class:`Reader`: a name (what ``format = ...`` in the manifest selects), the suffixes
it usually has, a ``sniff(head, suffix)`` test on the file's first bytes, and ``parse(path, data,
group)`` returning a list of :class:`~afmpipe.io._dataset.RawCurve`. ``parse`` may raise only
:class:`~afmpipe.core.errors.AfmpipeError` subclasses (wrap it in :func:`afmpipe.io._util.guard`).
With ``format = "auto"`` the first reader whose sniff accepts the content wins, in registry order
(specific formats before generic ones); the suffix is consulted only where content cannot decide.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import xarray as xr

from ..core.errors import FormatError, ManifestError
from ._dataset import RawCurve, concat_curves, curves_to_dataset, empty_curves
from .rhlog import read_rh_log, read_rh_logs

__all__ = [
    "Reader",
    "READERS",
    "read_curves",
    "pick_reader",
    "register",
    "RawCurve",
    "curves_to_dataset",
    "concat_curves",
    "empty_curves",
    "read_rh_log",
    "read_rh_logs",
]

HEAD_BYTES = 8192


@dataclass(frozen=True)
class Reader:
    """A force-curve format.

    Attributes
    ----------
    name
        Reader name, as given by ``format = ...`` in the manifest.
    suffixes
        Lower-case file suffixes the format usually has.
    module
        Module holding ``sniff`` and the parse function (imported on first use).
    parse_name
        Name of the parse function in ``module``:
        ``(path, data: bytes | None, group, *, session) -> list[RawCurve]``.
    sniff_name
        Name of the content test in ``module``: ``(head: bytes, suffix: str) -> bool``.
    needs_bytes
        Whether ``parse`` wants the file's bytes (text readers) or opens the path itself.
    """

    name: str
    suffixes: tuple[str, ...]
    module: str
    parse_name: str
    sniff_name: str = "sniff"
    needs_bytes: bool = True

    def _mod(self):
        return _module(self.module)

    def sniff(self, head: bytes, suffix: str) -> bool:
        """True if the content looks like this format."""
        try:
            return bool(getattr(self._mod(), self.sniff_name)(head, suffix))
        except Exception:  # noqa: BLE001 - a sniffer never decides by crashing
            return False

    @property
    def parse(self) -> Callable[..., list[RawCurve]]:
        """The parse function."""
        return getattr(self._mod(), self.parse_name)


@functools.cache
def _module(name: str):
    """A reader module, imported on first use (``import_module`` costs a few us on every call, and
    ``auto`` asks several readers' sniffers about every file)."""
    return importlib.import_module(name, __name__)


#: name -> Reader, in the order ``auto`` tries them.
READERS: dict[str, Reader] = {}


def register(reader: Reader) -> Reader:
    """Add a reader to the registry (later registrations of a name replace earlier ones)."""
    READERS[reader.name] = reader
    return reader


register(Reader("afmtext", (".txt", ".afm", ".dat"), ".afmtext", "parse_afmtext"))
register(Reader("jpk-text", (".txt",), ".vendor_text", "parse_jpk_text", "sniff_jpk_text"))
register(Reader("bruker-ascii", (".txt",), ".vendor_text", "parse_bruker_ascii", "sniff_bruker_ascii"))
register(Reader("afm-workshop", (".csv",), ".vendor_text", "parse_workshop", "sniff_workshop"))
register(Reader("chiaro", (".txt",), ".vendor_text", "parse_chiaro", "sniff_chiaro"))
register(Reader("ntmdt", (".txt",), ".vendor_text", "parse_ntmdt", "sniff_ntmdt"))
register(Reader("zip", (".zip",), ".vendor_text", "parse_zip", "sniff_zip"))
register(Reader("columns", (".csv", ".txt", ".dat"), ".columns", "parse_columns"))
register(Reader("jpk", (".jpk-force", ".jpk-force-map", ".jpk-qi-data", ".jpk-qi-series"),
                ".afmformats_adapter", "parse_afmformats", "sniff_jpk", needs_bytes=False))
register(Reader("ibw", (".ibw",), ".afmformats_adapter", "parse_afmformats", "sniff_ibw", needs_bytes=False))
register(Reader("afmformats-hdf5", (".h5", ".hdf5"), ".afmformats_adapter", "parse_afmformats", "sniff_hdf5",
                needs_bytes=False))
register(Reader("afmformats-tab", (".tab",), ".afmformats_adapter", "parse_afmformats", "sniff_tab",
                needs_bytes=False))


def _suffix(path: Path) -> str:
    name = path.name.lower()
    for multi in (".jpk-force-map", ".jpk-qi-data", ".jpk-qi-series", ".jpk-force"):
        if name.endswith(multi):
            return multi
    return path.suffix.lower()


def pick_reader(path: str | os.PathLike[str], head: bytes, group=None) -> Reader:
    """The reader for a file: the manifest's ``format``, else by content, else by suffix.

    Raises
    ------
    ManifestError
        If the manifest names an unknown format.
    FormatError
        If no reader recognises the file.
    """
    path = Path(path)
    fmt = getattr(group, "format", "auto") or "auto"
    if fmt != "auto":
        if fmt not in READERS:
            raise ManifestError(
                f"unknown curve format {fmt!r}",
                key="curves.format",
                hint=f"use 'auto' or one of: {', '.join(READERS)}",
            )
        return READERS[fmt]
    if getattr(group, "columns", None) and "columns" in READERS:
        return READERS["columns"]
    suffix = _suffix(path)
    for reader in READERS.values():
        if reader.sniff(head, suffix):
            return reader
    raise FormatError(
        "not a force-curve format afmpipe recognises",
        path=path,
        hint="set format = \"...\" (and columns = {...} for the generic reader) in session.toml; "
        f"formats: {', '.join(READERS)}",
    )


#: Files at least this large [bytes] are hashed on a second thread while they are parsed (pandas'
#: tokenizer and hashlib both release the GIL): on an idle 2-core machine a 200 k-point text file
#: (5 MB, ~9 ms of sha256) read in 35-51 ms instead of 42-56 ms. Smaller files are hashed inline:
#: handing the work to a thread costs more than the hash of a few hundred kB.
HASH_THREAD_BYTES = 1 << 20


@functools.cache
def _hasher():
    """The one hashing thread's executor, made on first use."""
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(1, thread_name_prefix="afmpipe-sha256")


def _parse_and_hash(reader: Reader, path: Path, data: bytes, group, session):
    """(parsed curves, sha256 of ``data``): the bytes read once, for both; a large file's hash is
    computed on a second thread while it is parsed (:data:`HASH_THREAD_BYTES`; one core: inline)."""
    if len(data) < HASH_THREAD_BYTES or (os.cpu_count() or 1) < 2:
        return reader.parse(path, data, group, session=session), hashlib.sha256(data).hexdigest()
    sha = _hasher().submit(lambda: hashlib.sha256(data).hexdigest())
    return reader.parse(path, data, group, session=session), sha.result()


def read_curves(
    path: str | os.PathLike[str],
    group=None,
    session=None,
    *,
    relpath: str | None = None,
) -> xr.Dataset:
    """Read one force-curve file into the force-curve Dataset.

    Parameters
    ----------
    path
        The file (opened read-only).
    group
        Its manifest :class:`~afmpipe.manifest.FileGroup` (format, time zone, clock offset, column map,
        options), or None for ``auto`` / UTC / no offset.
    session
        The :class:`~afmpipe.manifest.Session` whose probe calibration overrides or fills the file's,
        or None.
    relpath
        Name stored in the ``file`` variable (path relative to the session folder); ``path`` by default.

    Returns
    -------
    xarray.Dataset
        Dims ``curve`` x ``sample``, see :mod:`afmpipe.curves`.

    Raises
    ------
    FormatError, MetadataError, DataError
        One line each, naming the file, the line or field, and what to do.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(HEAD_BYTES)
            reader = pick_reader(path, head, group)
            data = head + fh.read() if reader.needs_bytes else None
    except OSError as exc:
        raise FormatError(f"cannot read the file ({exc.strerror})", path=path) from None
    if data is not None:
        raws, sha = _parse_and_hash(reader, path, data, group, session)
    else:
        from ..core.store import sha256_file

        sha = sha256_file(path)
        raws = reader.parse(path, data, group, session=session)
    return curves_to_dataset(
        raws, path=path, fmt=reader.name, group=group, session=session, sha256=sha, relpath=relpath
    )
