"""The store verbs ``ingest``, ``extract``, ``fit``, ``report`` and ``run``: the CLI's subcommands.

Each verb reads what it needs from a session folder or the store, calls the Dataset-level steps
(:func:`~afmpipe.session.read_session`, :func:`~afmpipe.pulloff.extract_pulloff`,
:func:`~afmpipe.humidity.fit_rh_law`, the report), which never open the store, and writes the groups
it owns (:data:`afmpipe.core.store.GROUPS`) with their provenance. The settings a step records are
assembled by one function, :func:`step_record`, so ``run`` records what the separate steps record.
Every read-modify-write holds the store's lock, so no other writer comes in between.

Which curves the humidity law uses is one quality policy (:mod:`afmpipe.quality`): ``extract`` and
``run`` write its verdict with the curves (``usable``, ``excluded_reason``) and ``fit`` fits exactly
those (and rewrites the verdict where its policy differs). The policy comes from, in order of
precedence: the options (``exclude_flags``, ``include_transitions``), the session's manifest
(``[quality]``, ``[[exclude]]``), the policy the store recorded, the default.

``run`` computes every quasi-static group first and writes them together, so a run that fails or
is killed at any point leaves the previous store exactly as it was. Every fault of the run itself
(the manifest, a glob that matches nothing, a store path that is not an afmpipe store, a report
folder that is a file) is found before any input file is read, and nothing is written.

With ``scheduler`` the curve files are read, and the pull-off forces extracted, on a Dask cluster in
chunks of whole files; the result is identical to the serial one because reading is per file and the
extraction per curve, and the chunks are gathered back in order. One writer (this process) writes the
store.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from .core import materials
from .core.errors import AfmpipeError, StoreError
from .core.store import (
    DEFAULT_STORE,
    GROUPS,
    PROVENANCE_KEYS,
    SESSIONS_GROUP,
    check_session_name,
    check_writable,
    group_paths,
    migration_moves,
    parse_provenance,
    provenance,
    read_group,
    resolve_session,
    session_groups,
    store_lock,
    write_groups,
)
from .curves import QUALITY_FLAGS, as_ragged, select_curves
from .humidity import RHLawResult, fit_kwargs_from_parameters, fit_kwargs_from_session, fit_rh_law
from .manifest import Session, read_manifest
from .pulloff import (
    DEFAULT_EVENT_FRACTION,
    DEFAULT_EVENT_SIGMA,
    DEFAULT_METHOD,
    DEFAULT_MIN_SNR,
    extract_pulloff,
)
from .quality import POLICY_ATTR, QualityPolicy, apply_policy
from .session import IngestResult, read_session

__all__ = [
    "ingest",
    "extract",
    "fit",
    "report",
    "run",
    "ExtractResult",
    "FitResult",
    "ReportResult",
    "RunResult",
    "step_record",
    "stored_force_curves",
    "store_groups",
    "SessionExistsError",
    "check_same_session",
    "session_index_row",
    "extract_pulloff_chunked",
    "default_report_dir",
    "DEFAULT_STORE",
]

#: The pull-off settings recorded beside the method (attributes of ``extract_pulloff``'s result).
PULLOFF_SETTINGS = ("min_snr", "event_fraction", "event_sigma")


# --------------------------------------------------------------------------------------- records
def _recordable(value: Any) -> Any:
    """A setting as the store records it (a liquid by name), or None for one it does not record."""
    if isinstance(value, materials.Liquid):
        return value.name
    if isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)) and all(isinstance(v, (bool, int, float, str)) for v in value):
        return list(value)
    return None


def step_record(session: Mapping[str, Any] | None = None, **settings: Any) -> dict[str, Any]:
    """The ``parameters`` provenance of a step's groups: the session's parameters, then its settings.

    Parameters
    ----------
    session
        The session's parameters (:meth:`afmpipe.manifest.Session.parameters`, or those recorded
        with the step's input group).
    **settings
        The step's settings. A liquid is recorded by its name; None and values that are not plain
        numbers, strings or lists of them (data arrays) are left out.

    Returns
    -------
    dict

    Examples
    --------
    >>> step_record({"temperature_K": 293.15}, pulloff_method="fit", min_snr=5.0, rh=None)
    {'temperature_K': 293.15, 'pulloff_method': 'fit', 'min_snr': 5.0}
    """
    record = dict(session or {})
    for key, value in settings.items():
        value = _recordable(value)
        if value is not None:
            record[key] = value
    return record


def _pulloff_settings(curves: xr.Dataset) -> dict[str, Any]:
    """The settings ``extract_pulloff`` put on its result, as recorded with the curves."""
    out = {"pulloff_method": curves.attrs.get("pulloff_method", DEFAULT_METHOD)}
    out.update({k: curves.attrs[k] for k in PULLOFF_SETTINGS if k in curves.attrs})
    return out


def _recorded_policy(parameters: Mapping[str, Any] | None, curves: xr.Dataset | None = None) -> QualityPolicy:
    """The quality policy a store recorded: the one the curves' verdict came from, else the session's
    (in the ``parameters`` record), else the default."""
    recorded = None if curves is None else QualityPolicy.from_json(curves.attrs.get(POLICY_ATTR))
    return recorded or QualityPolicy.from_json((parameters or {}).get("quality_policy")) or QualityPolicy()


def _verdict_changed(curves: xr.Dataset, marked: xr.Dataset) -> bool:
    """Whether ``marked`` (the curves with a policy's verdict) differs from the verdict ``curves`` hold."""
    if "usable" not in curves or curves.attrs.get(POLICY_ATTR) != marked.attrs[POLICY_ATTR]:
        return True
    return not np.array_equal(curves["usable"].values, marked["usable"].values)


def _given(options: Mapping[str, Any] | None) -> dict[str, Any]:
    """The options that were given (None means "not given": the library's default applies)."""
    return {k: v for k, v in (options or {}).items() if v is not None}


def _session(session: str | Path | Session) -> Session:
    return session if isinstance(session, Session) else read_manifest(session)


# ----------------------------------------------------------------------------------------- ingest
def _encode_curves(ds: xr.Dataset) -> xr.Dataset:
    """Compression and chunking of the force curves (the ragged sample axis) for the store."""
    ds = as_ragged(ds).copy()
    # curves taken over from the store carry the provenance of the run that read them: this write's
    # provenance (inputs, parameters, time) is the one that holds for the group written now
    ds.attrs = {k: v for k, v in ds.attrs.items() if k not in PROVENANCE_KEYS}
    n_sample = ds.sizes.get("sample", 0)
    for var in ds.data_vars.values():
        if var.dims == ("sample",) and n_sample:
            var.encoding.update({"zlib": True, "complevel": 4, "shuffle": True,
                                 "chunksizes": (min(n_sample, 1 << 18),)})
    return ds


def _stored_part(store: Path, prefix: str, part: str) -> xr.Dataset | None:
    """One part of a stored session (None when absent)."""
    path = f"{prefix}/{part}"
    return read_group(store, path) if path in group_paths(store) else None


def _row_from(name: str, parameters: Mapping[str, Any] | None, law: xr.Dataset | None = None,
              curves: xr.Dataset | None = None) -> Callable[[Mapping[str, xr.Dataset]], dict[str, Any]]:
    """The index row of a write: from the parts written, else the stored ``law``/``curves`` given."""
    def row(parts: Mapping[str, xr.Dataset]) -> dict[str, Any]:
        return session_index_row(name, parameters, parts.get("curves", curves), parts.get("rh_law", law),
                                 provenance()["written_utc"])
    return row


class SessionExistsError(StoreError):
    """The store already holds a session of this name, read from other inputs."""

    kind = "session-exists"


def _stored_prefix(store: Path, name: str) -> str | None:
    """The group holding session ``name``'s parts in the store, or None when it holds no such session."""
    if not store.exists() or check_writable(store).kind not in ("store", "legacy"):
        return None
    try:
        return resolve_session(store, name)[1]
    except StoreError as exc:
        if exc.key == "--session" or "holds no" in exc.message:
            return None
        raise


def check_same_session(store: str | Path, name: str, inputs: Mapping[str, str], *,
                       replace: bool = False) -> None:
    """Refuse a run that would replace a stored session of the same name read from other inputs.

    A run of a stored session may add files (only their curves are added) or leave some out (their
    curves leave the session); a stored file whose sha256 differs under the same name, or a run that
    shares no file with the stored session, means other data under the same name: refused unless
    ``replace``.

    Raises
    ------
    SessionExistsError
        Naming the session, a file that differs, and ``--replace``.
    """
    store = Path(store)
    prefix = _stored_prefix(store, name)
    if prefix is None or replace:
        return
    from .core.store import group_attrs

    stored = parse_provenance(group_attrs(store, f"{prefix}/force_curves"))["inputs_sha256"] or {}
    differ = sorted(f for f, sha in stored.items() if f in inputs and inputs[f] != sha)
    disjoint = bool(stored) and not set(stored.values()) & set(inputs.values())
    if differ or disjoint:
        why = (f"{len(differ)} file(s) differ, e.g. {differ[0]}" if differ
               else "none of its files is among this run's")
        raise SessionExistsError(
            f"the store already holds session {name!r} from other inputs ({why}); nothing was written",
            path=store, key="--replace",
            hint=f"give --replace to replace session {name!r} (other sessions are kept), or give this "
                 "session another [session] name in session.toml")


def stored_force_curves(store: str | Path,
                        session: str | None = None) -> tuple[xr.Dataset | None, str | None]:
    """A stored session's ``force_curves`` and the settings fingerprint they were read with, for reuse.

    Returns ``(None, None)`` when there is no store, no such session or group, or the group predates
    fingerprints.

    Raises
    ------
    StoreError
        If the store exists but cannot be read.
    """
    store = Path(store)
    prefix = _stored_prefix(store, session) if session is not None else None
    if session is not None and prefix is None:
        return None, None
    if not store.exists():
        return None, None
    try:
        reuse = read_group(store, f"{prefix}/force_curves" if prefix else GROUPS["force_curves"])
    except StoreError as exc:
        if "no group" in exc.message or "holds no" in exc.message:
            return None, None
        raise
    fingerprint = reuse.attrs.get("ingest_settings")
    return (as_ragged(reuse), fingerprint) if fingerprint is not None else (None, None)


def store_groups(result: IngestResult, session: str | None = None) -> dict[str, xr.Dataset]:
    """The ingest's store groups (force curves compressed, the rejected files, the run's warnings),
    keyed by their paths in ``session`` (:func:`~afmpipe.core.store.session_groups`; default: the
    session the curves name), ready for ``write_groups``."""
    rejected = result.rejected
    if rejected.sizes.get("rejected", 0) == 0:
        rejected = xr.Dataset({"file": ("rejected", np.array([], dtype=str)),
                               "kind": ("rejected", np.array([], dtype=str)),
                               "reason": ("rejected", np.array([], dtype=str))})
    rejected = rejected.copy()
    rejected.attrs["n_rejected"] = result.n_rejected
    paths = session_groups(session if session is not None else result.curves.attrs.get("session", "session"))
    return {
        paths["force_curves"]: _encode_curves(result.curves),
        paths["rh_log"]: result.rh_log,
        paths["rejected"]: rejected,
        paths["warnings"]: result.warnings.to_dataset(),
    }


# ------------------------------------------------------------------------------- the study's index
#: The columns of the study's ``sessions`` index taken from the session's parameters: name -> (parameter,
#: is a number). Their long names and units are in the store's one table (``core/cf.py``).
_INDEX = {
    "probe_material": ("probe_material", False),
    "probe_diameter": ("probe_diameter_m", True),
    "sample_material": ("sample_material", False),
    "roughness_rms": ("roughness_rms_m", True),
    "temperature": ("temperature_K", True),
    "liquid": ("liquid", False),
}


def session_index_row(name: str, parameters: Mapping[str, Any] | None, curves: xr.Dataset | None,
                      law: xr.Dataset | None, written_utc: str) -> dict[str, Any]:
    """One row of the study's ``sessions`` index (``/quasi_static/sessions``).

    Parameters
    ----------
    name
        The session.
    parameters
        The session's parameters (:meth:`~afmpipe.manifest.Session.parameters`, or as recorded).
    curves, law
        Its ``curves`` and ``rh_law`` groups (None where absent).
    written_utc
        When the session was written.
    """
    params = parameters or {}
    row: dict[str, Any] = {"session": name}
    for col, (key, number) in _INDEX.items():
        value = params.get(key)
        row[col] = (float(value) if value is not None else np.nan) if number else \
            (str(value) if value is not None else "")
    row["n_curves"] = int(curves.sizes.get("curve", 0)) if curves is not None else 0
    row["n_usable"] = int(curves["usable"].values.sum()) if curves is not None and "usable" in curves else 0
    for key in ("rh_c_fit", "rh_c_ci_low", "rh_c_ci_high", "rh_c_kelvin"):
        row[key] = float(law[key].values) if law is not None and key in law else np.nan
    row["model"] = str(law.attrs.get("model", "")) if law is not None else ""
    row["written_utc"] = written_utc
    return row


def _index_dataset(rows: list[dict[str, Any]]) -> xr.Dataset:
    """The ``sessions`` index from its rows (sorted by session name)."""
    rows = sorted(rows, key=lambda r: r["session"])
    names = [str(r["session"]) for r in rows]
    ds = xr.Dataset(coords={"session": ("session", np.array(names, dtype=object))})
    for col in [k for k in (rows[0] if rows else {}) if k != "session"]:
        values = [r.get(col) for r in rows]
        if isinstance(values[0], str):
            values = np.array([str(v) for v in values], dtype=object)
        ds[col] = ("session", np.array(values))  # long_name and units: core/cf.py, at write
    ds.attrs["long_name"] = "the sessions of the study, one row each"
    ds.attrs["parameters"] = ds.attrs["inputs_sha256"] = "{}"  # each session's own are in its groups
    return ds


def _index_rows(store: Path) -> list[dict[str, Any]]:
    """The rows of the stored ``sessions`` index (none when absent)."""
    if not store.exists() or SESSIONS_GROUP not in group_paths(store):
        return []
    ds = read_group(store, SESSIONS_GROUP)
    rows = []
    for i, name in enumerate(ds["session"].values.astype(str)):
        row: dict[str, Any] = {"session": name}
        for col in ds.data_vars:
            v = ds[col].values[i]
            row[col] = v.item() if hasattr(v, "item") else v
            if isinstance(row[col], bytes):
                row[col] = row[col].decode()
        rows.append(row)
    return rows


def _legacy_row(store: Path, moves: Mapping[str, str]) -> dict[str, Any] | None:
    """The index row of an old one-session layout being migrated (from its stored groups)."""
    if not moves:
        return None
    name = next(iter(moves.values())).split("/")[2]
    curves = read_group(store, GROUPS["curves"]) if GROUPS["curves"] in moves else None
    law = read_group(store, GROUPS["rh_law"]) if GROUPS["rh_law"] in moves else None
    attrs = curves.attrs if curves is not None else {}
    return session_index_row(name, parse_provenance(attrs)["parameters"], curves, law,
                             str(attrs.get("written_utc", "")))


def _write_session(store: Path, name: str, parts: Mapping[str, xr.Dataset], *,
                   parameters: Mapping[str, Any] | None, inputs: Mapping[str, str] | None,
                   row: Callable[[Mapping[str, xr.Dataset | None]], dict[str, Any]] | None = None,
                   remove_parts: tuple[str, ...] = (), replace: bool = False,
                   overwrite: bool = False, client: Any = None) -> None:
    """Write parts of one session (short name -> Dataset) and its row of the study's index, in one
    atomic write; an old one-session layout is moved under its session's name by the same write, and
    no other session is touched. ``replace`` drops the session's stored parts first."""
    paths = session_groups(name)
    prefix = paths["curves"].rsplit("/", 1)[0]
    writable = store.exists() and check_writable(store, overwrite=overwrite).writable
    moves = migration_moves(store) if writable else {}
    rows = {r["session"]: r for r in _index_rows(store)} if writable else {}
    legacy = _legacy_row(store, moves)
    if legacy is not None:
        rows[legacy["session"]] = legacy
    remove = tuple(paths[p] for p in remove_parts)
    if replace:  # the session's stored parts go, whichever layout holds them
        gone = [a for a, b in moves.items() if b.startswith(prefix + "/")]
        moves = {a: b for a, b in moves.items() if a not in gone}
        remove = (prefix, *gone)
    groups = {paths[part]: ds for part, ds in parts.items()}
    if row is not None:
        rows[name] = row(parts)
    if rows:
        groups[SESSIONS_GROUP] = _index_dataset(list(rows.values()))
    write_groups(store, groups, parameters=parameters, inputs=inputs, remove=remove, moves=moves,
                 overwrite=overwrite, client=client)


def _read_for_store(sess: Session, store: Path, *, strict: bool, on_reject, progress,
                    overwrite: bool = False, replace: bool = False, scheduler: Any = None) -> IngestResult:
    """:func:`read_session`, taking over the curves of files already in the store's session (under its
    lock); the store is checked first (a foreign file is never read as one), and a stored session of
    the same name from other inputs refused (:func:`check_same_session`) before anything is written."""
    check_session_name(sess.name)
    status = check_writable(store, overwrite=overwrite)
    reuse, fingerprint = stored_force_curves(store, sess.name) if status.writable and not replace \
        else (None, None)
    result = read_session(sess, strict=strict, reuse=reuse, reuse_fingerprint=fingerprint,
                          on_reject=on_reject, progress=progress, scheduler=scheduler)
    if status.writable:
        check_same_session(store, sess.name, result.inputs, replace=replace)
    if status.version == 1:  # unmarked, or marked but its padded curves still carried over
        result.warnings.add("the store was written by an older afmpipe (schema 1: padded force curves); this "
                            "write upgrades it", store.name)
    return result


def ingest(
    session: str | Path | Session,
    store: str | Path = DEFAULT_STORE,
    *,
    strict: bool = False,
    on_reject: Callable[[AfmpipeError | str], None] | None = None,
    progress: bool | None = None,
    overwrite: bool = False,
    replace: bool = False,
) -> IngestResult:
    """Read a session and write its curves, RH log, rejected files and warnings to the store, atomically.

    Writes the session's ``force_curves`` (compressed), ``rh_log``, ``rejected`` and ``warnings``
    (:func:`~afmpipe.core.store.session_groups`, the session's name from its manifest) and its row of
    the study's index; other sessions are not touched. Files already in the store's session (same
    sha256, same manifest settings) are reused, not re-read, so adding files to a session adds only
    their curves. Provenance: the session's parameters and every input's sha256.

    Parameters
    ----------
    session
        The session folder, its ``session.toml``, or a :class:`~afmpipe.manifest.Session`.
    store
        The study store (created if absent; other groups are kept).
    strict
        Stop at the first rejected file (nothing is written).
    on_reject
        Called with each rejected file's error as it happens.
    progress
        Progress bar (default: when stderr is a terminal).
    overwrite
        Write over a file at ``store`` that is not an afmpipe store (a backup of it is kept).
    replace
        Replace a stored session of the same name read from other inputs (else refused).

    Returns
    -------
    IngestResult

    Raises
    ------
    ManifestError
        If the manifest is missing or malformed, or a glob matches no file (before any file is read).
    StoreLockedError
        If another writer holds the store (raised before any file is read).
    SessionExistsError
        If the store holds a session of this name from other inputs (nothing is written).
    StoreError
        If the session name cannot name a group, the file at ``store`` is not an afmpipe store (before
        any file is read), or the store cannot be read or written.
    """
    sess = _session(session)
    store = Path(store)
    check_session_name(sess.name)
    with store_lock(store):
        result = _read_for_store(sess, store, strict=strict, on_reject=on_reject, progress=progress,
                                 overwrite=overwrite, replace=replace)
        parts = store_groups(result, sess.name)
        written = provenance()["written_utc"]
        _write_session(store, sess.name, {k.rsplit("/", 1)[-1]: v for k, v in parts.items()},
                       parameters=step_record(sess.parameters()), inputs=result.inputs,
                       row=lambda p: session_index_row(sess.name, sess.parameters(), result.curves, None,
                                                       written),
                       replace=replace, overwrite=overwrite)
    return result


# ---------------------------------------------------------------------------------------- extract
def _file_chunks(curves: xr.Dataset, files_per_chunk: int) -> list[np.ndarray]:
    """Curve indices grouped by whole files, ``files_per_chunk`` files at a time, in order."""
    files = curves["file"].values.astype(str)
    # read_session sorts curves by file, so each file's curves are contiguous
    starts = np.flatnonzero(np.r_[True, files[1:] != files[:-1]])
    bounds = np.r_[starts, files.size]
    chunks = []
    for i in range(0, starts.size, files_per_chunk):
        chunks.append(np.arange(bounds[i], bounds[min(i + files_per_chunk, starts.size)]))
    return chunks


def extract_pulloff_chunked(
    curves: xr.Dataset,
    *,
    method: str = DEFAULT_METHOD,
    scheduler: str | Any,
    files_per_chunk: int = 64,
    **kwargs: Any,
) -> xr.Dataset:
    """:func:`~afmpipe.pulloff.extract_pulloff` on a Dask cluster, in chunks of whole files.

    Parameters
    ----------
    curves
        Aligned force curves (from :func:`~afmpipe.session.read_session`).
    method
        Pull-off method.
    scheduler
        ``"local:N"``, a scheduler address, or a ``distributed.Client`` (see :mod:`afmpipe.core.cluster`).
    files_per_chunk
        Files per task.
    **kwargs
        The other options of :func:`~afmpipe.pulloff.extract_pulloff`.
    """
    from .core.cluster import dask_client

    n = curves.sizes.get("curve", 0)
    if n == 0:
        return extract_pulloff(curves, method=method, **kwargs)
    chunks = _file_chunks(curves, files_per_chunk)
    with dask_client(scheduler) as client:
        futures = []
        for idx in chunks:
            part = select_curves(curves, idx)  # the chunk's curves and only their samples
            futures.append(client.submit(extract_pulloff, part, method=method, pure=False, **kwargs))
        parts = client.gather(futures)
    out = xr.concat(parts, dim="curve", data_vars="all", coords="different", compat="equals",
                    join="outer", combine_attrs="override")
    if "curve" in curves.coords:
        out = out.assign_coords(curve=curves["curve"].values)
    return out


def _n_with_fcrit(curves: xr.Dataset) -> int:
    """Number of curves whose pull-off force is defined (finite)."""
    return int(np.isfinite(curves["f_crit"].values).sum()) if curves.sizes.get("curve", 0) else 0


def _n_usable(curves: xr.Dataset) -> int:
    """Number of curves the quality policy admits (``usable``)."""
    return int(curves["usable"].values.sum()) if "usable" in curves else 0


def _pulloff(curves: xr.Dataset, scheduler: str | Any | None, **options: Any) -> xr.Dataset:
    """The pull-off forces, serially or (with ``scheduler``) on Dask."""
    if scheduler is None:
        return extract_pulloff(curves, **options)
    return extract_pulloff_chunked(curves, scheduler=scheduler, **options)


@dataclass
class ExtractResult:
    """What :func:`extract` wrote.

    Attributes
    ----------
    curves
        The per-curve pull-off forces (the ``curves`` group).
    store
        The store written.
    parameters
        The settings recorded with the group (:func:`step_record`).
    """

    curves: xr.Dataset
    store: Path
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def n_curves(self) -> int:
        """Number of curves."""
        return int(self.curves.sizes.get("curve", 0))

    @property
    def n_with_fcrit(self) -> int:
        """Curves with a pull-off force."""
        return _n_with_fcrit(self.curves)

    @property
    def n_usable(self) -> int:
        """Curves the quality policy admits to the humidity fit."""
        return _n_usable(self.curves)

    def flag_counts(self) -> dict[str, int]:
        """Quality flag -> number of curves carrying it (flags no curve carries left out)."""
        q = self.curves["quality"].values if self.n_curves else np.zeros(0, dtype=np.uint16)
        counts = {name: int(((q & bit) > 0).sum()) for name, bit in QUALITY_FLAGS.items()}
        return {name: n for name, n in counts.items() if n}


def extract(
    store: str | Path = DEFAULT_STORE,
    *,
    method: str = DEFAULT_METHOD,
    min_snr: float = DEFAULT_MIN_SNR,
    event_fraction: float = DEFAULT_EVENT_FRACTION,
    event_sigma: float = DEFAULT_EVENT_SIGMA,
    scheduler: str | Any | None = None,
    exclude_flags: tuple[str, ...] | None = None,
    session: str | None = None,
) -> ExtractResult:
    """Read a session's force curves, extract every pull-off force, write its ``curves`` group.

    Parameters
    ----------
    store
        Store file holding the session's ``force_curves`` (:func:`ingest`).
    method
        Pull-off method (:data:`afmpipe.pulloff.METHODS`).
    min_snr
        S/N below which the ``low_snr`` bit is set.
    event_fraction, event_sigma
        Smallest rupture event counted: a fraction of F_crit and a multiple of the block noise.
    scheduler
        Run the extraction on Dask (``"local:N"``, an address or a ``distributed.Client``).
    exclude_flags
        Quality bits that keep a curve out of the humidity fit (``usable``); None: the session's
        policy as the store recorded it, else :data:`afmpipe.quality.DEFAULT_EXCLUDE_FLAGS`.
    session
        The store's session (default: its only one).

    Returns
    -------
    ExtractResult

    Raises
    ------
    StoreError
        If the store or its ``force_curves`` group is missing.
    """
    store = Path(store)
    with store_lock(store):  # read-modify-write: no other writer in between
        check_writable(store)
        name, prefix = resolve_session(store, session)
        fc = as_ragged(read_group(store, f"{prefix}/force_curves"))
        curves = _pulloff(fc, scheduler, method=method, min_snr=min_snr, event_fraction=event_fraction,
                          event_sigma=event_sigma)
        if "session" in fc.attrs:
            curves.attrs["session"] = fc.attrs["session"]
        prov = parse_provenance(fc.attrs)
        policy = _recorded_policy(prov["parameters"]).replace(exclude_flags=exclude_flags)
        curves = apply_policy(curves, policy)
        params = step_record(prov["parameters"], **_pulloff_settings(curves))
        law = _stored_part(store, prefix, "rh_law")
        _write_session(store, name, {"curves": curves}, parameters=params, inputs=prov["inputs_sha256"] or {},
                       row=_row_from(name, prov["parameters"], law))
    return ExtractResult(curves=curves, store=store, parameters=params)


# -------------------------------------------------------------------------------------------- fit
@dataclass
class FitResult:
    """What :func:`fit` fitted (and wrote).

    Attributes
    ----------
    law
        The fitted humidity law.
    store
        The store read (and written).
    parameters
        The settings recorded with ``rh_law`` (:func:`step_record`), with ``session_values_from``:
        ``"session manifest"``, ``"store parameters"`` or ``"none"``.
    written
        Whether ``rh_law`` was written.
    """

    law: RHLawResult
    store: Path
    parameters: dict[str, Any] = field(default_factory=dict)
    written: bool = True

    def __str__(self) -> str:
        return str(self.law)


def _law_group(law: RHLawResult, record: Mapping[str, Any]) -> xr.Dataset:
    """The ``rh_law`` group, carrying its own settings (not those of the groups written beside it)."""
    ds = law.to_dataset()
    ds.attrs["parameters"] = provenance(record)["parameters"]
    return ds


def fit(
    store: str | Path = DEFAULT_STORE,
    *,
    session: str | Path | Session | None = None,
    write: bool = True,
    exclude_flags: tuple[str, ...] | None = None,
    name: str | None = None,
    **fit_options: Any,
) -> FitResult:
    """Fit the humidity law to the store's ``curves`` and write ``rh_law``.

    Session values (temperature, roughness, diameter, liquid) come from, in order of precedence:
    the explicit options, ``session``, the parameters recorded with the ``curves`` group (the
    session's, written by :func:`ingest`/:func:`run`). So does the quality policy (``exclude_flags``
    and ``include_transitions``; the manifest's ``[quality]`` and ``[[exclude]]``; the policy the
    curves' ``usable`` came from); where it changes the verdict, the ``curves`` group is rewritten
    with it, so ``usable`` always says which curves the written law used.

    Parameters
    ----------
    store
        The store file.
    session
        Optional session (folder, manifest or :class:`~afmpipe.manifest.Session`) for its values.
    write
        Write the result to the store (with provenance).
    exclude_flags
        Quality bits that keep a curve out of the fit (None: see above).
    name
        The store's session to fit (default: ``session``'s name when given and stored, else the store's
        only session).
    **fit_options
        Keyword arguments of :func:`~afmpipe.humidity.fit_rh_law`; None means "not given".

    Returns
    -------
    FitResult

    Raises
    ------
    StoreError
        If the store or its ``curves`` group is missing.
    """
    store = Path(store)
    with store_lock(store) if write else nullcontext():
        if write:
            check_writable(store)
        sess = _session(session) if session is not None else None
        if name is None and sess is not None and _stored_prefix(store, sess.name) is not None:
            name = sess.name
        name, prefix = resolve_session(store, name)
        curves = read_group(store, f"{prefix}/curves")
        prov = parse_provenance(curves.attrs)
        params: dict[str, Any] = fit_kwargs_from_parameters(prov["parameters"])
        source = "store parameters" if params else "none"
        policy = _recorded_policy(prov["parameters"], curves)
        if sess is not None:
            params.update(fit_kwargs_from_session(sess))
            source, policy = "session manifest", sess.quality
        given = _given(fit_options)
        policy = policy.replace(exclude_flags=exclude_flags,
                                include_transitions=given.pop("include_transitions", None))
        params.update(given)
        law = fit_rh_law(curves, **params, **policy.fit_kwargs())
        record = step_record(**params, include_transitions=policy.include_transitions,
                             quality_policy=policy.to_json(), session_values_from=source)
        if write:
            parts = {"rh_law": _law_group(law, record)}
            marked = apply_policy(curves, policy)
            if _verdict_changed(curves, marked):
                parts["curves"] = marked
            _write_session(store, name, parts, parameters=None, inputs=prov["inputs_sha256"] or {},
                           row=_row_from(name, prov["parameters"], curves=curves))
    return FitResult(law=law, store=store, parameters=record, written=write)


# ----------------------------------------------------------------------------------------- report
@dataclass
class ReportResult:
    """What :func:`report` wrote: the HTML file and the folder holding it, the PNGs and the summary."""

    html: Path
    out_dir: Path

    def __str__(self) -> str:
        return str(self.html)


def default_report_dir(store: str | Path) -> Path:
    """Where a store's report goes unless told: ``report/`` beside the store."""
    return Path(store).resolve().parent / "report"


def _write_report(store: Path, out_dir: str | Path | None, title: str | None, session: str | None = None,
                  **options: Any) -> ReportResult:
    from .core.store import read_groups
    from .reporting import render_report

    out = Path(out_dir) if out_dir is not None else default_report_dir(store)
    name, _ = resolve_session(store, session)
    groups = read_groups(store, GROUPS.values(), session=name)
    html = render_report(groups, out, title=title or f"afmpipe report: {name} ({store.name})",
                         source=f"{store} session {name}", **options)
    return ReportResult(html=Path(html), out_dir=out)


def report(
    store: str | Path = DEFAULT_STORE,
    out_dir: str | Path | None = None,
    *,
    title: str | None = None,
    session: str | None = None,
    **options: Any,
) -> ReportResult:
    """Write the report of one session of the store: ``report.html``, its PNGs, ``summary.json``.

    Parameters
    ----------
    store
        The store file.
    out_dir
        Report folder (default: ``report/`` beside the store).
    title
        Report title (default: "afmpipe report: ", the session and the store's file name).
    session
        The session (default: the store's only one; :func:`afmpipe.study.study` reports them all).
    **options
        Passed to :func:`afmpipe.reporting.render_report` (``n_examples``, ``max_rows``).

    Returns
    -------
    ReportResult
    """
    return _write_report(Path(store), out_dir, title, session, **options)


# -------------------------------------------------------------------------------------------- run
@dataclass
class RunResult:
    """What :func:`run` produced.

    Attributes
    ----------
    ingest
        The ingest result (curves, RH log, rejected files, warnings).
    curves
        Per-curve pull-off forces (the ``curves`` group).
    law
        The fitted humidity law, or None when it could not be fitted (see ``law_error``).
    law_error
        Why the law could not be fitted.
    store
        The store written.
    report
        The report's HTML file, or None when no report was asked for.
    """

    ingest: IngestResult
    curves: xr.Dataset
    law: RHLawResult | None
    law_error: str | None
    store: Path
    report: Path | None = None

    @property
    def n_rejected(self) -> int:
        """Number of rejected input files."""
        return self.ingest.n_rejected

    @property
    def n_with_fcrit(self) -> int:
        """Curves with a pull-off force."""
        return _n_with_fcrit(self.curves)

    @property
    def n_usable(self) -> int:
        """Curves the quality policy admits to the humidity fit."""
        return _n_usable(self.curves)


def run(
    session: str | Path | Session,
    store: str | Path = DEFAULT_STORE,
    report_dir: str | Path | None = None,
    *,
    method: str = DEFAULT_METHOD,
    min_snr: float = DEFAULT_MIN_SNR,
    event_fraction: float = DEFAULT_EVENT_FRACTION,
    event_sigma: float = DEFAULT_EVENT_SIGMA,
    exclude_flags: tuple[str, ...] | None = None,
    strict: bool = False,
    scheduler: str | Any | None = None,
    fit_options: Mapping[str, Any] | None = None,
    report: bool = True,
    on_reject: Callable[[AfmpipeError | str], None] | None = None,
    progress: bool | None = None,
    overwrite: bool = False,
    replace: bool = False,
) -> RunResult:
    """Run every quasi-static step on a session and write its groups once, atomically.

    The session's groups go under ``/quasi_static/<name>/`` (the name from its manifest), with its row
    of the study's ``sessions`` index; other sessions and the impact sweeps are not touched. A stored
    session of the same name from other inputs is refused unless ``replace``
    (:func:`check_same_session`); one that only gains files is updated.

    Parameters
    ----------
    session
        The session folder (or its manifest, or a :class:`~afmpipe.manifest.Session`).
    store
        The study store (created if absent; other groups, such as ``/impact/*``, are kept).
    report_dir
        Report folder (default: ``report/`` beside the store).
    method, min_snr, event_fraction, event_sigma
        The pull-off options, as for :func:`extract`.
    exclude_flags
        Quality bits that keep a curve out of the fit (None: the manifest's ``[quality]``, else the
        default); with the manifest's ``[[exclude]]`` and ``include_transitions`` the quality policy.
    strict
        Stop at the first rejected file.
    scheduler
        Read the curve files and extract the pull-off forces on Dask, in chunks of files
        (``"local:N"``, an address or a ``distributed.Client``); the result is the serial one.
    fit_options
        Options of :func:`~afmpipe.humidity.fit_rh_law` (model, loss, f_sat, ...; None means "not
        given"); they override the session's values.
    report
        Write the report.
    on_reject
        Called with each rejected file's error as it happens.
    progress
        Progress bars (default: when stderr is a terminal).
    overwrite
        Write over a file at ``store`` that is not an afmpipe store (a backup of it is kept).
    replace
        Replace a stored session of the same name read from other inputs.

    Returns
    -------
    RunResult

    Raises
    ------
    ManifestError
        If the manifest is missing or malformed, or a glob matches no file (nothing is written).
    StoreLockedError
        If another process is writing the store: raised at once, before any work (nothing is
        written).
    SessionExistsError
        If the store holds a session of this name from other inputs (nothing is written).
    StoreError
        If the session's name cannot name a group, the file at ``store`` is not an afmpipe store, or
        the report folder is a file: raised before any work (nothing is written).
    """
    sess = _session(session)
    check_session_name(sess.name)
    store = Path(store)
    pulloff = {"method": method, "min_snr": min_snr, "event_fraction": event_fraction,
               "event_sigma": event_sigma}
    if report:
        _check_report_dir(Path(report_dir) if report_dir is not None else default_report_dir(store))
    # held for the whole run: a second run on this store is refused before it does any work; one Dask
    # client for the whole run (reading, extraction and, on zarr, the workers' region writes)
    with store_lock(store), _client(scheduler) as scheduler:
        result = _run_locked(sess, store, pulloff=pulloff, strict=strict, scheduler=scheduler,
                             fit_options=fit_options, exclude_flags=exclude_flags, on_reject=on_reject,
                             progress=progress, overwrite=overwrite, replace=replace)
    if report:
        result.report = _write_report(store, report_dir, f"afmpipe report: {sess.name}", sess.name).html
    return result


def _client(scheduler: str | Any | None):
    """A context giving the run's one ``distributed.Client`` (None: serial)."""
    if scheduler is None:
        return nullcontext(None)
    from .core.cluster import dask_client

    return dask_client(scheduler)


def _check_report_dir(out: Path) -> None:
    """A report folder that cannot be one (a file, or under a file) is a fault of the run: found first."""
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                raise StoreError(f"the report folder {'is' if p == out else 'lies under'} a file ({p})",
                                 path=out, key="--report",
                                 hint="give a folder, e.g. --report processed/report")
            return


def _run_locked(sess: Session, store: Path, *, pulloff, strict, scheduler, fit_options, exclude_flags,
                on_reject, progress, overwrite, replace) -> RunResult:
    """The steps of :func:`run` under the store's lock: compute every group, write them once."""
    read = _read_for_store(sess, store, strict=strict, on_reject=on_reject, progress=progress,
                           overwrite=overwrite, replace=replace, scheduler=scheduler)
    fit_kwargs = {**fit_kwargs_from_session(sess), **_given(fit_options)}
    policy = sess.quality.replace(exclude_flags=exclude_flags,
                                  include_transitions=fit_kwargs.pop("include_transitions", None))
    curves = apply_policy(_pulloff(read.curves, scheduler, **pulloff), policy)
    curves.attrs["session"] = sess.name
    parts = {k.rsplit("/", 1)[-1]: v for k, v in store_groups(read, sess.name).items()}
    parts["curves"] = curves

    fit_kwargs["include_transitions"] = policy.include_transitions
    law, law_error = None, None
    remove: tuple[str, ...] = ()
    try:
        law = fit_rh_law(curves, **fit_kwargs, exclude_flags=policy.exclude_flags, exclude=policy.exclude)
    except (AfmpipeError, ValueError) as exc:
        law_error = str(exc)
        remove = ("rh_law",)  # a stale fit of other data must not stay beside these curves
    if law is not None:
        parts["rh_law"] = _law_group(law, step_record(**fit_kwargs, quality_policy=policy.to_json(),
                                                      session_values_from="session manifest"))
    else:
        read.warnings.add(f"the humidity law was not fitted: {law_error}")
        parts["warnings"] = read.warnings.to_dataset()
    # the record `afmpipe extract` gives the curves (rh_law keeps the one `afmpipe fit` gives it)
    params = step_record(sess.parameters(), **_pulloff_settings(curves))
    _write_session(store, sess.name, parts, parameters=params, inputs=read.inputs,
                   row=_row_from(sess.name, sess.parameters()), remove_parts=remove, replace=replace,
                   overwrite=overwrite, client=scheduler)
    return RunResult(ingest=read, curves=curves, law=law, law_error=law_error, store=store)
