"""The study store on zarr (a ``.zarr`` folder, zarr format 3): the same DataTree layout as the netCDF
file, for studies that outgrow one file.

A write touches only the groups it writes: each new group is written whole into a staging folder beside
the store (``<store>.staging/``), then swapped in with one atomic exchange of two directories
(``renameat2(RENAME_EXCHANGE)`` on Linux; elsewhere two renames, between which a reader may find the
group missing for an instant). Before any swap the writer records the planned swaps in a journal
(``<store>.journal.json``, written atomically); a writer killed during the swaps leaves every group
either old or new, and the next writer (or :func:`recover`) finishes the journal. Groups not written
are never read, copied or rewritten, so adding the 11th session costs what adding the first did.

The mark, the schema version and the root's other attributes are the root ``zarr.json``'s attributes,
as for the netCDF store; the lock is the same ``<store>.lock`` (:func:`afmpipe.core.store.store_lock`,
taken by the caller). Metadata is never consolidated (a consolidated copy would go stale when one group
is replaced) and readers open with ``consolidated=False``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import StoreError

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["is_zarr_path", "root_attrs", "group_paths", "group_attrs", "write_groups", "recover",
           "ENGINE_KWARGS", "ZARR_SUFFIX"]

ZARR_SUFFIX = ".zarr"
#: How xarray opens a zarr store here (never the consolidated metadata: groups are replaced one by one).
ENGINE_KWARGS: dict[str, Any] = {"engine": "zarr", "consolidated": False}
_META = "zarr.json"
#: netCDF-only encodings, dropped for zarr (its default codec, zstd, compresses instead).
_NETCDF_ONLY = ("zlib", "complevel", "shuffle", "chunksizes", "contiguous", "fletcher32",
                "least_significant_digit")


def is_zarr_path(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a zarr store: a ``.zarr`` name, or a folder holding a root ``zarr.json``."""
    p = Path(path)
    return p.suffix == ZARR_SUFFIX or (p.is_dir() and (p / _META).is_file())


def _read_meta(directory: Path) -> dict[str, Any] | None:
    try:
        return json.loads((directory / _META).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def root_attrs(path: Path) -> dict[str, Any] | None:
    """The root group's attributes, or None when ``path`` holds no zarr group."""
    meta = _read_meta(path)
    if meta is None or meta.get("node_type") != "group":
        return None
    return dict(meta.get("attributes", {}))


def _walk(path: Path, prefix: str = "") -> list[tuple[str, bool]]:
    """(group path, holds arrays) of every group under ``path`` (metadata files only)."""
    out = []
    try:
        entries = sorted((e for e in os.scandir(path) if e.is_dir() and not e.name.startswith(".")),
                         key=lambda e: e.name)
    except OSError:
        return out
    arrays = False
    for e in entries:
        meta = _read_meta(Path(e.path))
        if meta is None:
            continue
        if meta.get("node_type") == "array":
            arrays = True
        elif meta.get("node_type") == "group":
            out.extend(_walk(Path(e.path), f"{prefix}/{e.name}"))
    if prefix:
        out.insert(0, (prefix, arrays))
    return out


def group_paths(path: Path) -> list[str]:
    """Paths of the groups that hold arrays (only metadata files are read)."""
    recover_readonly(path)
    return sorted(g for g, arrays in _walk(path) if arrays)


def group_attrs(path: Path, group: str) -> dict[str, Any]:
    """One group's attributes (empty for an absent group)."""
    meta = _read_meta(path / group.strip("/"))
    return dict(meta.get("attributes", {})) if meta and meta.get("node_type") == "group" else {}


# ----------------------------------------------------------------------------------------- writing
def _staging_root(path: Path) -> Path:
    return path.with_name(path.name + ".staging")


def _journal(path: Path) -> Path:
    return path.with_name(path.name + ".journal.json")


def _write_json_atomic(target: Path, data: Any) -> None:
    tmp = target.with_name(f".{target.name}.{uuid.uuid4().hex}.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(data, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, target)


def _ensure_group(directory: Path, attrs: Mapping[str, Any] | None = None) -> None:
    """A zarr group at ``directory`` (created with its parents' group metadata where missing)."""
    if _read_meta(directory) is None:
        directory.mkdir(parents=True, exist_ok=True)
        _write_json_atomic(directory / _META, {"zarr_format": 3, "node_type": "group",
                                               "attributes": dict(attrs or {})})


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _libc():
    name = ctypes.util.find_library("c")
    if not name:
        return None
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        return libc if hasattr(libc, "renameat2") else None
    except OSError:
        return None


_LIBC = _libc()


def _exchange(a: Path, b: Path) -> bool:
    """Swap two directories in one atomic step (Linux ``renameat2``); False where unavailable."""
    if _LIBC is None:
        return False
    rc = _LIBC.renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc != 0:
        err = ctypes.get_errno()
        if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: the filesystem cannot; fall back
            return False
        raise OSError(err, os.strerror(err), str(a))
    return True


#: The group attribute naming the write that put a group in place (how a finished swap is recognised).
WRITE_ID_ATTR = "afmpipe_write_id"


def _swap_in(staging: Path, target: Path, write_id: str) -> None:
    """Put the staged group at ``target``, keeping the old group's child groups; the old group's own
    arrays end up in ``staging`` (removed afterwards). Idempotent: once the target carries this write's
    id the swap is done, and a second call only clears the staging folder."""
    if group_attrs(target.parent, target.name).get(WRITE_ID_ATTR) == write_id or not staging.exists():
        shutil.rmtree(staging, ignore_errors=True)
        return
    if target.exists():
        staged = {e.name for e in os.scandir(staging)}
        for e in os.scandir(target):  # the old group's child groups go along to the new one
            meta = _read_meta(Path(e.path)) if e.is_dir() else None
            if meta is not None and meta.get("node_type") == "group" and e.name not in staged:
                os.replace(e.path, staging / e.name)
        if not _exchange(staging, target):
            trash = staging.with_name(staging.name + ".old")
            os.replace(target, trash)
            os.replace(staging, target)
            os.replace(trash, staging)
        shutil.rmtree(staging, ignore_errors=True)
    else:
        _ensure_group(target.parent)
        os.replace(staging, target)


def _remove(path: Path, group: str, staging_root: Path) -> None:
    target = path / group.strip("/")
    if target.exists():
        trash = staging_root / f"removed-{uuid.uuid4().hex}"
        os.replace(target, trash)
        shutil.rmtree(trash, ignore_errors=True)


def _apply(path: Path, ops: list[dict[str, str]]) -> None:
    staging_root = _staging_root(path)
    for op in ops:
        if op["op"] == "move":
            src, dst = path / op["from"].strip("/"), path / op["to"].strip("/")
            if src.exists() and not dst.exists():
                _ensure_group(dst.parent)
                os.replace(src, dst)
        elif op["op"] == "remove":
            _remove(path, op["group"], staging_root)
        elif op["op"] == "replace":
            _swap_in(Path(op["staging"]), path / op["group"].strip("/"), op["id"])
        elif op["op"] == "root":
            _write_json_atomic(path / _META, {"zarr_format": 3, "node_type": "group",
                                              "attributes": op["attributes"]})


def recover(path: Path) -> None:
    """Finish the journal of a writer that was killed during its swaps (call under the store's lock);
    remove staging folders that no journal names."""
    journal = _journal(path)
    if journal.exists():
        try:
            ops = json.loads(journal.read_text(encoding="utf-8"))["ops"]
        except (OSError, ValueError, KeyError):
            ops = []
        _apply(path, ops)
        journal.unlink(missing_ok=True)
    shutil.rmtree(_staging_root(path), ignore_errors=True)


def recover_readonly(path: Path) -> None:
    """Nothing for a reader to do: the exchange leaves every group whole (only the two-rename fallback
    can leave a group missing, which the next writer restores from the journal)."""


def _prepare_for_zarr(ds: xr.Dataset) -> xr.Dataset:
    """netCDF-only encodings dropped; fixed-width strings as variable-length ones (zarr 3 has a
    specified data type only for the latter)."""
    import xarray as xr

    ds = ds.copy()
    for name in [k for k, v in ds.variables.items() if v.dtype.kind == "U"]:
        var = ds.variables[name]
        new = xr.Variable(var.dims, var.values.astype(object), var.attrs, var.encoding)
        if name in ds.indexes:
            ds = ds.assign_coords({name: new})
        else:
            ds[name] = new
    for var in ds.variables.values():
        var.encoding = {k: v for k, v in var.encoding.items() if k not in _NETCDF_ONLY}
    return ds


#: Samples per zarr chunk (and Dask task) of a group's long axes when Dask workers write it.
REGION_SAMPLES = 1 << 20


def _stage(ds: xr.Dataset, staging: Path, client: Any = None) -> None:
    """Write one group's Dataset as a standalone zarr group (arrays and metadata) at ``staging``; with a
    ``distributed.Client``, a group with a long axis (the force curves' ``sample``) is split into regions
    of :data:`REGION_SAMPLES` that the workers write in parallel, each its own zarr chunks."""
    long = {d: REGION_SAMPLES for d, n in ds.sizes.items() if n > REGION_SAMPLES}
    if client is not None and long:
        ds = ds.copy()
        for name, var in list(ds.data_vars.items()):  # only the long numeric arrays become regions
            if set(var.dims) & set(long) and var.dtype.kind in "fiub":
                ds[name] = var.chunk({d: c for d, c in long.items() if d in var.dims})
        delayed = ds.to_zarr(staging, mode="w", consolidated=False, zarr_format=3, compute=False)
        client.compute(delayed).result()
    else:
        ds.to_zarr(staging, mode="w", consolidated=False, zarr_format=3)
    for root, _, files in os.walk(staging):  # durable before the swap
        for name in files:
            with open(os.path.join(root, name), "rb") as fh:
                os.fsync(fh.fileno())


def write_groups(path: Path, groups: Mapping[str, xr.Dataset], *, root_attributes: Mapping[str, Any],
                 remove: tuple[str, ...] = (), moves: Mapping[str, str] | None = None,
                 client: Any = None) -> None:
    """Write (replace) ``groups`` (already prepared, provenance set), remove and move groups, set the
    root's attributes; every other group is left as it is on disk. Call under the store's lock. With
    ``client`` (a ``distributed.Client``) the workers write the regions of long groups (:func:`_stage`)
    into the staging folder; this process alone swaps them into the store.

    Raises
    ------
    StoreError
        If staging fails (nothing of the store has changed then).
    """
    recover(path)
    staging_root = _staging_root(path)
    staging_root.mkdir(parents=True, exist_ok=True)
    ops: list[dict[str, Any]] = [{"op": "move", "from": a, "to": b} for a, b in (moves or {}).items()]
    ops += [{"op": "remove", "group": g} for g in remove]
    try:
        for g, ds in groups.items():
            write_id = uuid.uuid4().hex
            staging = staging_root / write_id
            _stage(_prepare_for_zarr(ds).assign_attrs({WRITE_ID_ATTR: write_id}), staging, client)
            ops.append({"op": "replace", "group": g, "staging": str(staging), "id": write_id})
    except Exception as exc:
        shutil.rmtree(staging_root, ignore_errors=True)
        raise StoreError(f"writing the store failed ({exc}); the store is unchanged", path=path) from exc
    ops.append({"op": "root", "attributes": _jsonable_attrs(root_attributes)})
    if not path.exists():
        _ensure_group(path, {})
    _write_json_atomic(_journal(path), {"ops": ops})
    _apply(path, ops)
    _journal(path).unlink(missing_ok=True)
    shutil.rmtree(staging_root, ignore_errors=True)


def _jsonable_attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    import numpy as np

    out = {}
    for k, v in attrs.items():
        if isinstance(v, np.generic):
            v = v.item()
        elif isinstance(v, np.ndarray):
            v = v.tolist()
        out[str(k)] = v
    return out
