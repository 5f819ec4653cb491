"""The store's one-writer lock, the same on Linux, macOS and Windows.

A writer holds ``<store>.lock`` through :mod:`filelock` (``flock`` on POSIX, ``LockFileEx`` on
Windows: the operating system releases both when the holding process dies, however it dies), and
names itself in a side file ``<store>.lock.holder`` (``pid N since <UTC time>``), which a refused
writer reads to say who holds the store. The holder is a separate file because a locked byte range
cannot be read by another process on Windows.

Guarantees
----------
* A second writer is refused at once (no waiting) with a
  :class:`~afmpipe.core.errors.StoreLockedError` that names the holder.
* A killed writer never blocks: its lock is released by the OS; the lock and holder files it leaves
  behind are taken over and removed by the next writer.
* Re-entrant within one process (keyed on the pid, so a forked child does not inherit the hold): a
  pipeline holds the lock for its whole run and the writes inside take it again at no cost.
* A normal release removes both files, so no stale lock file is left beside the store.

Importing this module imports nothing platform-specific: :mod:`filelock` is imported on first use.
"""

from __future__ import annotations

import contextlib
import glob
import os
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .errors import StoreError, StoreLockedError

__all__ = ["HOLDER_SUFFIX", "LOCK_SUFFIX", "holder_path", "lock_path", "read_holder", "store_lock"]

#: The lock file's suffix (appended to the store's file name).
LOCK_SUFFIX = ".lock"
#: The holder side file's suffix (appended to the lock file's name).
HOLDER_SUFFIX = ".holder"
#: At most this many characters of a holder file are read (it is one short line).
_HOLDER_MAX_CHARS = 200


@dataclass
class _Hold:
    """One process's hold on one lock: how deep it is nested, and the filelock object."""

    depth: int
    lock: Any


#: Locks this process holds: (pid, resolved lock file) -> its hold.
_HELD: dict[tuple[int, str], _Hold] = {}


def lock_path(store: str | os.PathLike[str]) -> Path:
    """The lock file of the store at ``store``.

    >>> lock_path("processed/store.nc").name
    'store.nc.lock'
    """
    store = Path(store)
    return store.with_name(store.name + LOCK_SUFFIX)


def holder_path(store: str | os.PathLike[str]) -> Path:
    """The side file naming the lock's holder.

    >>> holder_path("processed/store.nc").name
    'store.nc.lock.holder'
    """
    lock = lock_path(store)
    return lock.with_name(lock.name + HOLDER_SUFFIX)


def read_holder(store: str | os.PathLike[str]) -> str:
    """Who holds the store's lock, as its holder file says (``"another process"`` if it says nothing)."""
    try:
        with open(holder_path(store), encoding="utf-8", errors="replace") as fh:
            text = fh.read(_HOLDER_MAX_CHARS).strip()
    except OSError:
        text = ""
    return text or "another process"


def _holder_text() -> str:
    return f"pid {os.getpid()} since {datetime.now(UTC):%Y-%m-%d %H:%M:%SZ}"


def _write_holder(store: Path) -> None:
    """Name this process in the holder file: written beside it, then renamed over it (never half read).

    On Windows a rename over a file another process has open fails; the file is then written in place.
    """
    target = holder_path(store)
    text = _holder_text()
    tmp = target.with_name(f"{target.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, target)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            target.write_text(text, encoding="utf-8")


def _remove_files(store: Path) -> None:
    """Remove the holder file (and any holder's half-written temporary), then the lock file, while
    the lock is still held.

    On POSIX the lock file can go while it is locked (a writer that opened it just before then finds
    its inode unlinked and does not take it); on Windows an open file cannot be removed, and
    :mod:`filelock` removes it right after the release instead.
    """
    holder = holder_path(store)
    leftovers = holder.parent.glob(f"{glob.escape(holder.name)}.*.tmp")  # of holders killed mid-write
    for p in (*leftovers, holder, lock_path(store)):
        with contextlib.suppress(OSError):
            p.unlink(missing_ok=True)


def _acquire(store: Path) -> Any:
    """A new :class:`filelock.FileLock` on the store's lock file, acquired without waiting.

    Raises
    ------
    StoreLockedError
        If another process holds it; the message names the holder.
    StoreError
        If the lock file cannot be created.
    """
    import filelock

    lock = filelock.FileLock(lock_path(store), timeout=0, thread_local=False)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise StoreLockedError(
            f"the store is being written by {read_holder(store)}",
            path=store,
            hint="wait for that run to finish (or stop it), then run again",
        ) from None
    except OSError as exc:
        raise StoreError(
            f"cannot create the store's lock file {lock_path(store).name} ({exc.strerror or exc})",
            path=store,
            hint="choose a --store path in a folder you can write",
        ) from None
    return lock


@contextlib.contextmanager
def store_lock(path: str | os.PathLike[str]) -> Iterator[None]:
    """Hold the store's exclusive writer lock (``<path>.lock``), or raise at once.

    Re-entrant within one process: a pipeline holds it for its whole run (so a second run is
    refused before it does any work) and the writes inside take it again at no cost. On release the
    lock file and its holder file are removed.

    Parameters
    ----------
    path
        The store's path (the lock files are created beside it; its folder is created if absent).

    Raises
    ------
    StoreLockedError
        If another process holds it; the message names that process (``pid N since <UTC>``).
    StoreError
        If the lock file cannot be created (a folder that cannot be written).
    """
    store = Path(path)
    try:
        store.parent.mkdir(parents=True, exist_ok=True)
        key = (os.getpid(), str(lock_path(store).resolve()))  # the pid: a forked child does not own it
    except OSError as exc:
        raise StoreError(f"cannot create the store's lock file {lock_path(store).name} ({exc.strerror})",
                         path=store, hint="choose a --store path in a folder you can write") from None
    held = _HELD.get(key)
    if held is not None:
        held.depth += 1
        try:
            yield
        finally:
            held.depth -= 1
        return
    lock = _acquire(store)
    _HELD[key] = _Hold(1, lock)
    try:
        _write_holder(store)
        yield
    finally:
        del _HELD[key]
        try:
            _remove_files(store)
        finally:
            lock.release()
