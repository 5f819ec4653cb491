"""``afmpipe bench scale``: a generated study of many sessions through ``afmpipe run``, on both store
backends, serially and on a local Dask cluster.

For each backend (netCDF file, zarr folder) and each scheduler (serial; a LocalCluster of ``workers``
single-threaded processes) the sessions are run one after the other into one store, each run in a fresh
process (so its peak RSS is its own): the table gives the wall time of ingest + extract + fit per session
(median and max), the run's peak RSS (the main process; Dask workers are separate processes), and the
time of the store write alone for the first session (an empty store) and for the one added after
``n_sessions`` are stored. On zarr that write must not grow with the sessions stored (only the new
session's groups are written); the netCDF file is rewritten whole, so its write grows with the store.

Sizes: the full study is 10 sessions x 10^4 curves x 1024 samples a segment (several GB of text files
and hours on a small machine); ``--quick`` is a smoke size for tests. The baseline is the same pipeline
on the default backend, serially: what a user runs.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["main", "QUICK", "FULL", "run_table"]

FULL: dict[str, Any] = {"n_sessions": 10, "n_curves": 10_000, "n_samples": 1024}
QUICK: dict[str, Any] = {"n_sessions": 2, "n_curves": 30, "n_samples": 128}

#: One run of one session in a fresh process: its wall time, the store write's time, its peak RSS.
_CHILD = r"""
import json, resource, sys, time
from afmpipe.core import store as st
from afmpipe.pipeline import run
session, path, scheduler = sys.argv[1], sys.argv[2], (sys.argv[3] or None)
spent = []
real = st.write_groups
def timed(*a, **k):
    t = time.perf_counter()
    try:
        return real(*a, **k)
    finally:
        spent.append(time.perf_counter() - t)
st.write_groups = timed
import afmpipe.pipeline as pl
pl.write_groups = timed
t0 = time.perf_counter()
run(session, path, report=False, progress=False, scheduler=scheduler)
wall = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"wall": wall, "write": sum(spent), "maxrss_kb": rss}))
"""


def _generate(raw: Path, n: int, n_curves: int, n_samples: int) -> list[Path]:
    """``n`` sessions of distinct roughness and seed (the generator's other defaults)."""
    from ..synth import generate_session

    out = []
    for i in range(n):
        path = raw / f"s{i:02d}"
        if not (path / "session.toml").exists():
            generate_session(path, seed=100 + i, n_curves=n_curves, n_samples=n_samples,
                             roughness=(2.0 + 0.25 * i) * 1e-9, name=f"scale-{i:02d}")
        out.append(path)
    return out


def _run_one(session: Path, store: Path, scheduler: str | None) -> dict[str, float]:
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(session), str(store), scheduler or ""],
                          capture_output=True, text=True, check=False)
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"run of {session.name} failed: {proc.stderr.strip()[-500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def run_table(work: Path, n_sessions: int, n_curves: int, n_samples: int, workers: int = 2,
              backends: tuple[str, ...] = ("nc", "zarr"),
              dask: tuple[bool, ...] = (False, True)) -> list[dict[str, Any]]:
    """Rows of the table (one per backend x scheduler); sessions generated under ``work/raw``."""
    sessions = _generate(work / "raw", n_sessions + 1, n_curves, n_samples)
    study, extra = sessions[:-1], sessions[-1]
    rows = []
    for backend in backends:
        for scheduler in [f"local:{workers}" if d else None for d in dask]:
            store = work / f"store-{backend}-{'dask' if scheduler else 'serial'}.{backend}"
            shutil.rmtree(store, ignore_errors=True) if store.is_dir() else store.unlink(missing_ok=True)
            runs = [_run_one(s, store, scheduler) for s in study]
            added = _run_one(extra, store, None)  # the (n+1)th session: the store write's cost
            rows.append({
                "backend": "netCDF4" if backend == "nc" else "zarr",
                "scheduler": "serial" if scheduler is None else f"LocalCluster({workers})",
                "sessions": n_sessions, "curves_per_session": n_curves, "samples": n_samples,
                "wall_median_s": statistics.median(r["wall"] for r in runs),
                "wall_max_s": max(r["wall"] for r in runs),
                "peak_rss_mb": max(r["maxrss_kb"] for r in runs) / 1024,
                "write_first_s": runs[0]["write"],
                "write_added_s": added["write"],
                "store_mb": _size(store) / 2**20,
            })
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    head = (f"{'backend':8} {'scheduler':16} {'sess':>4} {'curves':>7} {'samp':>5} {'wall med s':>10} "
            f"{'wall max s':>10} {'peak RSS MB':>11} {'write 1st s':>11} {'write +1 s':>10} {'store MB':>9}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['backend']:8} {r['scheduler']:16} {r['sessions']:>4} {r['curves_per_session']:>7} "
                     f"{r['samples']:>5} {r['wall_median_s']:>10.2f} {r['wall_max_s']:>10.2f} "
                     f"{r['peak_rss_mb']:>11.0f} {r['write_first_s']:>11.3f} {r['write_added_s']:>10.3f} "
                     f"{r['store_mb']:>9.1f}")
    return "\n".join(lines)


def main(out_dir: str | os.PathLike[str] = "processed", *, n_sessions: int = FULL["n_sessions"],
         n_curves: int = FULL["n_curves"], n_samples: int = FULL["n_samples"], workers: int = 2,
         work_dir: str | os.PathLike[str] | None = None, keep: bool = False) -> list[dict[str, Any]]:
    """Run the benchmark, print the table, write ``bench_scale.{txt,json}`` into ``out_dir``."""
    work = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="afmpipe-scale-"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        rows = run_table(work, n_sessions, n_curves, n_samples, workers)
    finally:
        if not keep and work_dir is None:
            shutil.rmtree(work, ignore_errors=True)
    text = (f"afmpipe bench scale: {n_sessions} sessions x {n_curves} curves x {n_samples} samples a "
            f"segment; each session run (ingest + extract + fit, no report) in a fresh process; "
            f"'write +1' is "
            f"the store write of session {n_sessions + 1} into a store holding {n_sessions} "
            f"({time.perf_counter() - t0:.0f} s in all)\n" + format_table(rows))
    print(text)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_scale.txt").write_text(text + "\n", encoding="utf-8")
    (out / "bench_scale.json").write_text(json.dumps(rows, indent=1), encoding="utf-8")
    return rows
