"""The study store: one netCDF4 file, read as an :class:`xarray.DataTree`.

Groups (written by the steps that own them; :data:`GROUPS` is the one table of their paths)::

    /quasi_static/force_curves   raw curves (compressed)
    /quasi_static/curves         one row per curve: f_crit, rh, plateau, quality...
    /quasi_static/rh_log         the cleaned RH/T log
    /quasi_static/rh_law         the fitted humidity law
    /quasi_static/rejected       files that could not be read, and why
    /quasi_static/warnings       what was unusual in the run (used as given), and where
    /impact/<name>               one impact sweep each (:func:`impact_group`)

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
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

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
    "IMPACT_ROOT",
    "PROVENANCE_KEYS",
    "impact_group",
    "open_store",
    "read_group",
    "read_groups",
    "write_group",
    "write_groups",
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
    if path.is_dir():
        return StoreStatus("directory", reason="it is a directory")
    if not path.exists():
        return StoreStatus("absent")
    try:
        attrs = _root_attrs(path)
    except (OSError, RuntimeError, ValueError) as exc:
        return StoreStatus("unreadable", reason=f"it is not a netCDF4 file ({exc})")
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
    return StoreStatus("foreign", reason=f"it is a netCDF file without the afmpipe mark (root attribute "
                                         f"{STORE_MARK_ATTR}): another program's file")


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
        shutil.copy2(path, target)
        with open(target, "rb+") as fh:
            os.fsync(fh.fileno())
    except OSError as exc:
        with contextlib.suppress(OSError):
            target.unlink()
        raise StoreError(f"cannot keep a backup of the file before overwriting it ({exc.strerror}); "
                         "nothing was written", path=path) from None
    return target


def _open_existing(path: Path, overwrite: bool) -> tuple[xr.DataTree | None, Path | None, int]:
    """The existing store's tree (undecoded), after the mark is checked; with ``overwrite`` a file that
    is not a store is backed up and not carried over. Returns (tree or None, the backup or None, the
    store's schema version: 0 for none)."""
    status = check_writable(path, overwrite=overwrite)
    if status.kind == "absent":
        return None, None, 0
    if not status.writable:
        return None, _keep_backup(path), 0
    return _open_raw(path), None, status.version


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


def _open_raw(path: Path) -> xr.DataTree | None:
    """The stored tree with nothing decoded (values exactly as on disk), in memory."""
    import xarray as xr

    if not path.exists():
        return None
    try:
        with xr.open_datatree(
            path,
            engine="netcdf4",
            decode_cf=False,
            mask_and_scale=False,
            decode_times=False,
            decode_timedelta=False,
        ) as tree:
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


def write_groups(
    path: str | os.PathLike[str],
    groups: Mapping[str, xr.Dataset],
    *,
    parameters: Mapping[str, Any] | None = None,
    inputs: Mapping[str, str] | None = None,
    remove: tuple[str, ...] = (),
    overwrite: bool = False,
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
    overwrite
        Replace a file at ``path`` that is not an afmpipe store (another program's, or of a newer
        schema): it is first copied to :func:`backup_path`, then a new store is written over it.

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
    import xarray as xr

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"cannot create the store's folder ({exc.strerror})", path=path,
                         hint="choose a --store path in a folder you can write") from None
    prov = provenance(parameters, inputs)
    new = {_normalize_group(g): ds for g, ds in groups.items()}
    drop = tuple(_normalize_group(g) for g in remove)
    with store_lock(path):
        old, backup, old_version = _open_existing(path, overwrite)
        nodes: dict[str, xr.Dataset] = {}
        if old is not None:
            for node in old.subtree:
                p = node.path
                if p == "/" or p in new or any(p == d or p.startswith(d + "/") for d in drop):
                    continue
                nodes[p] = node.to_dataset(inherit=False)
        for g, ds in new.items():
            ds = _prepare(ds)
            ds.attrs.update({k: v for k, v in prov.items() if k not in ds.attrs or k == "written_utc"})
            nodes[g] = ds
        root = _root_dataset(old, _schema_written(old_version, old, new))
        root, nodes = conform_store(root, nodes, new)  # CF-1.10: attributes, curve labels, history
        tree = xr.DataTree.from_dict({"/": root, **dict(sorted(nodes.items()))})
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        except OSError as exc:
            raise StoreError(f"cannot create a temporary file beside the store ({exc.strerror})", path=path,
                             hint="choose a --store path in a folder you can write") from None
        os.close(fd)
        try:
            tree.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            # mkstemp makes the file 0600; a store keeps the mode it had, or gets the umask's default
            os.chmod(tmp, _store_mode(path))
            os.replace(tmp, path)
            _fsync_dir(path.parent)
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


def _with_tree(path: str | os.PathLike[str], use: Callable[[xr.DataTree], Any]) -> Any:
    """``use(tree)`` on the store opened lazily (decoded), then closed; read errors become StoreError."""
    import xarray as xr

    path = _existing(path)
    try:
        with xr.open_datatree(path, engine="netcdf4") as tree:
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
    return _with_tree(path, lambda tree: tree.load())


def read_group(path: str | os.PathLike[str], group: str) -> xr.Dataset:
    """One group of the store as a Dataset, loaded into memory.

    Parameters
    ----------
    path
        Store file (netCDF4).
    group
        Group path, e.g. ``/quasi_static/curves`` (the leading slash is optional).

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

    group = _normalize_group(group)
    path = _existing(path)
    try:  # only this group is read and decoded, not the whole tree
        with xr.open_dataset(path, group=group, engine="netcdf4") as ds:
            return ds.load()
    except (OSError, KeyError, ValueError):
        tree = open_store(path)  # absent group (or unreadable file: open_store says which)
    present = ", ".join(list_groups(tree)) or "none"
    raise StoreError(f"no group {group} (groups present: {present})", path=path)


def read_groups(path: str | os.PathLike[str], groups: Iterable[str]) -> dict[str, xr.Dataset | None]:
    """Several groups of the store in one read, loaded into memory; None for a group that is absent
    or holds nothing.

    Parameters
    ----------
    path
        Store file (netCDF4).
    groups
        Group paths, e.g. ``GROUPS.values()``.

    Returns
    -------
    dict
        Group path (as given) -> its Dataset (variables and attributes, not its parents'), or None.

    Raises
    ------
    StoreError
        If there is no store at ``path`` or it cannot be read.
    """

    def take(tree: xr.DataTree) -> dict[str, xr.Dataset | None]:
        out: dict[str, xr.Dataset | None] = {}
        for g in groups:
            try:
                ds = tree[_normalize_group(g)].to_dataset(inherit=False)
            except KeyError:
                out[g] = None
                continue
            out[g] = ds.load() if (ds.data_vars or ds.coords) else None
        return out

    return _with_tree(path, take)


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
