"""The reliability suite's fault scenarios, each measured, not assumed.

Every scenario builds its own small synthetic session (:func:`afmpipe.synth.generate_session`) in a
folder it is given, runs afmpipe on it with the fault injected, and returns a :class:`Result`: the
fault, how many runs were made, in how many of them the store came out intact (readable, and either
byte-for-byte the previous store or a complete new one equal to an unfaulted run), how many values
were lost, whether every raw file kept its bytes and mtime, and the details the tests assert on.

Kills are real ``SIGKILL``\\ s: of a forked child at an instrumented point (inside ``read_curves``, the
RH-log reader, the pull-off extraction, the netCDF write, between the write and the rename...) or
after a random delay, and of an ``afmpipe run`` subprocess after a random delay.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from afmpipe.core.store import GROUPS

__all__ = [
    "Result",
    "make_session",
    "snapshot",
    "store_values",
    "diff_values",
    "SCENARIOS",
    "kill_at_points",
    "kill_at_random",
    "kill_cli_at_random",
    "concurrent_runs",
    "same_run_twice",
    "add_files",
    "zip_bomb",
    "markup",
    "malformed_corpus",
    "manifest_faults",
]

PY = sys.executable
REPO = Path(__file__).resolve().parents[2]
#: The quasi-static groups (the store's table of them).
QS = frozenset(GROUPS.values())
N_CURVES, N_SAMPLES = 40, 200


@dataclass
class Result:
    """One scenario's outcome (a row of the report)."""

    fault: str
    runs: int = 0
    intact: int = 0
    lost: int = 0
    raw_unchanged: bool = True
    details: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    outcome: str = ""

    def row(self) -> tuple[str, str, str, str, str]:
        return (self.fault, str(self.runs), self.outcome or "-", f"{self.intact}/{self.runs}", str(self.lost))


# ------------------------------------------------------------------------------------------ helpers
def make_session(root: Path, seed: int = 11, n_curves: int = N_CURVES, **kw: Any) -> Path:
    """A small synthetic session (fast: 200 samples a segment)."""
    from afmpipe.synth import generate_session

    generate_session(root, seed=seed, n_curves=n_curves, n_samples=N_SAMPLES, **kw)
    return root


def extra_files(root: Path, dest: Path, n: int, seed: int = 99) -> list[str]:
    """``n`` more curve files (another seed's), copied into ``dest/curves`` as ``extra_NNNN.txt``."""
    tmp = Path(tempfile.mkdtemp(prefix="extra-"))
    try:
        make_session(tmp, seed=seed, n_curves=max(n, 26))
        names = []
        for i, p in enumerate(sorted((tmp / "curves").glob("*.txt"))[:n]):
            target = dest / "curves" / f"extra_{i:04d}.txt"
            shutil.copy2(p, target)
            names.append(f"curves/{target.name}")
        return names
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def snapshot(root: Path) -> dict[str, tuple[str, int, int]]:
    """Every regular file under ``root``: relative path -> (sha256, st_mtime_ns, size)."""
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            try:
                st = os.stat(p, follow_symlinks=False)
                if not p.is_file() or p.is_symlink():
                    continue
                data = p.read_bytes()
            except OSError:
                continue
            out[p.relative_to(root).as_posix()] = (
                hashlib.sha256(data).hexdigest(),
                st.st_mtime_ns,
                st.st_size,
            )
    return out


def changed_files(before: dict, after: dict) -> list[str]:
    """Files whose bytes, mtime or size differ, or that vanished."""
    return sorted(k for k in before if after.get(k) != before[k])


def store_values(store: Path) -> dict[str, np.ndarray]:
    """Every variable and coordinate of every ``/quasi_static`` group: ``group/name`` -> values."""
    from afmpipe.core.store import list_groups, open_store

    tree = open_store(store)
    out = {}
    for stored in list_groups(tree):
        g = f"/quasi_static/{stored.rsplit('/', 1)[-1]}" if stored.startswith("/quasi_static/") else stored
        if g not in QS:  # a session's groups by their session-less paths (one session per scenario)
            continue
        ds = tree[stored].to_dataset(inherit=False)
        for name, var in ds.variables.items():
            out[f"{g}/{name}"] = var.values
    return out


def _same(a: np.ndarray, b: np.ndarray, rtol: float = 0.0) -> bool:
    if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
        return False
    if a.dtype.kind == "f":
        if rtol:
            return bool(np.allclose(a, b, rtol=rtol, atol=0.0, equal_nan=True))
        return bool(np.array_equal(a, b, equal_nan=True))
    if a.dtype.kind == "O":
        return [str(x) for x in a.ravel()] == [str(x) for x in b.ravel()]
    return bool(np.array_equal(a, b))


def diff_values(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> list[str]:
    """Variables present in ``a`` that are missing from ``b`` or hold other values."""
    return sorted(k for k in a if k not in b or not _same(a[k], b[k]))


def file_sha(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None


def _run(session: Path, store: Path, **kw: Any):
    from afmpipe.pipeline import run

    kw.setdefault("report", False)
    return run(session, store, progress=False, **kw)


def _temporaries(store: Path) -> list[Path]:
    return sorted(store.parent.glob(f".{store.name}.*.tmp"))


def _judge(store: Path, old_sha: str | None, old_vals: dict, new_vals: dict) -> tuple[bool, int, str]:
    """After a killed run: (intact, values lost, outcome) -- intact = the old store byte for byte, or a
    complete new store equal to the unfaulted run."""
    from afmpipe.core.errors import AfmpipeError

    if file_sha(store) == old_sha:
        return True, 0, "old"
    try:
        vals = store_values(store)
    except AfmpipeError as exc:
        return False, len(old_vals), f"unreadable: {exc}"
    if not diff_values(new_vals, vals) and not diff_values(vals, new_vals):
        return True, 0, "new"
    return False, len(diff_values(old_vals, vals)), "mixed"


# ------------------------------------------------------------------------------ killing, instrumented
def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _install(point: str, nth: int, delay: float) -> None:
    """In the child: arrange to SIGKILL ourselves at ``point`` (the ``nth`` call, or ``delay`` s into it)."""
    import xarray as xr

    from afmpipe import pipeline
    from afmpipe import session as ingest
    from afmpipe.core import store

    calls = {"n": 0}

    def at_nth(real: Callable) -> Callable:
        def wrapper(*a, **k):
            calls["n"] += 1
            if calls["n"] >= nth:
                _die()
            return real(*a, **k)

        return wrapper

    def during(real: Callable) -> Callable:
        def wrapper(*a, **k):
            threading.Timer(delay, _die).start()
            return real(*a, **k)

        return wrapper

    if point == "ingest: inside read_curves":
        ingest.read_curves = at_nth(ingest.read_curves)
    elif point == "ingest: inside the RH-log reader":
        nth = 1  # called once per run
        ingest.read_rh_logs = at_nth(ingest.read_rh_logs)
    elif point == "extract: during the pull-off extraction":
        pipeline.extract_pulloff = during(pipeline.extract_pulloff)
    elif point == "fit: during the humidity-law fit":
        pipeline.fit_rh_law = during(pipeline.fit_rh_law)
    elif point == "store: during the netCDF write":  # at the 5th variable xarray hands to netCDF4
        from xarray.backends.netCDF4_ import NetCDF4DataStore

        nth = 5
        NetCDF4DataStore.prepare_variable = at_nth(NetCDF4DataStore.prepare_variable)
    elif point == "store: a moment into the netCDF write":
        xr.DataTree.to_netcdf = during(xr.DataTree.to_netcdf)
    elif point == "store: temporary half-written":
        real = xr.DataTree.to_netcdf

        def half(self, tmp, *a, **k):
            real(self, tmp, *a, **k)
            with open(tmp, "r+b") as fh:
                fh.truncate(os.path.getsize(tmp) // 2)
            _die()

        xr.DataTree.to_netcdf = half
    elif point == "store: written, before the rename":
        store.os.replace = lambda *a, **k: _die()  # store imports os; patch its replace only here
    elif point == "store: renamed, before the directory fsync":
        store._fsync_dir = lambda d: _die()
    else:
        raise ValueError(point)


KILL_POINTS = (
    "ingest: inside read_curves",
    "ingest: inside the RH-log reader",
    "extract: during the pull-off extraction",
    "fit: during the humidity-law fit",
    "store: during the netCDF write",
    "store: a moment into the netCDF write",
    "store: temporary half-written",
    "store: written, before the rename",
    "store: renamed, before the directory fsync",
)


def _forked_run(session: Path, store: Path, setup: Callable[[], None], timeout: float = 120.0) -> int:
    """Run the pipeline in a forked child after ``setup()``; returns its wait status as a signal/exit."""
    pid = os.fork()
    if pid == 0:  # child
        code = 0
        try:
            with (
                open(os.devnull, "w") as null,
                contextlib.redirect_stderr(null),
                contextlib.redirect_stdout(null),
            ):
                setup()
                _run(session, store)
        except BaseException:  # noqa: BLE001 - the child's fate is reported by its exit code
            code = 3
        os._exit(code)
    deadline = time.monotonic() + timeout
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return -999  # hang
        time.sleep(0.01)


@dataclass
class _Stage:
    session: Path
    store: Path
    old_sha: str
    old_vals: dict
    new_vals: dict
    raw: dict


def _stage(work: Path, seed: int = 11) -> _Stage:
    """A session with a store from a first run; then files added (the killed runs have new inputs, so
    old and new stores differ); the values of an unfaulted run on the new inputs."""
    session = make_session(work / "session", seed=seed, n_curves=30)
    store = work / "store.nc"
    _run(session, store)
    old_sha, old_vals = file_sha(store), store_values(store)
    extra_files(work / "session", work / "session", 4)
    ref = work / "reference.nc"
    _run(session, ref)
    new_vals = store_values(ref)
    ref.unlink()
    return _Stage(session, store, old_sha, old_vals, new_vals, snapshot(session))


def kill_at_points(work: Path, points: Iterable[str] = KILL_POINTS) -> Result:
    """SIGKILL at each instrumented point; the previous store must survive (or the new one be whole)."""
    res = Result("SIGKILL at instrumented points")
    st = _stage(work)
    old_bytes = st.store.read_bytes()
    for point in points:
        status = _forked_run(st.session, st.store, lambda p=point: _install(p, nth=3, delay=0.05))
        _after_kill_keep(st, res, point, status, old_bytes)
    # a first run (no previous store) killed in its write: no store appears, not a half one
    first = st.store.with_name("first.nc")
    for point in ("store: temporary half-written", "store: written, before the rename"):
        status = _forked_run(st.session, first, lambda p=point: _install(p, nth=3, delay=0.05))
        res.runs += 1
        res.intact += int(not first.exists())
        res.details.append(
            {
                "point": f"first run, {point}",
                "status": status,
                "outcome": "no store" if not first.exists() else "a store appeared",
                "intact": not first.exists(),
            }
        )
    _finish(st, res)
    return res


def _after_kill_keep(st: _Stage, res: Result, label: str, status: int, old_bytes: bytes) -> None:
    intact, lost, outcome = _judge(st.store, st.old_sha, st.old_vals, st.new_vals)
    if status not in (-signal.SIGKILL, 0):  # the run crashed (3) or hung (-999): a bug, whatever the store
        intact = False
        res.notes.append(f"{label}: the run ended with status {status}, not by the kill")
    res.runs += 1
    res.intact += int(intact)
    res.lost += lost
    res.details.append(
        {
            "point": label,
            "status": status,
            "outcome": outcome,
            "intact": intact,
            "temporaries": len(_temporaries(st.store)),
        }
    )
    if outcome != "old":
        st.store.write_bytes(old_bytes)  # the next kill starts from the previous store again


def _finish(st: _Stage, res: Result) -> None:
    """A normal run after the kills: it works (lock released), clears dead writers' temporaries and
    gives the unfaulted values; the raw files never changed."""
    _run(st.session, st.store)
    vals = store_values(st.store)
    bad = diff_values(st.new_vals, vals)
    res.details.append(
        {
            "point": "clean run after the kills",
            "outcome": "ok" if not bad else f"differs: {bad}",
            "temporaries": len(_temporaries(st.store)),
        }
    )
    res.lost += len(bad)
    changed = changed_files(st.raw, snapshot(st.session))
    res.raw_unchanged = not changed
    if changed:
        res.notes.append(f"raw files changed: {changed}")


def kill_at_random(work: Path, n: int = 6, seed: int = 0) -> Result:
    """SIGKILL of a forked run after a random delay (0 .. the duration of an unfaulted run)."""
    res = Result(f"SIGKILL at {n} random moments (forked run)")
    st = _stage(work, seed=12)
    old_bytes = st.store.read_bytes()
    t0 = time.monotonic()
    status = _forked_run(st.session, st.store, lambda: None)
    duration = time.monotonic() - t0
    if status != 0:
        raise RuntimeError(f"an unfaulted forked run failed ({status})")
    st.store.write_bytes(old_bytes)
    rng = random.Random(seed)
    for _ in range(n):
        delay = rng.uniform(0.0, duration)
        status = _forked_run(st.session, st.store, lambda d=delay: threading.Timer(d, _die).start())
        _after_kill_keep(st, res, f"after {delay:.2f} s of {duration:.2f} s", status, old_bytes)
    _finish(st, res)
    return res


def kill_cli_at_random(work: Path, n: int = 3, seed: int = 1, duration: float | None = None) -> Result:
    """``afmpipe run`` in a subprocess, SIGKILLed after a random delay (0.5 s .. its unfaulted duration,
    measured first unless ``duration`` is given)."""
    res = Result(f"SIGKILL of `afmpipe run` at {n} random moments")
    st = _stage(work, seed=13)
    old_bytes = st.store.read_bytes()
    cmd = [PY, "-m", "afmpipe.cli", "run", str(st.session), "--store", str(st.store), "--no-report"]
    if duration is None:
        t0 = time.monotonic()
        subprocess.run(cmd, capture_output=True, timeout=300, check=False)
        duration = time.monotonic() - t0
        st.store.write_bytes(old_bytes)
    rng = random.Random(seed)
    for _ in range(n):
        delay = rng.uniform(0.5, duration)
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        status = proc.wait(timeout=60)
        _after_kill_keep(st, res, f"after {delay:.2f} s of {duration:.2f} s", status, old_bytes)
    _finish(st, res)
    return res


# ------------------------------------------------------------------------------------- concurrency
HOLDER = r"""
import sys, time
from pathlib import Path
import xarray as xr
real = xr.DataTree.to_netcdf
def held(self, *a, **k):
    print("holding", flush=True)
    go = Path(sys.argv[3])
    t = time.monotonic()
    while not go.exists() and time.monotonic() - t < 120:
        time.sleep(0.02)
    return real(self, *a, **k)
xr.DataTree.to_netcdf = held
from afmpipe.cli import main
sys.exit(main(["run", sys.argv[1], "--store", sys.argv[2], "--no-report"]))
"""


def concurrent_runs(work: Path, second_as_subprocess: bool = False) -> Result:
    """Run A holds the store's lock (paused inside its write); run B on the same store is refused with
    exit code 2 and a message naming A's pid; A then completes with the unfaulted values."""
    from afmpipe.cli import main

    res = Result("two concurrent runs on one store")
    session = make_session(work / "session", seed=14)
    store, go = work / "store.nc", work / "go"
    _run(session, store)
    ref = store_values(store)
    raw = snapshot(session)
    before = file_sha(store)
    a = subprocess.Popen(
        [PY, "-c", HOLDER, str(session), str(store), str(go)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = a.stdout.readline().strip()
        if line != "holding":
            raise RuntimeError(f"run A did not start: {line!r} {a.stderr.read()}")
        if second_as_subprocess:
            b = subprocess.run(
                [PY, "-m", "afmpipe.cli", "run", str(session), "--store", str(store), "--no-report"],
                capture_output=True,
                text=True,
                timeout=300,
            )
            code, err = b.returncode, b.stderr
        else:
            out, errbuf = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(errbuf):
                code = main(["run", str(session), "--store", str(store), "--no-report"])
            err = errbuf.getvalue()
        b_ok = code == 2 and f"pid {a.pid}" in err and "being written" in err and "Traceback" not in err
        untouched = file_sha(store) == before
        go.touch()
        a_out, a_err = a.communicate(timeout=300)
    finally:
        if a.poll() is None:
            a.kill()
            a.wait()
    vals = store_values(store)
    lost = len(diff_values(ref, vals))
    res.runs = 2
    res.intact = int(untouched) + int(a.returncode == 0 and lost == 0)
    res.lost = lost
    res.details.append(
        {
            "run": "B",
            "exit": code,
            "stderr": err.strip(),
            "refused_clearly": b_ok,
            "store_untouched": untouched,
        }
    )
    res.details.append({"run": "A", "exit": a.returncode, "stderr": a_err.strip()[-300:]})
    res.raw_unchanged = not changed_files(raw, snapshot(session))
    return res


# ---------------------------------------------------------------------------------- determinism etc.
def same_run_twice(work: Path) -> Result:
    """The same inputs twice into one store (the second reuses every file) and once into a fresh store:
    every variable of every /quasi_static group identical."""
    res = Result("same run twice")
    session = make_session(work / "session", seed=15)
    raw = snapshot(session)
    a, b = work / "a.nc", work / "b.nc"
    r1 = _run(session, a)
    v1 = store_values(a)
    r2 = _run(session, a)
    v2 = store_values(a)
    _run(session, b)
    v3 = store_values(b)
    d12, d13 = diff_values(v1, v2) + diff_values(v2, v1), diff_values(v1, v3) + diff_values(v3, v1)
    res.runs = 3
    res.intact = 3 - bool(d12) - bool(d13)
    res.lost = len(set(d12) | set(d13))
    res.details.append(
        {
            "variables": len(v1),
            "differ_rerun": d12,
            "differ_fresh": d13,
            "reused_second": len(r2.ingest.reused),
            "files": len(r1.ingest.inputs),
        }
    )
    res.raw_unchanged = not changed_files(raw, snapshot(session))
    return res


def add_files(work: Path, n_new: int = 8) -> Result:
    """Files added to a session: only they are read; every old curve keeps every value."""
    from afmpipe import session as ingest

    res = Result("files added to a session")
    session = make_session(work / "session", seed=16)
    store = work / "store.nc"
    r1 = _run(session, store)
    old_files = sorted(r1.ingest.inputs)
    old_curve_files = sorted(set(r1.curves["file"].values.astype(str)))
    v1 = store_values(store)
    new = extra_files(session, session, n_new)
    raw = snapshot(session)
    read: list[str] = []
    real = ingest.read_curves

    def spy(path, group=None, session=None, *, relpath=None):
        read.append(relpath)
        return real(path, group, session, relpath=relpath)

    ingest.read_curves = spy
    try:
        r2 = _run(session, store)
    finally:
        ingest.read_curves = real
    v2 = store_values(store)
    c1 = _by_file(v1)
    c2 = _by_file(v2)
    lost = 0
    for f, rows in c1.items():
        if f not in c2:
            lost += len(next(iter(rows.values())))
            continue
        for name, vals in rows.items():
            if not _same(vals, c2[f].get(name, np.array([]))):
                lost += 1
    new_curves = sum(len(next(iter(c2[f].values()))) for f in new if f in c2)
    res.runs = 2
    res.intact = 2 if lost == 0 else 1
    res.lost = lost
    res.details.append(
        {
            "read_again": sorted(read),
            "new_files": new,
            "reused": sorted(r2.ingest.reused),
            "old_curve_files": old_curve_files,
            "old_files": old_files,
            "curves_before": int(r1.curves.sizes["curve"]),
            "curves_after": int(r2.curves.sizes["curve"]),
            "new_curves": new_curves,
        }
    )
    res.raw_unchanged = not changed_files(raw, snapshot(session))
    return res


_PER_CURVE = (GROUPS["curves"], GROUPS["force_curves"])


def _by_file(vals: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """Per-curve variables of the curves groups, split by their file: file -> name -> values. The
    per-sample variables of ``force_curves`` (the samples of all curves end to end) are split by
    their curves' ``length``; those of a padded store (schema 1) are cut to each file's longest."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for g in _PER_CURVE:
        files = vals[f"{g}/file"].astype(str)
        n = files.size
        length = vals.get(f"{g}/length")
        owner = np.repeat(files, length.astype(int)) if length is not None else None
        for key, v in vals.items():
            if not key.startswith(g + "/") or key.count("/") != 3 or v.ndim == 0:
                continue
            name = key[len(g) + 1 :]
            if name in ("curve",):
                continue
            if v.shape[0] == n:
                by = files
            elif owner is not None and v.ndim == 1 and v.shape[0] == owner.size:
                by = owner
            else:
                continue
            for f in np.unique(files):
                part = v[by == f]
                if g.endswith("force_curves") and v.ndim == 2:  # padded to the longest curve of the run
                    part = part[:, : int(length[files == f].max())]
                out.setdefault(f, {})[f"{g}/{name}"] = part
    return out


# ------------------------------------------------------------------------------------------ zip bomb
def _patched_sizes(blob: bytes, declared: int) -> bytes:
    """A zip whose every member declares ``declared`` uncompressed bytes (local and central headers)."""
    buf = bytearray(blob)
    i = 0
    while (i := buf.find(b"PK\x03\x04", i)) >= 0:
        buf[i + 22 : i + 26] = declared.to_bytes(4, "little")
        i += 4
    i = 0
    while (i := buf.find(b"PK\x01\x02", i)) >= 0:
        buf[i + 24 : i + 28] = declared.to_bytes(4, "little")
        i += 4
    return bytes(buf)


def jpk_skeleton() -> dict[str, bytes]:
    """A real JPK archive's members when ../shared/real_data has one, else a skeleton of its layout."""
    real = REPO.parent / "shared" / "real_data" / "afm" / "fmt-jpk-fd_single-modified_2023.jpk-force"
    if real.is_file():
        with zipfile.ZipFile(real) as zf:
            return {i.filename: zf.read(i) for i in zf.infolist() if not i.is_dir()}
    return {
        "header.properties": b"jpk-data-file=spm-forcefile\n",
        "shared-data/header.properties": b"lcd-infos.count=2\n",
        "segments/0/segment-header.properties": b"force-segment-header.num-points=10000\n",
        "segments/0/channels/height.dat": b"\x00" * 40000,
        "segments/0/channels/vDeflection.dat": b"\x00" * 40000,
    }


def write_bomb(path: Path, kind: str, size_mb: int = 512) -> Path:
    """``compressible``: a real-layout JPK archive whose vDeflection.dat is ``size_mb`` MB of zeros
    (deflate, ~1000:1); ``declared``: a tiny archive whose member declares ~4 GB."""
    members = jpk_skeleton()
    target = "segments/0/channels/vDeflection.dat"
    if kind == "hdf5":  # afmformats' layout; unwritten gzip chunks of 1e8 samples cost nothing on disk
        import h5py

        n = size_mb * (1 << 20) // 8
        with h5py.File(path, "w") as h5:
            g = h5.create_group("0")
            for name, dt in (("force", "f8"), ("height (piezo)", "f8"), ("time", "f8"), ("segment", "u1")):
                g.create_dataset(
                    name, shape=(n,), dtype=dt, chunks=(1 << 18,), compression="gzip", fillvalue=0
                )
        return path
    if kind == "map-zip":  # the generic zip reader (AFM Workshop maps): one CSV member of zeros
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
            with zf.open("point_0001.csv", "w", force_zip64=True) as fh:
                chunk = b"0" * (1 << 20)
                for _ in range(min(size_mb, 512)):
                    fh.write(chunk)
        return path
    if kind == "declared":
        from .corpus import zip_bytes

        path.write_bytes(_patched_sizes(zip_bytes({"header.properties": b"\x00" * 65536}), 0xFFFFFF00))
        return path
    level = 9 if size_mb >= 1024 else 1  # 4 GB -> ~4 MB at level 9 (30 s to make); 256 MB -> 1 MB fast
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=level) as zf:
        for name, blob in members.items():
            if name == target:
                with zf.open(name, "w", force_zip64=True) as fh:
                    chunk = b"\0" * (1 << 20)
                    for _ in range(size_mb):
                        fh.write(chunk)
            else:
                zf.writestr(name, blob)
    return path


PROBE = r"""
import json, resource, sys, time
from afmpipe.core.errors import AfmpipeError
from afmpipe.io import read_curves
from afmpipe.manifest import parse_manifest
sess = parse_manifest({"session": {"temperature": "20 degC"},
                       "probe": {"diameter": "15.52 um", "spring_constant": "0.05 N/m",
                                 "deflection_sensitivity": "50 nm/V"},
                       "sample": {"roughness_rms": "2.98 nm"}, "curves": [{"glob": "*"}]}, sys.argv[1])
import afmformats, zipfile, numpy  # imported before the baseline: only the file's cost is measured
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.monotonic()
try:
    read_curves(sys.argv[1], sess.curves[0], sess)
    out = {"error": None}
except AfmpipeError as exc:
    out = {"error": type(exc).__name__, "message": exc.one_line(),
           "unexpected": getattr(exc, "unexpected", False)}
out["seconds"] = time.monotonic() - t0
out["rss_growth_mb"] = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - r0) / 1024
print(json.dumps(out))
"""


def zip_bomb(work: Path, size_mb: int = 512, max_mb: float = 200.0, max_s: float = 10.0) -> Result:
    """JPK zip bombs read in a subprocess: rejected with a specific error, in bounded time and memory;
    also inside a session: rejected, the run goes on, the good curves all there."""
    res = Result(f"zip bombs (JPK: 4 GB declared, {size_mb} MB of zeros; map zip), HDF5 bomb")
    work.mkdir(parents=True, exist_ok=True)
    for kind, name in (
        ("declared", "declared.jpk-force"),
        ("compressible", "zeros.jpk-force"),
        ("hdf5", "bomb.h5"),
        ("map-zip", "map.zip"),
    ):
        p = write_bomb(work / name, kind, size_mb)
        proc = subprocess.run([PY, "-c", PROBE, str(p)], capture_output=True, text=True, timeout=120)
        try:
            out = json.loads(proc.stdout.strip().splitlines()[-1])
        except (IndexError, ValueError):
            out = {
                "error": "crash",
                "message": proc.stderr[-500:],
                "seconds": float("nan"),
                "rss_growth_mb": -1,
            }
        out.update({"file": name, "file_bytes": p.stat().st_size})
        ok = (
            out["error"] in ("FormatError",)
            and "bomb" in out.get("message", "")
            and out["seconds"] < max_s
            and 0 <= out["rss_growth_mb"] < max_mb
        )
        res.runs += 1
        res.intact += int(ok)
        res.details.append(out)
    # in a session
    session = make_session(work / "session", seed=17, n_curves=26)
    (session / "session.toml").write_text(
        (session / "session.toml").read_text().replace('glob = "curves/*.txt"', 'glob = "curves/*.*"')
    )
    raw = snapshot(session)
    store = work / "store.nc"
    good = _run(session, store)
    ref = store_values(store)
    shutil.copy2(work / "zeros.jpk-force", session / "curves" / "zeros.jpk-force")
    shutil.copy2(work / "declared.jpk-force", session / "curves" / "declared.jpk-force")
    shutil.copy2(work / "bomb.h5", session / "curves" / "bomb.h5")
    shutil.copy2(work / "map.zip", session / "curves" / "map.zip")
    r = _run(session, store)
    vals = store_values(store)
    rejected = dict(
        zip(vals[f"{GROUPS['rejected']}/file"].astype(str), vals[f"{GROUPS['rejected']}/reason"].astype(str),
            strict=True)
    )
    lost = len(
        diff_values({k: v for k, v in ref.items() if "/rejected/" not in k and "/rh_law/" not in k}, vals)
    )
    res.runs += 1
    ok = (
        set(rejected)
        == {"curves/zeros.jpk-force", "curves/declared.jpk-force", "curves/bomb.h5", "curves/map.zip"}
        and lost == 0
        and r.curves.sizes["curve"] == good.curves.sizes["curve"]
    )
    res.intact += int(ok)
    res.lost += lost
    res.details.append({"session_rejected": rejected, "lost": lost})
    res.raw_unchanged = not changed_files({k: v for k, v in raw.items()}, snapshot(session))
    return res


# --------------------------------------------------------------------------------------------- markup
PAYLOAD = "<script>alert(1)</script>"


def markup(work: Path) -> Result:
    """Markup in the session name, a file name and a header value: the report escapes all of it."""
    from afmpipe.core.errors import StoreError
    from afmpipe.pipeline import run

    res = Result("markup in session name, file name, header")
    # a session name is a store group's name: one with markup is refused before anything is read
    try:
        run(make_session(work / "evil", seed=18, n_curves=30, name=f"evil {PAYLOAD}"), work / "store.nc",
            report=False, progress=False)
        name_refused = False
    except StoreError as exc:
        name_refused = exc.key == "[session] name" and not (work / "store.nc").exists()
    session = make_session(work / "session", seed=18, n_curves=30, name="evil-session")
    first = sorted((session / "curves").glob("*.txt"))[0]
    text = first.read_text().replace("# instrument: CSPM5500 (synthetic)", f"# instrument: {PAYLOAD}")
    first.write_text(text)
    bad_name = "curve_<img src=x onerror=alert(2)>.txt"
    (session / "curves" / bad_name).write_bytes(b"<b>not a curve</b>\n")
    # a header value quoted in a rejection's reason (the report's rejected-files table)
    bad_date = first.read_text().replace("# acquired: ", "# acquired: <script>alert(3)</script>", 1)
    (session / "curves" / "curve_bad_date.txt").write_text(bad_date)
    raw = snapshot(session)
    r = run(session, work / "store.nc", work / "report", progress=False)
    html = r.report.read_text()
    raw_hits = [s for s in (PAYLOAD, "<script>alert(3)", "<img src=x", "<b>not a curve") if s in html]
    escaped = {
        "header value in a reason": "&lt;script&gt;alert(3)&lt;/script&gt;" in html,
        "session name (refused as a group name)": name_refused,
        "file name": "curve_&lt;img src=x onerror=alert(2)&gt;.txt" in html,
    }
    res.runs = 1
    res.intact = int(not raw_hits and all(escaped.values()))
    res.details.append(
        {"unescaped": raw_hits, "escaped_found": escaped, "report": str(r.report), "rejected": r.n_rejected}
    )
    res.raw_unchanged = not changed_files(raw, snapshot(session))
    return res


# ------------------------------------------------------------------------------------ malformed corpus
def malformed_corpus(work: Path) -> Result:
    """Every malformed input of :data:`corpus.CASES` beside 30 good curves: specific errors, the run
    goes on, every rejected file listed with its reason, exit code 1, the good curves all there."""
    from afmpipe.core.errors import AfmpipeError

    from .corpus import build_corpus

    res = Result("")
    session = make_session(work / "session", seed=19, n_curves=30)
    manifest = session / "session.toml"
    manifest.write_text(
        manifest.read_text()
        .replace('glob = "curves/*.txt"', 'glob = "curves/*.*"')
        .replace('glob = "rh/*.log"', 'glob = "rh/*.*"')
    )
    ref_store = work / "reference.nc"
    _run(session, ref_store)
    ref = store_values(ref_store)
    good = (session / "curves" / "curve_0003.txt").read_bytes()
    cases = build_corpus(session, good)
    raw = snapshot(session)
    errors: dict[str, AfmpipeError] = {}
    store = work / "store.nc"
    r = _run(session, store, on_reject=lambda e: errors.setdefault(e.path, e))
    vals = store_values(store)
    listed = dict(
        zip(vals[f"{GROUPS['rejected']}/file"].astype(str), vals[f"{GROUPS['rejected']}/reason"].astype(str),
            strict=True)
    )
    res.details += [_judge_case(case, errors.get(case.name), listed, r) for case in cases]
    extra = sorted(set(listed) - {c.name for c in cases if c.expect == "reject"})
    if extra:
        res.notes.append(f"rejected beyond the corpus: {extra}")
    # the exit code (second run: everything reused, the same rejections)
    code, stderr = _cli(["run", str(session), "--store", str(store), "--no-report"])
    vals2 = store_values(store)
    # --strict stops at the first rejected file: exit 2, one line, the store as it was
    before = file_sha(store)
    strict, strict_err = _cli(["run", str(session), "--store", str(store), "--no-report", "--strict"])
    strict_ok = strict == 2 and strict_err.count("\n") == 1 and file_sha(store) == before
    n1, n2 = vals[f"{GROUPS['curves']}/f_crit"].size, vals2[f"{GROUPS['curves']}/f_crit"].size
    res.details.append(
        {
            "exit_code": code,
            "traceback": "Traceback" in stderr,
            "stderr_rejected_lines": stderr.count("afmpipe: rejected:"),
            "curves_first_run": n1,
            "curves_second_run": n2,
            "strict_exit": strict,
            "strict_ok": strict_ok,
        }
    )
    # nothing lost: every good curve, with every value of the clean run, after both runs. The extra RH
    # logs (2020) move the alignment's time origin: interpolated RH/T may differ by ~1e-11 relative.
    lost = sum(_values_lost(ref, now, rtol=1e-9) for now in (vals, vals2))
    lost += abs(n2 - n1)  # a rerun must not add or drop curves
    n_ok = sum(bool(d.get("ok")) for d in res.details if "file" in d)
    res.fault = f"malformed corpus ({len(cases)} kinds)"
    res.runs = 2
    cli_ok = code == 1 and "Traceback" not in stderr and strict_ok
    res.intact = int(n_ok == len(cases) and lost == 0) + int(cli_ok)
    res.lost = lost
    res.raw_unchanged = not changed_files(raw, snapshot(session))
    for d in res.details:
        if "file" in d and not d["ok"]:
            res.notes.append(f"{d['file']} ({d['what']}): {d['outcome']}")
    return res


def _judge_case(case, e, listed: dict[str, str], r) -> dict[str, Any]:
    """One corpus case against the run: rejected with its specific error, or read and repaired/flagged."""
    from afmpipe.curves import QUALITY_FLAGS

    files = r.curves["file"].values.astype(str)
    row = {"file": case.name, "what": case.what, "expect": case.expect}
    if case.name.endswith("unreadable.txt") and hasattr(os, "geteuid") and os.geteuid() == 0:
        row.update(
            ok=e is None and case.name in files,
            outcome="read (root ignores chmod 000)",
            untestable="running as root: permission bits do not stop reads",
        )
    elif case.expect == "reject":
        msg = e.one_line() if e is not None else ""
        ok = (
            e is not None
            and isinstance(e, case.cls)
            and not getattr(e, "unexpected", False)
            and msg.startswith(case.name + ":")
            and case.match in msg.lower()
            and listed.get(case.name) == msg
        )
        row.update(ok=ok, outcome=f"{type(e).__name__}: {msg}" if e is not None else "not rejected")
    else:
        ok, outcome = _accepted_ok(case.name, e, files, r.curves["quality"].values, r.ingest.rh_log,
                                   QUALITY_FLAGS)
        row.update(ok=ok, outcome=outcome)
    return row


def _cli(argv: list[str]) -> tuple[int, str]:
    """``afmpipe ARGV`` in this process: its exit code and its stderr (stdout discarded)."""
    from afmpipe.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, err.getvalue()


def _values_lost(ref: dict[str, np.ndarray], now: dict[str, np.ndarray], rtol: float) -> int:
    """Per-curve values of ``ref`` (by file) missing from ``now`` or different there."""
    c_ref, c_now = _by_file(ref), _by_file(now)
    lost = 0
    for f, rows in c_ref.items():
        for name, v in rows.items():
            if f not in c_now or not _same(v, c_now[f].get(name, np.array([])), rtol=rtol):
                lost += 1
    return lost


def _accepted_ok(name, e, files, quality, log, flags) -> tuple[bool, str]:
    t = log["time"].values
    if e is not None:
        return False, f"rejected: {e.one_line()}"
    if name == "curves/copy_of_good.txt":
        n = int((files == name).sum())
        return n == 1, f"read, {n} curve"
    if name == "curves/no_retract.txt":
        q = quality[files == name]
        ok = q.size == 1 and bool(q[0] & flags["no_retract"])
        return ok, f"read, quality {q.tolist()} (no_retract flagged: {ok})"
    day = {
        "rh/dups.log": "2020-01-01T10",
        "rh/range.log": "2020-01-01T11",
        "rh/fahrenheit.log": "2020-01-01T12",
        "rh/nul.log": "2020-01-01T13",
    }[name]
    sel = (t >= np.datetime64(day + ":00")) & (t < np.datetime64(day + ":00") + np.timedelta64(1, "h"))
    # (the lines are stamped hh:30:xx; the manifest's clock offset moves them by less than 30 min)
    rh, tk, valid = log["rh"].values[sel], log["temperature"].values[sel], log["valid"].values[sel]
    if name == "rh/dups.log":
        return rh.size == 2, f"{rh.size} samples kept of 4 lines (3 with one stamp)"
    if name == "rh/range.log":
        ok = valid.tolist() == [False, False, True]
        return ok, f"valid flags {valid.tolist()} for RH {rh.tolist()}"
    if name == "rh/fahrenheit.log":
        ok = rh.size == 2 and np.allclose(tk, 294.15)
        return ok, f"T {np.round(tk, 2).tolist()} K from 69.8 degF"
    ok = rh.size == 2 and rh.tolist() == [40.0, 41.0]
    return ok, f"{rh.size} records read around the NUL bytes"


def manifest_faults(work: Path) -> Result:
    """Manifest faults stop the run before anything is written: exit 2, one line naming the key."""
    from .corpus import MANIFEST_CASES

    res = Result(f"manifest faults ({len(MANIFEST_CASES)} kinds)")
    session = make_session(work / "session", seed=20, n_curves=30)
    store = work / "store.nc"
    _run(session, store)
    text = (session / "session.toml").read_text()
    before = file_sha(store)
    raw = {k: v for k, v in snapshot(session).items() if k != "session.toml"}
    for what, edit, key in MANIFEST_CASES:
        (session / "session.toml").write_text(edit(text))
        code, msg = _cli(["run", str(session), "--store", str(store), "--no-report"])
        msg = msg.strip()
        ok = (
            code == 2
            and msg.count("\n") == 0
            and "session.toml" in msg
            and key in msg
            and "Traceback" not in msg
            and file_sha(store) == before
        )
        res.runs += 1
        res.intact += int(ok)
        res.details.append({"what": what, "exit": code, "stderr": msg, "ok": ok})
        if not ok:
            res.notes.append(f"{what}: exit {code}: {msg}")
    # a glob matching nothing is a fault of the run too (it used to replace the stored RH with none)
    (session / "session.toml").write_text(text.replace('glob = "rh/*.log"', 'glob = "rh/*.nope"'))
    code, stderr = _cli(["run", str(session), "--store", str(store), "--no-report"])
    ok = (code == 2 and "matches no file" in stderr and "rh_logs[0].glob" in stderr
          and file_sha(store) == before)
    res.runs += 1
    res.intact += int(ok)
    res.details.append({"what": "a glob matching nothing", "exit": code, "stderr": stderr.strip(), "ok": ok})
    (session / "session.toml").write_text(text)
    res.raw_unchanged = not changed_files(
        raw, {k: v for k, v in snapshot(session).items() if k != "session.toml"}
    )
    return res


UNPRIVILEGED = 65534  # nobody


def unreadable_file(work: Path) -> Result:
    """A chmod-000 curve file: rejected with 'Permission denied', the run goes on. As root permission
    bits do not stop reads, so the run is made in a forked child that drops to uid/gid nobody."""
    res = Result("unreadable curve file and RH log (chmod 000), read-only store folder")
    base = Path(tempfile.mkdtemp(prefix="afmpipe-unreadable-", dir="/tmp"))
    try:
        session, victim = _unreadable_session(base)
        raw = snapshot(session)
        report = _forked_unprivileged(lambda: _unreadable_runs(session, base),
                                      warm_up=lambda: _run(session, base / "warmup.nc"))
        rel = victim.relative_to(session).as_posix()
        ok = _unreadable_ok(report, rel)
        res.runs, res.intact = 1, int(ok)
        res.details.append({**report, "victim": rel, "ok": ok})
        victim.chmod(0o644)
        (session / "rh" / "second.log").chmod(0o644)
        res.raw_unchanged = not changed_files(raw, snapshot(session))
    finally:
        shutil.rmtree(base, ignore_errors=True)
    return res


def _unreadable_session(base: Path) -> tuple[Path, Path]:
    """A session readable by all but one curve file and one RH log (chmod 000), a read-only folder and
    a writable one for the stores; returns the session and the unreadable curve file."""
    base.chmod(0o755)
    session = make_session(base / "session", seed=21, n_curves=26)
    for d in (session, *[p for p in session.rglob("*") if p.is_dir()]):
        d.chmod(0o755)
    for f in session.rglob("*"):
        if f.is_file():
            f.chmod(0o644)
    victim = sorted((session / "curves").glob("*.txt"))[5]
    victim.chmod(0)
    log = session / "rh" / "vaisala.log"
    (session / "rh" / "second.log").write_bytes(log.read_bytes())
    (session / "rh" / "second.log").chmod(0)
    (base / "readonly").mkdir()
    (base / "readonly").chmod(0o555)
    (base / "out").mkdir()
    (base / "out").chmod(0o777)
    return session, victim


def _unreadable_runs(session: Path, base: Path) -> dict[str, Any]:
    """In the unprivileged child: a run into ``base/out`` (what was rejected, which curves came) and a
    run into the read-only folder (the error it gives)."""
    from afmpipe.core.errors import AfmpipeError

    errors: list[AfmpipeError] = []
    r = _run(session, base / "out" / "store.nc", on_reject=errors.append)
    report: dict[str, Any] = {
        "uid": os.geteuid(),
        "rejected": [
            (e.path, type(e).__name__, e.one_line(), getattr(e, "unexpected", False)) for e in errors
        ],
        "curves": int(r.curves.sizes["curve"]),
        "files": sorted(set(r.curves["file"].values.astype(str))),
    }
    try:  # a store in a folder nobody may write: a StoreError, not an OSError traceback
        _run(session, base / "readonly" / "store.nc")
        report["readonly_store"] = "written?!"
    except AfmpipeError as exc:
        report["readonly_store"] = f"{type(exc).__name__}: {exc.one_line()}"
    except Exception as exc:  # noqa: BLE001 - what the user would see as a traceback
        report["readonly_store"] = f"uncaught {type(exc).__name__}: {exc}"
    return report


def _forked_unprivileged(job: Callable[[], dict[str, Any]], warm_up: Callable[[], object]) -> dict[str, Any]:
    """``job()`` in a forked child, as uid/gid nobody when we are root (after ``warm_up()`` as root);
    its JSON-able report."""
    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(rfd)
        try:
            if os.geteuid() == 0:
                # a warm-up run as root first: the interpreter's stdlib may sit under /root, so every
                # module the run imports lazily is loaded while it can still be read
                with contextlib.redirect_stderr(io.StringIO()):
                    warm_up()
                os.setgroups([])
                os.setgid(UNPRIVILEGED)
                os.setuid(UNPRIVILEGED)
            report = job()
        except BaseException as exc:  # noqa: BLE001 - reported to the parent
            report = {"crash": f"{type(exc).__name__}: {exc}"}
        os.write(wfd, json.dumps(report).encode())
        os._exit(0)
    os.close(wfd)
    chunks = []
    while chunk := os.read(rfd, 1 << 16):
        chunks.append(chunk)
    os.close(rfd)
    os.waitpid(pid, 0)
    return json.loads(b"".join(chunks) or b"{}")


def _unreadable_ok(report: dict[str, Any], rel: str) -> bool:
    """Unprivileged, the good curves read, the two unreadable files rejected with 'Permission denied'
    as expected format errors, and the read-only store folder a StoreError."""
    rejected = {p: (k, m, u) for p, k, m, u in report.get("rejected", [])}
    ok = (
        report.get("uid") != 0
        and report.get("curves", 0) > 0
        and rel not in report.get("files", [rel])
        and set(rejected) == {rel, "rh/second.log"}
        and str(report.get("readonly_store", "")).startswith("StoreError")
    )
    for r in (rel, "rh/second.log"):
        ok = (
            ok
            and r in rejected
            and rejected[r][0] == "FormatError"
            and not rejected[r][2]
            and "permission denied" in rejected[r][1].lower()
        )
    return ok


#: name -> (function, quick kwargs, full kwargs)
SCENARIOS: dict[str, tuple[Callable[..., Result], dict, dict]] = {
    "kill_points": (kill_at_points, {}, {}),
    "kill_random": (kill_at_random, {"n": 4}, {"n": 20}),
    "kill_cli": (kill_cli_at_random, {"n": 2}, {"n": 8}),
    "concurrent": (concurrent_runs, {}, {"second_as_subprocess": True}),
    "twice": (same_run_twice, {}, {}),
    "add_files": (add_files, {}, {}),
    "zip_bomb": (zip_bomb, {"size_mb": 512}, {"size_mb": 4096}),
    "markup": (markup, {}, {}),
    "corpus": (malformed_corpus, {}, {}),
    "manifest": (manifest_faults, {}, {}),
    "unreadable": (unreadable_file, {}, {}),
    "hostile": (lambda work, **kw: _hostile().hostile_inputs(work, **kw), {}, {}),
    "broken_pipe": (lambda work, **kw: _hostile().broken_pipe(work, **kw), {}, {}),
    "hangs": (lambda work, **kw: _hostile().hangs(work, **kw), {}, {}),
    "memory": (lambda work, **kw: _hostile().memory(work, **kw), {}, {}),
}


def _hostile():
    from . import hostile  # imports this module: loaded when first used

    return hostile
