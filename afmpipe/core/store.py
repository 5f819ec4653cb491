"""The study store: one netCDF4 file, read as an :class:`xarray.DataTree`.

A study holds many sessions side by side. Groups (written by the steps that own them;
:func:`session_groups` is the one table of a session's paths)::

    /quasi_static/sessions                 the study's index: one row per session (SESSIONS_GROUP)
    /quasi_static/study                    the Kelvin test across sessions (afmpipe study)
    /quasi_static/<session>/force_curves   raw curves (compressed)
    /quasi_static/<session>/curves         one row per curve: f_crit, rh, plateau, quality...
    /quasi_static/<session>/rh_log         the cleaned RH/T log
    /quasi_static/<session>/rh_law         the fitted humidity law
    /quasi_static/<session>/rejected       files that could not be read, and why
    /quasi_static/<session>/warnings       what was unusual in the run (used as given), and where
    /impact/<name>                         one impact sweep each (:func:`impact_group`)

:data:`GROUPS` names the parts of one session by their session-less paths (``/quasi_static/curves``),
the layout stores had before sessions (schema 2). :func:`read_group` and :func:`read_groups` take such
a path as "that part of the only session" (:func:`resolve_group`), so code written for one session
keeps working on a store that holds one; with several sessions a session must be named. A store of
the old layout is read as one session (named from its curves' ``session`` attribute), with one
warning; it is migrated to the new layout only by a write (:func:`migration_moves`).

Guarantees
----------
* The store marks itself: its root carries ``afmpipe_store = "afmpipe study store"``
  (:data:`STORE_MARK_ATTR`, :data:`STORE_MARK`) and ``afmpipe_schema_version``
  (:data:`SCHEMA_ATTR`, :data:`SCHEMA_VERSION`). A write into an existing file without the mark
  (another program's netCDF file, a text file...) is refused with nothing changed, unless
  ``overwrite`` is asked for: the file is then first kept as a backup (:func:`backup_path`) and a
  new store is written. A store of a newer schema is refused too (a newer afmpipe wrote it). A store
  written before the mark existed (schema 1: title "afmpipe study store", no mark) is taken as
  afmpipe's and marked by its next write.
* The root's own variables and attributes are kept by every write (only the mark is updated).
* Writing one group leaves every other group's stored content (values, dtypes, attributes,
  encoding) exactly as it was: other groups are carried over undecoded.
* Writes are atomic: the new file is written to a temporary file in the same folder, fsynced,
  then renamed over the old one; a killed writer leaves the previous store as it was.
* A group too large for memory (a sweep of 10^6 impacts) is streamed: :func:`stream_group` writes its
  variables block by block into the temporary file (netCDF4 directly, as xarray would define them),
  then renames it the same way; the group then reads as if written whole.
* One writer at a time: an exclusive lock on ``<store>.lock`` (:mod:`~afmpipe.core.lock`); a second
  writer gets :class:`~afmpipe.core.errors.StoreLockedError` naming the process that holds it.
* Provenance: every written group carries the software version, the git commit when available,
  the parameters and the inputs' sha256 (as JSON strings), and the UTC time of writing;
  :func:`read_provenance` gives them back parsed.

Importing this module is cheap (numpy and xarray are imported by the functions that use them), so
that the command lines can take :data:`DEFAULT_STORE` and :data:`GROUPS` from here at start-up.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import subprocess
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from . import store_zarr
from .cf import conform_store
from .errors import StoreError, StoreLockedError
from .lock import store_lock

if TYPE_CHECKING:
    import xarray as xr

__all__ = [
    "DEFAULT_STORE",
    "STORE_MARK",
    "STORE_MARK_ATTR",
    "SCHEMA_ATTR",
    "SCHEMA_VERSION",
    "StoreStatus",
    "store_status",
    "check_writable",
    "backup_path",
    "GROUPS",
    "QUASI_STATIC",
    "SESSION_PARTS",
    "SESSIONS_GROUP",
    "STUDY_GROUP",
    "check_session_name",
    "session_group",
    "session_groups",
    "group_paths",
    "group_attrs",
    "stored_sessions",
    "legacy_session",
    "resolve_session",
    "resolve_group",
    "migration_moves",
    "IMPACT_ROOT",
    "PROVENANCE_KEYS",
    "impact_group",
    "open_store",
    "read_group",
    "read_groups",
    "write_group",
    "write_groups",
    "stream_group",
    "small_chunk_cache",
    "GroupStream",
    "flat_regions",
    "STREAM_CHUNK_CACHE",
    "list_groups",
    "store_lock",
    "provenance",
    "parse_provenance",
    "read_provenance",
    "sha256_file",
    "software_version",
]

#: The store every command reads and writes unless told otherwise (relative to the current folder).
DEFAULT_STORE = Path("processed") / "store.nc"

#: The quasi-static groups: short name -> group path. Every step names its groups through this table.
GROUPS: Mapping[str, str] = MappingProxyType(
    {
        "force_curves": "/quasi_static/force_curves",
        "curves": "/quasi_static/curves",
        "rh_log": "/quasi_static/rh_log",
        "rh_law": "/quasi_static/rh_law",
        "rejected": "/quasi_static/rejected",
        "warnings": "/quasi_static/warnings",
    }
)

#: The parent of every quasi-static group.
QUASI_STATIC = "/quasi_static"
#: The groups of one session, in the order they are listed.
SESSION_PARTS = tuple(GROUPS)
#: The study's index of sessions (dim ``session``) and the Kelvin test across them.
SESSIONS_GROUP = f"{QUASI_STATIC}/sessions"
STUDY_GROUP = f"{QUASI_STATIC}/study"
#: Names a session cannot take: they are groups of the study itself (or of the old layout).
_RESERVED_NAMES = frozenset({*SESSION_PARTS, "sessions", "study"})
_NAME_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.-")
_NAME_MAX = 64

#: The root attribute that marks a file as an afmpipe store, and its value.
STORE_MARK_ATTR = "afmpipe_store"
STORE_MARK = "afmpipe study store"
#: The root attribute holding the store's schema version, and the version this afmpipe writes.
#: 1: unmarked stores with padded force curves (curve x longest curve); 2: the mark, and force curves
#: as a contiguous ragged array (:mod:`afmpipe.curves`).
SCHEMA_ATTR = "afmpipe_schema_version"
SCHEMA_VERSION = 2
#: The title every afmpipe store has had (how an unmarked schema-1 store is recognised).
_TITLE = "afmpipe study store"

#: The parent of the impact sweeps' groups.
IMPACT_ROOT = "/impact"

#: The provenance attributes :func:`read_provenance` returns for each group.
PROVENANCE_KEYS = ("software_version", "git_commit", "written_utc", "parameters", "inputs_sha256")


def impact_group(name: str) -> str:
    """The group path of the impact sweep called ``name``.

    >>> impact_group("paper")
    '/impact/paper'

    Raises
    ------
    StoreError
        For an empty name.
    """
    clean = str(name).strip().strip("/")
    if not clean:
        raise StoreError("an impact sweep needs a name", key="--name", hint="e.g. --name paper")
    return f"{IMPACT_ROOT}/{clean}"


def check_session_name(name: str) -> str:
    """A session name checked as a store group name: 1-64 letters, digits, ``_``, ``.``, ``-``, starting
    with a letter or digit, and not the name of a group of the study itself (:data:`SESSION_PARTS`,
    ``sessions``, ``study``). The check is linear in the name's length.

    >>> check_session_name("sio2-glass_2024.03")
    'sio2-glass_2024.03'

    Raises
    ------
    StoreError
        Naming the manifest key ``[session] name`` and what is wrong.
    """
    text = str(name)
    why = ""
    if not text:
        why = "it is empty"
    elif len(text) > _NAME_MAX:
        why = f"it is longer than {_NAME_MAX} characters"
    elif not set(text) <= _NAME_CHARS:
        why = "only letters, digits, '_', '.' and '-' can name a store group"
    elif text[0] in "._-":
        why = "it must start with a letter or a digit"
    elif text in _RESERVED_NAMES:
        why = "it is the name of one of the study's own groups"
    if why:
        shown = text if len(text) <= _NAME_MAX else text[:_NAME_MAX] + "..."
        raise StoreError(f"the session name {shown!r} cannot name a store group: {why}",
                         key="[session] name", hint='set [session] name in session.toml, e.g. '
                                                    'name = "sio2-glass-2024-03-01"')
    return text


def session_groups(session: str) -> dict[str, str]:
    """The group paths of one session's parts: short name -> ``/quasi_static/<session>/<part>``.

    >>> session_groups("demo")["curves"]
    '/quasi_static/demo/curves'
    """
    name = check_session_name(session)
    return {part: f"{QUASI_STATIC}/{name}/{part}" for part in SESSION_PARTS}


def session_group(session: str, part: str) -> str:
    """The group path of one part (:data:`SESSION_PARTS`) of a session."""
    if part not in SESSION_PARTS:
        raise StoreError(f"no session group {part!r}", hint=f"one of {', '.join(SESSION_PARTS)}")
    return session_groups(session)[part]


def group_paths(path: str | os.PathLike[str]) -> list[str]:
    """Paths of the groups of the store that hold variables; only the metadata is read.

    Raises
    ------
    StoreError
        If there is no store at ``path`` or it cannot be read.
    """
    import netCDF4

    path = _existing(path)
    if store_zarr.is_zarr_path(path):
        return store_zarr.group_paths(path)
    out: list[str] = []

    def walk(group: Any, prefix: str) -> None:
        for name, child in group.groups.items():
            here = f"{prefix}/{name}"
            if child.variables:
                out.append(here)
            walk(child, here)

    try:
        with netCDF4.Dataset(path, "r") as nc:
            walk(nc, "")
    except (OSError, RuntimeError, ValueError) as exc:
        raise StoreError(f"cannot read the store ({exc})", path=path) from None
    return sorted(out)


def group_attrs(path: str | os.PathLike[str], group: str) -> dict[str, Any]:
    """The attributes of one group (only the metadata is read); empty for an absent group."""
    import netCDF4

    path = _existing(path)
    if store_zarr.is_zarr_path(path):
        return store_zarr.group_attrs(path, _normalize_group(group))
    try:
        with netCDF4.Dataset(path, "r") as nc:
            node = nc[_normalize_group(group)]
            return {k: node.getncattr(k) for k in node.ncattrs()}
    except (IndexError, KeyError):
        return {}
    except (OSError, RuntimeError, ValueError) as exc:
        raise StoreError(f"cannot read the store ({exc})", path=path) from None


def stored_sessions(paths: Iterable[str]) -> list[str]:
    """The sessions of the new layout among group ``paths`` (a ``/quasi_static/<name>/<part>`` each).

    >>> stored_sessions(["/quasi_static/a/curves", "/quasi_static/a/rh_log", "/quasi_static/sessions"])
    ['a']
    """
    names = set()
    for p in paths:
        parts = p.strip("/").split("/")
        if len(parts) == 3 and parts[0] == QUASI_STATIC.strip("/") and parts[2] in SESSION_PARTS:
            names.add(parts[1])
    return sorted(names)


def _legacy_paths(paths: Iterable[str]) -> list[str]:
    """The groups of the old one-session layout (``/quasi_static/<part>``) among ``paths``."""
    return [p for p in paths if p in GROUPS.values()]


#: Stores whose old layout this process has already said it reads (say so once per store).
_LEGACY_WARNED: set[str] = set()


def legacy_session(path: str | os.PathLike[str], paths: Iterable[str] | None = None) -> str | None:
    """The name under which a store of the old one-session layout is read, or None for a store of the
    new layout. The name is the ``session`` attribute of its curves (made a valid group name), else
    ``"session"``. Warns once per store (:class:`UserWarning`) that the old layout is read as one session.
    """
    import warnings

    path = Path(path)
    paths = group_paths(path) if paths is None else list(paths)
    old = _legacy_paths(paths)
    if not old:
        return None
    name = ""
    for part in ("curves", "force_curves"):
        if GROUPS[part] in old:
            name = str(group_attrs(path, GROUPS[part]).get("session", ""))
            if name:
                break
    name = "".join(c if c in _NAME_CHARS else "-" for c in name[:_NAME_MAX]).lstrip("._-")
    if not name or name in _RESERVED_NAMES:
        name = "session"
    key = str(path.resolve())
    if key not in _LEGACY_WARNED:
        _LEGACY_WARNED.add(key)
        warnings.warn(f"{path}: a store of the old one-session layout (/quasi_static/curves...); read as "
                      f"session {name!r}, moved to /quasi_static/{name}/ by the next write",
                      UserWarning, stacklevel=3)
    return name


def _session_prefixes(path: str | os.PathLike[str]) -> tuple[list[str], dict[str, str]]:
    """The store's group paths and its sessions: name -> the group holding its parts."""
    paths = group_paths(path)
    prefixes = {n: f"{QUASI_STATIC}/{n}" for n in stored_sessions(paths)}
    legacy = legacy_session(path, paths)
    if legacy is not None and legacy not in prefixes:
        prefixes[legacy] = QUASI_STATIC
    return paths, dict(sorted(prefixes.items()))


def resolve_session(path: str | os.PathLike[str], session: str | None = None) -> tuple[str, str]:
    """The session a command works on: ``session``, else the store's only one.

    Returns
    -------
    (name, prefix)
        The session's name and the group that holds its parts (``/quasi_static/<name>``, or
        ``/quasi_static`` for a store of the old layout).

    Raises
    ------
    StoreError
        If the store holds no session, or several and none is named, or not the one named (the
        message lists those it holds).
    """
    _, prefixes = _session_prefixes(path)
    held = ", ".join(prefixes) or "none"
    if session is None:
        if len(prefixes) == 1:
            return next(iter(prefixes.items()))
        if not prefixes:
            raise StoreError("the store holds no quasi-static session", path=path,
                             hint="run `afmpipe run SESSION --store PATH` first")
        raise StoreError(f"the store holds {len(prefixes)} sessions ({held}): name one", path=path,
                         key="--session", hint="give --session NAME")
    name = check_session_name(session)
    if name not in prefixes:
        raise StoreError(f"no session {name!r} in the store (sessions: {held})", path=path, key="--session")
    return name, prefixes[name]


def resolve_group(path: str | os.PathLike[str], group: str, session: str | None = None) -> str:
    """The stored path of ``group``: a session part named by its session-less path
    (``/quasi_static/curves``, see :data:`GROUPS`) is that part of ``session`` (default: the only one);
    any other path is returned as it is.

    Raises
    ------
    StoreError
        As :func:`resolve_session`, when a session part is asked for and no one session is meant.
    """
    g = _normalize_group(group)
    part = g.rsplit("/", 1)[-1]
    if GROUPS.get(part) != g:
        return g
    if session is None and g in group_paths(path) and not stored_sessions(group_paths(path)):
        legacy_session(path)  # the old layout, read as it is (and said once)
        return g
    _, prefix = resolve_session(path, session)
    return f"{prefix}/{part}"


def migration_moves(path: str | os.PathLike[str]) -> dict[str, str]:
    """How a write moves the old one-session layout into the new one: old group -> new group (empty for
    a store of the new layout, or no store)."""
    if not Path(path).exists() or store_status(path).kind not in ("store", "legacy"):
        return {}
    paths = group_paths(path)
    name = legacy_session(path, paths)
    if name is None:
        return {}
    return {g: f"{QUASI_STATIC}/{name}/{g.rsplit('/', 1)[-1]}" for g in _legacy_paths(paths)}


_TIME_UNITS = "nanoseconds since 1970-01-01T00:00:00"
_COMPRESS_MIN_SIZE = 256


def software_version() -> str:
    """The installed afmpipe version."""
    from . import __version__  # the package version, defined once in afmpipe.core

    return __version__


@lru_cache(maxsize=1)
def _git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out + ("-dirty" if dirty else "")


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """sha256 of a file's bytes (read-only, streamed)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def _jsonable(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.generic,)):
        return obj.item()
    if isinstance(obj, (Path, datetime)):
        return str(obj)
    return obj


def provenance(
    parameters: Mapping[str, Any] | None = None,
    inputs: Mapping[str, str] | None = None,
) -> dict[str, str]:
    """Provenance attributes for a group.

    Parameters
    ----------
    parameters
        The parameters that produced the group (SI values), stored as JSON.
    inputs
        Input file name -> sha256, stored as JSON.
    """
    return {
        "software": "afmpipe",
        "software_version": software_version(),
        "git_commit": _git_commit(),
        "parameters": json.dumps(_jsonable(parameters or {}), sort_keys=True),
        "inputs_sha256": json.dumps(dict(sorted((inputs or {}).items()))),
        "written_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def _normalize_group(group: str) -> str:
    parts = [p for p in group.strip().split("/") if p]
    if not parts:
        raise StoreError("the root group cannot be written; name a group such as /impact/sweep")
    return "/" + "/".join(parts)


def _clean_attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """netCDF attributes: strings, numbers, 1-d numeric arrays; bools become ints, dicts JSON."""
    import numpy as np

    out: dict[str, Any] = {}
    for k, v in attrs.items():
        if isinstance(v, (bool, np.bool_)):
            v = int(v)
        elif isinstance(v, Mapping) or (isinstance(v, (list, tuple)) and any(isinstance(x, str) for x in v)):
            v = json.dumps(_jsonable(v))
        elif v is None:
            v = "None"
        elif isinstance(v, (list, tuple)):
            v = np.asarray(v)
        elif isinstance(v, Path):
            v = str(v)
        out[str(k)] = v
    return out


def _prepare(ds: xr.Dataset) -> xr.Dataset:
    """Attributes made storable and an encoding chosen for every variable of a new group."""
    ds = ds.copy()
    ds.attrs = _clean_attrs(ds.attrs)
    for var in ds.variables.values():
        var.attrs = _clean_attrs(var.attrs)
        enc = {
            k: v
            for k, v in var.encoding.items()
            if k in ("zlib", "complevel", "shuffle", "chunksizes", "dtype", "units", "_FillValue")
        }
        kind = var.dtype.kind
        if kind == "M":
            enc.setdefault("units", _TIME_UNITS)
            enc.setdefault("dtype", "int64")
            enc.setdefault("calendar", "proleptic_gregorian")
        elif kind == "m":
            enc.setdefault("units", "nanoseconds")
            enc.setdefault("dtype", "int64")
        elif kind == "O" or kind == "U":
            # variable-length UTF-8 strings round-trip as str
            enc.pop("dtype", None)
        elif kind in "fiub" and var.size >= _COMPRESS_MIN_SIZE:
            enc.setdefault("zlib", True)
            enc.setdefault("complevel", 4)
            enc.setdefault("shuffle", True)
        var.encoding = enc
    return ds


# store_lock: the one-writer lock, portable through filelock, lives in core/lock.py (re-exported here).

@dataclass(frozen=True)
class StoreStatus:
    """What is at a store path.

    Attributes
    ----------
    kind
        ``"absent"``, ``"store"`` (marked, this schema or older), ``"legacy"`` (an unmarked store
        of schema 1), ``"newer"`` (a store of a newer schema), ``"foreign"`` (a netCDF/HDF5 file
        without the mark), ``"unreadable"`` (not netCDF at all) or ``"directory"``.
    version
        The schema version (0 where there is none).
    reason
        Why a file is not a store this afmpipe may write, in words (empty for a writable one).
    """

    kind: str
    version: int = 0
    reason: str = ""

    @property
    def writable(self) -> bool:
        """Whether a write may go ahead without ``overwrite``."""
        return self.kind in ("absent", "store", "legacy")


def _root_attrs(path: Path) -> dict[str, Any]:
    """The root attributes of a netCDF4/HDF5 file (the file opened and closed again)."""
    import netCDF4

    with netCDF4.Dataset(path, "r") as nc:
        return {k: nc.getncattr(k) for k in nc.ncattrs()}


def store_status(path: str | os.PathLike[str]) -> StoreStatus:
    """What is at ``path``: no file, an afmpipe store (and its schema), or something else.

    Only the root attributes are read.
    """
    path = Path(path)
    if store_zarr.is_zarr_path(path):
        return _zarr_status(path)
    if path.is_dir():
        return StoreStatus("directory", reason="it is a directory")
    if not path.exists():
        return StoreStatus("absent")
    try:
        attrs = _root_attrs(path)
    except (OSError, RuntimeError, ValueError) as exc:
        return StoreStatus("unreadable", reason=f"it is not a netCDF4 file ({exc})")
    return _status_from_attrs(attrs, "netCDF file")


def _zarr_status(path: Path) -> StoreStatus:
    """:func:`store_status` of a zarr store path (a ``.zarr`` folder)."""
    if not path.exists() or (path.is_dir() and not any(path.iterdir())):
        return StoreStatus("absent")
    if not path.is_dir():
        return StoreStatus("unreadable", reason="a .zarr store must be a folder, and this is a file")
    attrs = store_zarr.root_attrs(path)
    if attrs is None:
        return StoreStatus("foreign", reason="the folder is not a zarr store (no root zarr.json)")
    return _status_from_attrs(attrs, "zarr store")


def _status_from_attrs(attrs: Mapping[str, Any], what: str) -> StoreStatus:
    """The status that a store's root attributes give (the mark, the schema)."""
    if attrs.get(STORE_MARK_ATTR) == STORE_MARK:
        try:
            version = int(attrs.get(SCHEMA_ATTR, 0))
        except (TypeError, ValueError):
            version = 0
        if version > SCHEMA_VERSION:
            return StoreStatus("newer", version, f"it was written by a newer afmpipe (schema {version}; "
                                                 f"this afmpipe writes schema {SCHEMA_VERSION})")
        return StoreStatus("store", version)
    if attrs.get("title") == _TITLE and STORE_MARK_ATTR not in attrs:
        return StoreStatus("legacy", 1)
    return StoreStatus("foreign", reason=f"it is a {what} without the afmpipe mark (root attribute "
                                         f"{STORE_MARK_ATTR}): another program's")


def check_writable(path: str | os.PathLike[str], *, overwrite: bool = False) -> StoreStatus:
    """Refuse, before any work, a store path afmpipe must not write.

    Parameters
    ----------
    path
        The store.
    overwrite
        Accept a file without the mark (it is kept as a backup when written, see :func:`write_groups`).

    Returns
    -------
    StoreStatus

    Raises
    ------
    StoreError
        For a directory, or (without ``overwrite``) a file that is not an afmpipe store of this or an
        older schema; the file is left untouched.
    """
    path = Path(path)
    status = store_status(path)
    if status.kind == "directory":
        raise StoreError("the store path is a directory", path=path, key="--store",
                         hint="give a file name, e.g. --store processed/store.nc")
    if not status.writable and not overwrite:
        raise StoreError(f"refusing to write: {status.reason}; the file is left untouched", path=path,
                         key="--store",
                         hint="choose another --store path, or give --overwrite to replace it (a backup "
                              "is kept beside it)")
    return status


def backup_path(path: str | os.PathLike[str]) -> Path:
    """A free name beside ``path`` for its backup: ``<name>.backup-<UTC time>[-N]``."""
    path = Path(path)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    candidate = path.with_name(f"{path.name}.backup-{stamp}")
    n = 1
    while candidate.exists():
        candidate = path.with_name(f"{path.name}.backup-{stamp}-{n}")
        n += 1
    return candidate


def _keep_backup(path: Path) -> Path:
    """Copy the file at ``path`` to :func:`backup_path` (bytes and times), fsynced."""
    import shutil

    target = backup_path(path)
    try:
        if path.is_dir():
            shutil.copytree(path, target, symlinks=True)
        else:
            shutil.copy2(path, target)
            with open(target, "rb+") as fh:
                os.fsync(fh.fileno())
    except OSError as exc:
        with contextlib.suppress(OSError):
            shutil.rmtree(target, ignore_errors=True) if target.is_dir() else target.unlink()
        raise StoreError(f"cannot keep a backup of the file before overwriting it ({exc.strerror}); "
                         "nothing was written", path=path) from None
    return target


def _open_existing(path: Path, overwrite: bool,
                   lazy: bool = False) -> tuple[xr.DataTree | None, Path | None, int]:  # fmt: skip
    """The existing store's tree (undecoded), after the mark is checked; with ``overwrite`` a file that
    is not a store is backed up and not carried over. Returns (tree or None, the backup or None, the
    store's schema version: 0 for none). ``lazy``: see :func:`_open_raw`."""
    status = check_writable(path, overwrite=overwrite)
    if status.kind == "absent":
        return None, None, 0
    if not status.writable:
        return None, _keep_backup(path), 0
    return _open_raw(path, lazy), None, status.version


def _schema_written(old_version: int, old: xr.DataTree | None, new: Mapping[str, Any]) -> int:
    """The schema the written store holds: this one, unless the padded force curves of a schema-1
    store are carried over as they are (they are upgraded when their group is written)."""
    fc = GROUPS["force_curves"]
    if old_version == 1 and old is not None and fc not in new:
        try:
            old[fc]
        except KeyError:
            return SCHEMA_VERSION
        return 1
    return SCHEMA_VERSION


def _root_dataset(old: xr.DataTree | None, version: int) -> xr.Dataset:
    """The root of the store to write: the old root's variables and attributes, the mark set."""
    import xarray as xr

    root = old.to_dataset(inherit=False) if old is not None else xr.Dataset()
    root.attrs.setdefault("title", _TITLE)
    root.attrs.setdefault("Conventions", "CF-1.10")
    root.attrs[STORE_MARK_ATTR] = STORE_MARK
    root.attrs[SCHEMA_ATTR] = version
    return root


def _open_raw(path: Path, lazy: bool = False) -> xr.DataTree | None:
    """The stored tree with nothing decoded (values exactly as on disk), in memory; ``lazy``: left open
    and read when used (a variable at a time when written elsewhere), the caller closes it."""
    import xarray as xr

    if not path.exists():
        return None
    try:
        tree = xr.open_datatree(
            path,
            engine="netcdf4",
            decode_cf=False,
            mask_and_scale=False,
            decode_times=False,
            decode_timedelta=False,
            cache=not lazy,  # lazily: what is read for a write is not kept
        )
        if lazy:
            return tree
        with tree:
            return tree.load()
    except (OSError, ValueError, KeyError) as exc:
        raise StoreError(
            f"cannot read the store ({exc})",
            hint="it is not a netCDF4 file written by afmpipe; choose another --store path",
            path=path,
        ) from None


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _store_folder(path: str | os.PathLike[str]) -> Path:
    """``path`` as a Path, its folder created (a StoreError when it cannot be)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"cannot create the store's folder ({exc.strerror})", path=path,
                         hint="choose a --store path in a folder you can write") from None
    return path


def _nodes_to_write(path: Path, new: Mapping[str, xr.Dataset], prov: Mapping[str, str],
                    drop: tuple[str, ...], moved: Mapping[str, str], overwrite: bool, lazy: bool = False
                    ) -> tuple[xr.Dataset, dict[str, xr.Dataset], Path | None, xr.DataTree | None]:
    """The root and every group of the netCDF store once ``new`` is written: the old groups carried over
    undecoded (less ``drop``, ``moved`` renamed), the new ones prepared with provenance ``prov``, all
    conformed (:func:`afmpipe.core.cf.conform_store`); the backup kept (``overwrite``), if any; and the
    old tree (``lazy``: still open, read when the groups are written; the caller closes it). Call with
    the lock held."""
    old, backup, old_version = _open_existing(path, overwrite, lazy)
    nodes: dict[str, xr.Dataset] = {}
    if old is not None:
        for node in old.subtree:
            p = node.path
            target = moved.get(p, p)
            if p == "/" or any(q == d or q.startswith(d + "/") for d in drop for q in (p, target)):
                continue
            if target not in new:
                nodes[target] = node.to_dataset(inherit=False)
    for g, ds in new.items():
        ds = _prepare(ds)
        ds.attrs.update({k: v for k, v in prov.items() if k not in ds.attrs or k == "written_utc"})
        nodes[g] = ds
    root = _root_dataset(old, _schema_written(old_version, old, new))
    root, nodes = conform_store(root, nodes, new)  # CF-1.10: attributes, curve labels, history
    return root, nodes, backup, old


def _tree_to_write(path: Path, new: Mapping[str, xr.Dataset], prov: Mapping[str, str],
                   drop: tuple[str, ...], moved: Mapping[str, str], overwrite: bool
                   ) -> tuple[xr.DataTree, Path | None]:
    """:func:`_nodes_to_write` as one tree, and the backup kept."""
    root, nodes, backup, _ = _nodes_to_write(path, new, prov, drop, moved, overwrite)
    return _tree(root, nodes), backup


def _tree(root: xr.Dataset, nodes: Mapping[str, xr.Dataset]) -> xr.DataTree:
    """The store's tree from its root and its groups (in path order)."""
    import xarray as xr

    return xr.DataTree.from_dict({"/": root, **dict(sorted(nodes.items()))})


def _temporary_beside(path: Path) -> str:
    """A new empty temporary file beside the store (``.<name>.XXXX.tmp``: a killed writer's is removed by
    the next write, :func:`_remove_stale_temporaries`)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise StoreError(f"cannot create a temporary file beside the store ({exc.strerror})", path=path,
                         hint="choose a --store path in a folder you can write") from None
    os.close(fd)
    return tmp


def _commit(tmp: str, path: Path) -> None:
    """The written temporary file made durable and renamed over the store (the atomic step)."""
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    # mkstemp makes the file 0600; a store keeps the mode it had, or gets the umask's default
    os.chmod(tmp, _store_mode(path))
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def write_groups(
    path: str | os.PathLike[str],
    groups: Mapping[str, xr.Dataset],
    *,
    parameters: Mapping[str, Any] | None = None,
    inputs: Mapping[str, str] | None = None,
    remove: tuple[str, ...] = (),
    moves: Mapping[str, str] | None = None,
    overwrite: bool = False,
    client: Any = None,
) -> Path | None:
    """Write (replace) several groups at once, atomically, leaving all others as they were.

    Parameters
    ----------
    path
        The store file (created with its folder if absent).
    groups
        Group path (``"/quasi_static/curves"``) -> Dataset. A group's children are kept.
    parameters, inputs
        Provenance (see :func:`provenance`), added to each written group's attributes.
    remove
        Groups to delete (their children too).
    moves
        Groups carried over under another path (old -> new, :func:`migration_moves`), as they were.
    overwrite
        Replace a file at ``path`` that is not an afmpipe store (another program's, or of a newer
        schema): it is first copied to :func:`backup_path`, then a new store is written over it.
    client
        A ``distributed.Client``: on zarr its workers write the regions of long groups (the force
        curves) directly (:mod:`afmpipe.core.store_zarr`); ignored for the netCDF file (one writer).

    Returns
    -------
    Path or None
        The backup kept (with ``overwrite`` of a file that was not a store), else None.

    Raises
    ------
    StoreLockedError
        If another writer holds the lock.
    StoreError
        If the existing file is not an afmpipe store (without ``overwrite``: nothing is changed), or
        the write fails (the old file is then unchanged).
    """
    path = _store_folder(path)
    prov = provenance(parameters, inputs)
    new = {_normalize_group(g): ds for g, ds in groups.items()}
    drop = tuple(_normalize_group(g) for g in remove)
    moved = {_normalize_group(a): _normalize_group(b) for a, b in (moves or {}).items()}
    if store_zarr.is_zarr_path(path):
        with store_lock(path):
            return _write_zarr(path, new, prov, drop, moved, overwrite, client)
    with store_lock(path):
        tree, backup = _tree_to_write(path, new, prov, drop, moved, overwrite)
        tmp = _temporary_beside(path)
        try:
            tree.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
            _commit(tmp, path)
        except Exception as exc:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            if isinstance(exc, StoreError):
                raise
            raise StoreError(
                f"writing the store failed ({exc}); the previous file is unchanged", path=path
            ) from exc
    _remove_stale_temporaries(path)
    return backup


def _write_zarr(path: Path, new: Mapping[str, xr.Dataset], prov: Mapping[str, str], drop: tuple[str, ...],
                moved: Mapping[str, str], overwrite: bool, client: Any = None) -> Path | None:
    """:func:`write_groups` on a zarr store: only the written groups are written (each staged, then
    swapped in; :mod:`afmpipe.core.store_zarr`), the root's attributes kept and the mark set."""
    import shutil

    import xarray as xr

    status = check_writable(path, overwrite=overwrite)
    backup = None
    if status.kind != "absent" and not status.writable:
        backup = _keep_backup(path)
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    attrs = dict(store_zarr.root_attrs(path) or {}) if status.writable else {}
    attrs.setdefault("title", _TITLE)
    attrs.setdefault("Conventions", "CF-1.10")
    attrs[STORE_MARK_ATTR] = STORE_MARK
    attrs[SCHEMA_ATTR] = SCHEMA_VERSION
    prepared = {}
    for g, ds in new.items():
        ds = _prepare(ds)
        ds.attrs.update({k: v for k, v in prov.items() if k not in ds.attrs or k == "written_utc"})
        prepared[g] = ds
    root, prepared = conform_store(xr.Dataset(attrs=attrs), prepared, prepared)  # CF-1.10, as on netCDF
    store_zarr.write_groups(path, prepared, root_attributes=dict(root.attrs), remove=drop, moves=moved,
                            client=client)
    return backup


def _store_mode(path: Path) -> int:
    """The permission bits for a (re)written store: the old file's, else 0666 less the umask."""
    try:
        return os.stat(path).st_mode & 0o777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def _remove_stale_temporaries(path: Path) -> None:
    """Temporaries of killed writers (``.<name>.*.tmp``), removed once we hold no lock."""
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            with store_lock(path):
                tmp.unlink(missing_ok=True)
        except (StoreLockedError, OSError):
            return


def write_group(path: str | os.PathLike[str], group: str, ds: xr.Dataset, **kwargs: Any) -> Path | None:
    """Write one group; see :func:`write_groups`.

    Parameters
    ----------
    path
        Store file (created if absent; other groups are kept).
    group
        Group path, e.g. ``/quasi_static/curves``.
    ds
        The group's content.
    **kwargs
        Passed to :func:`write_groups` (``parameters``, ``inputs``, ``overwrite``, ...).

    Returns
    -------
    Path or None
        The backup :func:`write_groups` kept, if any.
    """
    return write_groups(path, {group: ds}, **kwargs)


#: The HDF5 chunk cache of each streamed variable [bytes]: enough for the chunks that blocks arriving out
#: of order leave half written (netCDF-C's default is 64 MB a variable, which keeps what is written).
STREAM_CHUNK_CACHE = 1 << 20


_Regions = Iterator[tuple[tuple[slice, ...], int, int]]


def flat_regions(shape: tuple[int, ...], start: int, stop: int) -> _Regions:
    """The flat (C-order) index range ``[start, stop)`` of an array of ``shape`` as hyperslabs.

    Yields ``(region, lo, hi)``: ``array[region]`` holds the flat elements ``start + lo`` to
    ``start + hi`` (in C order); at most ``2 len(shape) - 1`` regions, in order.

    >>> [(r, lo, hi) for r, lo, hi in flat_regions((3, 4), 2, 9)]  # doctest: +NORMALIZE_WHITESPACE
    [((slice(0, 1, None), slice(2, 4, None)), 0, 2),
     ((slice(1, 2, None), slice(0, 4, None)), 2, 6),
     ((slice(2, 3, None), slice(0, 1, None)), 6, 7)]
    """
    if not 0 <= start <= stop <= _product(shape):
        raise ValueError(f"flat range [{start}, {stop}) outside an array of shape {shape}")
    yield from _regions(tuple(int(n) for n in shape), start, stop, 0)


def _product(shape: Iterable[int]) -> int:
    out = 1
    for n in shape:
        out *= int(n)
    return out


def _regions(shape: tuple[int, ...], a: int, b: int, offset: int) -> _Regions:
    """:func:`flat_regions` of ``[a, b)``, the offsets counted from ``offset``."""
    if a >= b:
        return
    if len(shape) == 1:
        yield (slice(a, b),), offset, offset + b - a
        return
    inner = _product(shape[1:])
    i0, r0 = divmod(a, inner)
    i1, r1 = divmod(b, inner)
    if i0 == i1:  # within one row of the first axis
        for reg, lo, hi in _regions(shape[1:], r0, r1, offset):
            yield (slice(i0, i0 + 1), *reg), lo, hi
        return
    pos = offset
    if r0:  # the end of a row begun
        for reg, lo, hi in _regions(shape[1:], r0, inner, pos):
            yield (slice(i0, i0 + 1), *reg), lo, hi
        pos += inner - r0
        i0 += 1
    if i1 > i0:  # whole rows
        yield (slice(i0, i1), *(slice(0, n) for n in shape[1:])), pos, pos + (i1 - i0) * inner
        pos += (i1 - i0) * inner
    if r1:  # the start of the last row
        for reg, lo, hi in _regions(shape[1:], 0, r1, pos):
            yield (slice(i1, i1 + 1), *reg), lo, hi


class GroupStream:
    """The variables of a group being streamed into the store (:func:`stream_group`).

    Attributes
    ----------
    attrs
        Group attributes known only once the blocks are written (counts, timings...): set when the
        stream closes, made storable as every group's are.
    """

    def __init__(self, variables: Mapping[str, Any], path: Path, backup: Path | None = None) -> None:
        self._vars = dict(variables)
        self._path = path
        self.attrs: dict[str, Any] = {}
        #: The backup of a file that was not a store, kept before it is replaced (``overwrite``).
        self.backup = backup

    @property
    def names(self) -> list[str]:
        """The streamed variables."""
        return list(self._vars)

    def write(self, name: str, start: int, values: Any) -> None:
        """Write ``values`` (1-d) at the flat (C-order) positions ``start ...`` of variable ``name``.

        Raises
        ------
        StoreError
            For a variable that is not streamed, or a range outside it.
        """
        import numpy as np

        var = self._vars.get(name)
        if var is None:
            raise StoreError(f"{name!r} is not a streamed variable of this group",
                             hint=f"one of {', '.join(self._vars)}")
        values = np.asarray(values).reshape(-1)
        shape = tuple(var.shape)
        try:
            regions = list(flat_regions(shape, int(start), int(start) + values.size))
        except ValueError as exc:
            raise StoreError(f"cannot write {name!r}: {exc}") from None
        with _writing(self._path):
            for region, lo, hi in regions:
                var[region] = values[lo:hi].reshape([s.stop - s.start for s in region])


def _streamed_variable(nc_group: Any, name: str, var: Any, cache: int) -> Any:
    """Create variable ``name`` of a prepared, conformed Dataset in an open netCDF4 group, with the
    dtype, fill value, attributes, compression and chunks that xarray's writer gives it (its CF
    encoding, :func:`xarray.conventions.encode_cf_variable`, on a one-element copy); no data is written."""
    import numpy as np
    import xarray as xr

    if var.dtype.kind not in "fiub":
        raise StoreError(f"a streamed variable must be numeric ({name!r} is {var.dtype})")
    tiny = xr.Variable(var.dims, np.zeros((1,) * var.ndim, dtype=var.dtype), var.attrs, var.encoding)
    encoded = xr.conventions.encode_cf_variable(tiny, name=name)
    attrs = dict(encoded.attrs)
    fill = attrs.pop("_FillValue", None)
    enc = var.encoding
    chunks = enc.get("chunksizes")
    created = nc_group.createVariable(
        name, encoded.dtype, var.dims, zlib=bool(enc.get("zlib", False)),
        complevel=int(enc.get("complevel", 4)), shuffle=bool(enc.get("shuffle", True)),
        chunksizes=None if chunks is None else tuple(chunks), fill_value=fill,
    )  # fmt: skip
    created.setncatts(attrs)
    created.set_var_chunk_cache(size=cache)
    created.set_auto_maskandscale(False)
    return created


@contextlib.contextmanager
def stream_group(
    path: str | os.PathLike[str],
    group: str,
    ds: xr.Dataset,
    *,
    streamed: Iterable[str] | None = None,
    parameters: Mapping[str, Any] | None = None,
    inputs: Mapping[str, str] | None = None,
    overwrite: bool = False,
    chunk_cache: int = STREAM_CHUNK_CACHE,
) -> Iterator[GroupStream]:
    """Write one group whose large variables arrive block by block, atomically: the append mode of the
    store, for sweeps that do not fit in memory.

    On entry the lock is taken and the store is checked (:func:`write_groups`'s rules: the mark, the
    schema, ``overwrite``); a temporary file beside it receives every other group, carried over as it
    was, and the group's coordinates, attributes and provenance, conformed as :func:`write_group`
    conforms them; the ``streamed`` variables are created empty in it (the dtype, fill value,
    attributes, compression and chunks xarray's writer gives them). The caller writes their values
    through the :class:`GroupStream` yielded (netCDF4 directly; memory does not grow with the group).
    On a normal exit the group's late attributes (:attr:`GroupStream.attrs`) are set and the file is
    fsynced and renamed over the store: the group then reads (:func:`read_group`) exactly as if
    :func:`write_group` had written it whole. On an exception the temporary file is removed and the
    store is as it was; a killed process leaves it as it was too (its temporary file is removed by the
    next write). The lock is held throughout: a second writer is refused while the group streams.

    Parameters
    ----------
    path
        The store file (netCDF4; created with its folder if absent).
    group
        The group's path, e.g. ``/impact/paper``.
    ds
        The group as a Dataset whose ``streamed`` variables hold placeholders of their full shape and
        dtype (e.g. ``numpy.broadcast_to(numpy.float64(0), shape)``: no memory); their values are
        not written.
    streamed
        The variables written block by block (default: every data variable of ``ds``); numeric.
    parameters, inputs, overwrite
        As :func:`write_groups`.
    chunk_cache
        The HDF5 chunk cache of each streamed variable [bytes] (:data:`STREAM_CHUNK_CACHE`).

    Yields
    ------
    GroupStream

    Raises
    ------
    StoreLockedError
        If another writer holds the lock.
    StoreError
        As :func:`write_groups`; and for a zarr store (use :func:`write_group`).
    """
    import netCDF4

    path = _store_folder(path)
    if store_zarr.is_zarr_path(path):
        raise StoreError("a streamed group is written to a netCDF store only", path=path,
                         hint="write the group whole with write_group on a zarr store")
    g = _normalize_group(group)
    names = list(ds.data_vars) if streamed is None else list(streamed)
    missing = [k for k in names if k not in ds.data_vars]
    if missing:
        raise StoreError(f"streamed variables not in the group's Dataset: {', '.join(missing)}")
    prov = provenance(parameters, inputs)
    with store_lock(path), small_chunk_cache(chunk_cache):
        # the other groups are copied from the open store a variable at a time, not loaded together
        root, nodes, backup, old = _nodes_to_write(path, {g: ds}, prov, (), {}, overwrite, lazy=True)
        conformed = nodes[g]
        nodes[g] = conformed.drop_vars(names)
        tree = _tree(root, nodes)
        del root, nodes
        tmp = _temporary_beside(path)
        done = False
        try:
            try:
                with _writing(path):
                    tree.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
            finally:
                del tree
                if old is not None:
                    old.close()
            with netCDF4.Dataset(tmp, "a") as nc:
                with _writing(path):
                    variables = {k: _streamed_variable(nc[g], k, conformed[k].variable, chunk_cache)
                                 for k in names}  # fmt: skip
                stream = GroupStream(variables, path, backup)
                yield stream
                late = {"written_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"), **stream.attrs}
                with _writing(path):  # the time of writing is that of the last block
                    for k, v in _clean_attrs(late).items():
                        _set_attribute(nc[g], k, v)
            with _writing(path):
                _commit(tmp, path)
            done = True
        finally:
            if not done:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
    _remove_stale_temporaries(path)


@contextlib.contextmanager
def small_chunk_cache(size: int) -> Iterator[None]:
    """netCDF-C's chunk cache for the files opened meanwhile set to ``size`` bytes a variable (its default,
    64 MB a variable, keeps every chunk a copy reads or writes until the file is closed), then restored."""
    import netCDF4

    before = netCDF4.get_chunk_cache()
    netCDF4.set_chunk_cache(size=size)
    try:
        yield
    finally:
        netCDF4.set_chunk_cache(*before)


@contextlib.contextmanager
def _writing(path: Path) -> Iterator[None]:
    """A failure of the store's own writing as a StoreError (the previous file is unchanged)."""
    try:
        yield
    except StoreError:
        raise
    except Exception as exc:
        raise StoreError(f"writing the store failed ({exc}); the previous file is unchanged",
                         path=path) from exc


def _set_attribute(node: Any, key: str, value: Any) -> None:
    """One attribute on a netCDF4 group, as xarray's writer sets it (a list of strings as NC_STRING)."""
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        node.setncattr_string(key, list(value))
    else:
        node.setncattr(key, value)


def _existing(path: str | os.PathLike[str]) -> Path:
    """``path`` as a Path, or a StoreError when there is no store there."""
    path = Path(path)
    if not path.exists():
        raise StoreError("no store here", path=path, hint="run `afmpipe run SESSION --store PATH` first")
    status = store_status(path)
    if status.kind == "newer":  # its layout may mean something else to this version
        raise StoreError(f"cannot read it: {status.reason}", path=path, hint="upgrade afmpipe")
    if status.kind == "directory":
        raise StoreError("the store path is a directory", path=path, key="--store")
    return path


def _engine(path: Path) -> dict[str, Any]:
    """How xarray opens the store: the netCDF4 engine, or zarr (never consolidated)."""
    return dict(store_zarr.ENGINE_KWARGS) if store_zarr.is_zarr_path(path) else {"engine": "netcdf4"}


def _plain_strings(ds: xr.Dataset) -> xr.Dataset:
    """Variable-length strings as object arrays of ``str`` (zarr gives numpy's StringDType), so that a
    group reads the same from either backend."""
    import numpy as np
    import xarray as xr

    kinds = {k for k, v in ds.variables.items() if v.dtype.kind == "T"}
    if not kinds:
        return ds
    ds = ds.copy()
    for k in kinds:
        var = ds.variables[k]
        values = np.asarray(var.values).astype(object)
        if k in ds.indexes:
            ds = ds.assign_coords({k: (var.dims, values, var.attrs)})
        else:
            ds[k] = xr.Variable(var.dims, values, var.attrs)
    return ds


def _plain_tree(tree: xr.DataTree) -> xr.DataTree:
    """:func:`_plain_strings` over every node of a tree."""
    import xarray as xr

    if not any(v.dtype.kind == "T" for n in tree.subtree for v in n.variables.values()):
        return tree
    return xr.DataTree.from_dict({n.path: _plain_strings(n.to_dataset(inherit=False)) for n in tree.subtree})


def _with_tree(path: str | os.PathLike[str], use: Callable[[xr.DataTree], Any]) -> Any:
    """``use(tree)`` on the store opened lazily (decoded), then closed; read errors become StoreError."""
    import xarray as xr

    path = _existing(path)
    try:
        with xr.open_datatree(path, **_engine(path)) as tree:
            return use(tree)
    except (OSError, ValueError, KeyError) as exc:
        raise StoreError(f"cannot read the store ({exc})", path=path) from None


def open_store(path: str | os.PathLike[str]) -> xr.DataTree:
    """The whole store, decoded, loaded into memory (the file is closed again).

    Parameters
    ----------
    path
        Store file (netCDF4).

    Returns
    -------
    xr.DataTree
        Every group of the store.

    Raises
    ------
    StoreError
        If there is no store at ``path`` or it cannot be read.
    """
    return _with_tree(path, lambda tree: _plain_tree(tree.load()))


def read_group(path: str | os.PathLike[str], group: str, session: str | None = None) -> xr.Dataset:
    """One group of the store as a Dataset, loaded into memory.

    Parameters
    ----------
    path
        Store file (netCDF4).
    group
        Group path, e.g. ``/quasi_static/demo/curves`` (the leading slash is optional); a session part
        by its session-less path (``/quasi_static/curves``) is that part of ``session``
        (:func:`resolve_group`).
    session
        The session meant by a session-less path (default: the store's only one).

    Returns
    -------
    xr.Dataset
        The group's variables and attributes (not its parents').

    Raises
    ------
    StoreError
        If the group is absent (the message lists the groups present).
    """
    import xarray as xr

    path = _existing(path)
    group = resolve_group(path, group, session)
    try:  # only this group is read and decoded, not the whole tree
        with xr.open_dataset(path, group=group, **_engine(path)) as ds:
            return _plain_strings(ds.load())
    except (OSError, KeyError, ValueError):
        tree = open_store(path)  # absent group (or unreadable file: open_store says which)
    present = ", ".join(list_groups(tree)) or "none"
    raise StoreError(f"no group {group} (groups present: {present})", path=path)


def read_groups(path: str | os.PathLike[str], groups: Iterable[str],
                session: str | None = None) -> dict[str, xr.Dataset | None]:
    """Several groups of the store in one read, loaded into memory; None for a group that is absent
    or holds nothing.

    Parameters
    ----------
    path
        Store file (netCDF4).
    groups
        Group paths, e.g. ``GROUPS.values()``; session-less paths of session parts are those of
        ``session`` (:func:`resolve_group`).
    session
        The session meant by session-less paths (default: the store's only one).

    Returns
    -------
    dict
        Group path (as given) -> its Dataset (variables and attributes, not its parents'), or None.

    Raises
    ------
    StoreError
        If there is no store at ``path`` or it cannot be read.
    """

    groups = list(groups)
    stored = {g: _resolve_many(path, g, session) for g in groups}

    def take(tree: xr.DataTree) -> dict[str, xr.Dataset | None]:
        out: dict[str, xr.Dataset | None] = {}
        for g in groups:
            if stored[g] is None:
                out[g] = None
                continue
            try:
                ds = tree[stored[g]].to_dataset(inherit=False)
            except KeyError:
                out[g] = None
                continue
            out[g] = _plain_strings(ds.load()) if (ds.data_vars or ds.coords) else None
        return out

    return _with_tree(path, take)


def _resolve_many(path: str | os.PathLike[str], group: str, session: str | None) -> str | None:
    """:func:`resolve_group`, with None for a session part of a store that holds no session."""
    try:
        return resolve_group(path, group, session)
    except StoreError as exc:
        if "holds no quasi-static session" in exc.message:
            return None
        raise


def parse_provenance(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """A group's provenance attributes (:func:`provenance`), the JSON ones parsed.

    Parameters
    ----------
    attrs
        The group's attributes.

    Returns
    -------
    dict
        :data:`PROVENANCE_KEYS` -> value: ``parameters`` and ``inputs_sha256`` as dicts, the others
        as stored; None where the attribute is absent (a group written by another program) or not
        valid JSON.

    Examples
    --------
    >>> p = parse_provenance({"parameters": '{"k": 40.0}', "inputs_sha256": "{}", "git_commit": "abc"})
    >>> p["parameters"], p["inputs_sha256"], p["git_commit"], p["written_utc"]
    ({'k': 40.0}, {}, 'abc', None)
    """
    out: dict[str, Any] = {}
    for key in PROVENANCE_KEYS:
        value = attrs.get(key)
        if key in ("parameters", "inputs_sha256") and value is not None:
            try:
                value = json.loads(value)
            except (TypeError, ValueError):
                value = None
        out[key] = value
    return out


def read_provenance(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """The provenance of every group of the store, parsed (see :func:`parse_provenance`).

    Only the attributes are read, not the data.

    Parameters
    ----------
    path
        Store file (netCDF4).

    Returns
    -------
    dict
        Group path -> ``{software_version, git_commit, written_utc, parameters, inputs_sha256}``,
        for every group that holds variables.

    Raises
    ------
    StoreError
        If there is no store at ``path`` or it cannot be read.
    """
    return _with_tree(path, lambda tree: {g: parse_provenance(tree[g].attrs) for g in list_groups(tree)})


def list_groups(tree: xr.DataTree) -> list[str]:
    """Paths of the groups that hold variables."""
    return [n.path for n in tree.subtree if n.path != "/" and (n.data_vars or n.coords)]
