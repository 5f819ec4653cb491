"""A session folder -> force curves (aligned to the RH log), the RH log, the rejected files.

:func:`read_session` reads and never opens the store (:func:`afmpipe.pipeline.ingest` writes what it
returns). Files are taken in sorted order of their path relative to the session folder, curves in
file order, so the same inputs give the same Dataset. Reading is incremental: curves already read
(``reuse``, the store's force curves) are taken over for every file whose sha256 they hold, when
they were read with the same manifest settings.
"""

from __future__ import annotations

import errno
import glob as globmod
import json
import os
import stat
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .align import align, alignment_warnings
from .core.console import progress_iter
from .core.errors import AfmpipeError, FormatError
from .core.store import sha256_file
from .curves import select_curves
from .io import concat_curves, empty_curves, read_curves
from .io.rhlog import read_rh_logs
from .manifest import MANIFEST_NAME, FileGroup, Session, check_globs, read_manifest
from .run_warnings import RunWarnings

__all__ = ["IngestResult", "read_session", "session_files"]

_ALIGNED = ("rh", "temperature", "rh_spread", "plateau", "quality")


@dataclass
class IngestResult:
    """What a session yields.

    Attributes
    ----------
    curves
        Force-curve Dataset (:mod:`afmpipe.curves` schema) aligned to the RH log.
    rh_log
        The merged, cleaned RH log with per-sample ``plateau``.
    rejected
        Dataset with dim ``rejected``: ``file``, ``kind``, ``reason`` (one line each).
    warnings
        Non-fatal notes of the run (unusual values used as given, curves without RH and why, an
        ambiguous date left unset...), grouped by message (:class:`~afmpipe.run_warnings.RunWarnings`).
    inputs
        Relative path -> sha256 of every input file (curves and logs, rejected ones too).
    reused
        Relative paths whose curves came from the store instead of being re-read.
    """

    curves: xr.Dataset
    rh_log: xr.Dataset
    rejected: xr.Dataset
    warnings: RunWarnings = field(default_factory=RunWarnings)
    inputs: dict[str, str] = field(default_factory=dict)
    reused: list[str] = field(default_factory=list)

    @property
    def n_rejected(self) -> int:
        """Number of rejected files."""
        return int(self.rejected.sizes.get("rejected", 0))

    @property
    def n_curves(self) -> int:
        """Number of curves."""
        return int(self.curves.sizes.get("curve", 0))

    @property
    def n_files(self) -> int:
        """Number of files the curves came from."""
        return len(set(self.curves["file"].values.tolist())) if self.n_curves else 0

    @property
    def n_flagged(self) -> int:
        """Number of curves with any quality bit set."""
        return int((self.curves["quality"].values != 0).sum()) if self.n_curves else 0


_Files = list[tuple[str, Path, FileGroup]]


def session_files(session: Session) -> tuple[_Files, _Files]:
    """Curve files and RH-log files of a session: ``(relative path, path, group)``, sorted by path.

    A file matched by several groups belongs to the first; a file matched as an RH log is never a curve
    file; the manifest itself is neither. Globs are matched inside the session folder (whatever
    characters its own name holds).

    Raises
    ------
    ManifestError
        For a glob that matches no file (:func:`afmpipe.manifest.check_globs`): a typo in a glob
        would otherwise give a run without those files, replacing what the store held.
    """
    root = Path(session.root)
    counts: dict[tuple[str, int], int] = {}

    def match(kind: str, groups: Iterable[FileGroup]) -> dict[str, tuple[Path, FileGroup]]:
        out: dict[str, tuple[Path, FileGroup]] = {}
        for i, g in enumerate(groups):
            n = 0
            for rel in sorted(globmod.glob(g.glob, root_dir=root, recursive=True)):
                path = root / rel
                if path.name == MANIFEST_NAME or (path.is_dir() and "." not in Path(g.glob).name):
                    continue  # a folder matched by a bare wildcard ("curves/*") was not asked for
                n += 1
                out.setdefault(Path(rel).as_posix(), (path, g))
            counts[(kind, i)] = n
        return out

    logs = match("rh_logs", session.rh_logs)
    curves = {k: v for k, v in match("curves", session.curves).items() if k not in logs}
    check_globs(session, lambda kind, i: counts.get((kind, i), 0))
    return ([(k, *curves[k]) for k in sorted(curves)], [(k, *logs[k]) for k in sorted(logs)])


def _not_regular(path: Path) -> str | None:
    """Why a matched path is not a file to read (None for a regular file); never opens it (a FIFO blocks)."""
    try:
        st = path.stat()
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "a symbolic link loop, not a file"
        if path.is_symlink():
            return f"a dangling symbolic link (to {os.readlink(path)!r}), not a file"
        return f"cannot be read ({exc.strerror})"
    if stat.S_ISREG(st.st_mode):
        return None
    if stat.S_ISDIR(st.st_mode):
        return "a directory, not a file"
    return "not a regular file (a pipe, socket or device)"


def _settings_fingerprint(session: Session) -> str:
    """What else than the bytes decides a file's curves: calibration and the curve groups' settings."""
    groups = [
        {"glob": g.glob, "format": g.format, "timezone": g.timezone, "clock_offset": g.clock_offset,
         "columns": dict(g.columns), "options": {k: str(v) for k, v in dict(g.options).items()}}
        for g in session.curves
    ]
    probe = {"k": session.probe.spring_constant, "s": session.probe.deflection_sensitivity,
             "mode": session.probe.calibration}
    return json.dumps({"groups": groups, "probe": probe}, sort_keys=True, default=str)


def _rejected_dataset(rows: list[tuple[str, str, str]]) -> xr.Dataset:
    files = np.array([r[0] for r in rows], dtype=object)
    kinds = np.array([r[1] for r in rows], dtype=object)
    reasons = np.array([r[2] for r in rows], dtype=object)
    return xr.Dataset(
        {
            "file": ("rejected", files, {"long_name": "file relative to the session folder"}),
            "kind": ("rejected", kinds, {"long_name": "error kind"}),
            "reason": ("rejected", reasons, {"long_name": "what is wrong and what to do"}),
        }
    )


def _split_by_file(ds: xr.Dataset) -> dict[str, xr.Dataset]:
    """Stored force curves -> sha256 -> that file's curves (alignment variables dropped)."""
    if ds is None or ds.sizes.get("curve", 0) == 0 or "file_sha256" not in ds:
        return {}
    ds = ds.drop_vars([v for v in _ALIGNED if v in ds])
    sha = ds["file_sha256"].values.astype(str)
    files = ds["file"].values.astype(str) if "file" in ds else None
    out = {}
    for s in np.unique(sha):
        idx = np.flatnonzero(sha == s)
        if files is not None:  # files with identical bytes: one copy's curves, else each reuse doubles them
            idx = idx[files[idx] == files[idx[0]]]
        out[s] = select_curves(ds, idx)
    return out


class _Rejections:
    """The rejected files of one read: one row each, the caller told as it happens, ``strict`` stops."""

    def __init__(self, on_reject: Callable[[AfmpipeError | str], None] | None, strict: bool) -> None:
        self.rows: list[tuple[str, str, str]] = []
        self.on_reject = on_reject
        self.strict = strict

    def add(self, rel: str, exc: AfmpipeError) -> None:
        if exc.path is None:
            exc.path = rel
        self.rows.append((rel, exc.kind, exc.one_line()))
        if self.on_reject is not None:
            self.on_reject(exc)
        if self.strict:
            raise exc

    def dataset(self) -> xr.Dataset:
        return _rejected_dataset(sorted(self.rows, key=lambda r: r[0]))


def _not_a_file(rel: str, why: str) -> FormatError:
    return FormatError(why, path=rel, hint="remove it, or narrow the glob in session.toml")


@dataclass
class _CurveRead:
    """What reading the curve files gave: their curves, their sha256, the ones taken over, warnings."""

    curves: xr.Dataset
    inputs: dict[str, str] = field(default_factory=dict)
    reused: list[str] = field(default_factory=list)
    warnings: RunWarnings = field(default_factory=RunWarnings)


def _curve_notes(ds: xr.Dataset, rel: str, warnings: RunWarnings) -> None:
    """The warnings a reader left in its curves' metadata (``warning``, ``warnings``), per file."""
    if "metadata" not in ds:
        return
    for m in np.unique(ds["metadata"].values.astype(str)):
        try:
            meta = json.loads(m) if m else {}
        except ValueError:
            continue
        notes = meta.get("warnings") or []
        if meta.get("warning"):
            notes = [meta["warning"], *notes]
        for note in notes:
            warnings.add(str(note), rel)


def _read_one(rel: str, path: Path, group: FileGroup, sess: Session,
              stored_shas: frozenset[str]) -> tuple[str, str | None, xr.Dataset | AfmpipeError | None]:
    """One curve file: ``(rel, sha256 or None, its curves | its error | None to take it from the store)``.
    Runs in a Dask worker too (no shared state)."""
    why = _not_regular(path)
    if why is not None:
        return rel, None, _not_a_file(rel, why)
    try:
        sha = sha256_file(path)
    except OSError as exc:
        return rel, None, FormatError(f"cannot read the file ({exc.strerror})", path=rel)
    if sha in stored_shas:
        return rel, sha, None
    try:
        return rel, sha, read_curves(path, group, sess, relpath=rel)
    except AfmpipeError as exc:
        exc.path = rel if exc.path in (None, str(path)) else exc.path.replace(str(path), rel)
        return rel, sha, exc


def _read_chunk(chunk: list[tuple[str, Path, FileGroup]], sess: Session, stored_shas: frozenset[str]):
    """:func:`_read_one` over a chunk of files (one Dask task)."""
    return [_read_one(rel, path, group, sess, stored_shas) for rel, path, group in chunk]


def _read_results(files: _Files, sess: Session, stored_shas: frozenset[str], progress: bool | None,
                  scheduler: Any | None, files_per_chunk: int):
    """:func:`_read_one` of every file, in file order: serially, or in chunks of files on Dask."""
    if scheduler is None:
        for rel, path, group in progress_iter(files, progress, desc="curves", unit="file"):
            yield _read_one(rel, path, group, sess, stored_shas)
        return
    from .core.cluster import dask_client

    chunks = [list(files[i:i + files_per_chunk]) for i in range(0, len(files), files_per_chunk)]
    with dask_client(scheduler) as client:
        futures = [client.submit(_read_chunk, c, sess, stored_shas, pure=False) for c in chunks]
        for fut in futures:  # in order: the same Dataset as the serial read
            yield from fut.result()


def _read_curve_files(
    files: _Files,
    sess: Session,
    stored: dict[str, xr.Dataset],
    rejects: _Rejections,
    progress: bool | None,
    scheduler: Any | None = None,
    files_per_chunk: int = 16,
) -> _CurveRead:
    """Every curve file, read or taken over from ``stored`` (sha256 -> curves), in file order; with
    ``scheduler``, read in chunks of ``files_per_chunk`` files across the Dask cluster's workers."""
    out = _CurveRead(curves=empty_curves())
    parts: list[xr.Dataset] = []
    for rel, sha, got in _read_results(files, sess, frozenset(stored), progress, scheduler, files_per_chunk):
        if sha is not None:
            out.inputs[rel] = sha
        if isinstance(got, AfmpipeError):
            rejects.add(rel, got)
            continue
        if got is None:
            part = stored[sha].copy()
            part["file"] = ("curve", np.full(part.sizes["curve"], rel, dtype=object))
            out.reused.append(rel)
        else:
            part = got
        _curve_notes(part, rel, out.warnings)
        parts.append(part)
    if parts:
        curves = concat_curves(parts)
        if curves.sizes.get("curve", 0):
            order = np.lexsort((curves["index_in_file"].values, curves["file"].values.astype(str)))
            if (order != np.arange(order.size)).any():
                curves = select_curves(curves, order)
        out.curves = curves
    return out


def _read_log_files(files: _Files, rejects: _Rejections, inputs: dict[str, str],
                    warnings: RunWarnings) -> xr.Dataset:
    """The RH logs merged into one (:func:`afmpipe.io.rhlog.read_rh_logs`); their sha256 go to ``inputs``,
    their readers' notes to ``warnings``."""
    for rel, path, _ in files:
        why = _not_regular(path)
        if why is not None:
            rejects.add(rel, _not_a_file(rel, why))
    files = [f for f in files if _not_regular(f[1]) is None]
    for rel, path, _ in files:
        try:
            inputs[rel] = sha256_file(path)
        except OSError:
            pass
    rh_log, rh_rejected = read_rh_logs([(p, g) for _, p, g in files], names=[r for r, _, _ in files])
    for rel, exc in rh_rejected:
        exc.path = rel
        rejects.add(rel, exc)
    for rel, note in rh_log.attrs.pop("file_warnings", []):
        warnings.add(note, rel)
    return rh_log


def read_session(
    session: str | Path | Session,
    *,
    strict: bool = False,
    reuse: xr.Dataset | None = None,
    reuse_fingerprint: str | None = None,
    on_reject: Callable[[AfmpipeError | str], None] | None = None,
    progress: bool | None = None,
    scheduler: Any | None = None,
) -> IngestResult:
    """Read a session: every curve file and RH log, aligned to each other.

    Parameters
    ----------
    session
        The session folder, its ``session.toml``, or a :class:`~afmpipe.manifest.Session`.
    strict
        Stop at the first rejected file (raise its error) instead of going on.
    reuse
        Force curves already ingested (the store's ``force_curves``): files whose sha256 appears there
        are taken from it instead of being read, if ``reuse_fingerprint`` matches this session's settings.
    reuse_fingerprint
        The settings fingerprint ``reuse`` was read with (the ``ingest_settings`` attribute this
        function puts on its curves); None accepts ``reuse`` as it is.
    on_reject
        Called with each rejected file's error as it happens (the CLI prints it).
    progress
        Show a progress bar (default: when stderr is a terminal).
    scheduler
        Read the curve files in chunks across a Dask cluster (``"local:N"``, an address or a
        ``distributed.Client``); the result is the serial one (files gathered back in order).

    Returns
    -------
    IngestResult

    Raises
    ------
    ManifestError
        If the manifest is missing or malformed, or a glob matches no file (before any file is read).
    AfmpipeError
        With ``strict``, the first file's error.
    """
    sess = session if isinstance(session, Session) else read_manifest(session)
    curve_files, log_files = session_files(sess)  # a glob matching nothing stops here
    fingerprint = _settings_fingerprint(sess)
    stored = {}
    if reuse is not None and (reuse_fingerprint is None or reuse_fingerprint == fingerprint):
        stored = _split_by_file(reuse)
    warnings = RunWarnings()
    for note in sess.warnings:
        warnings.add(note, MANIFEST_NAME)
    if not sess.rh_logs:
        warnings.add("the manifest has no [[rh_logs]]: every curve is flagged no_rh", MANIFEST_NAME)
    rejects = _Rejections(on_reject, strict)
    read = _read_curve_files(curve_files, sess, stored, rejects, progress, scheduler)
    warnings.extend(read.warnings)
    inputs = read.inputs
    rh_log = _read_log_files(log_files, rejects, inputs, warnings)
    curves, rh_log = align(read.curves, rh_log, sess.alignment)
    for message, file, detail in alignment_warnings(curves, rh_log):
        warnings.add(message, file, detail)
    curves.attrs["ingest_settings"] = fingerprint
    curves.attrs["session"] = sess.name
    return IngestResult(curves=curves, rh_log=rh_log, rejected=rejects.dataset(),
                        warnings=warnings, inputs=inputs, reused=read.reused)
