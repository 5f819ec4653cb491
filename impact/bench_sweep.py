"""Time and peak memory of sweeps streamed into the store (``impact bench --sweep-memory``).

Each case is ``impact sweep`` (:func:`impact.cli.main`, exactly what a user runs: the store write
included) in a fresh Python process, so that one case's peak is not another's: the grid
``v0 = lin:0.2:3:NV``, ``delta = log:1e-5:2e-3:ND``, ``liquid = M5,M50`` at ``rtol = 1e-6`` in blocks
of :data:`impact.sweep.DEFAULT_CHUNK`, into a new store. Two peaks are reported:

* **main**: the peak resident set of the sweeping and writing process, ``ru_maxrss`` of
  :func:`resource.getrusage` (``RUSAGE_SELF``) read by that process once the sweep is written (the
  kernel's own high-water mark: no peak falls between samples);
* **tree**: the peak of the summed RSS of that process and its children (a LocalCluster's workers),
  sampled every :data:`SAMPLE_S` seconds with :mod:`psutil` from outside;
* **main anon**: the sampled peak of the main process's private memory (RSS less its file-backed
  pages, psutil's ``rss - shared``). The file-backed part is mostly the shared libraries' pages
  (``libllvmlite.so`` alone is 178 MB on disk), and how much of a library is resident depends on the
  page cache's state, not on the program: the same file measured 36 MB resident in one virtual
  environment and 85 MB in another on the same machine.

``wall`` is the child process's life (interpreter start, imports and the JIT cache load included);
``sweep`` is the sweep's own ``seconds`` (the solve, blocks streamed into the store as they finish);
``ratio`` is the main peak over that of the size before it (the flat-memory check: 10^6 against 10^5).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["GRIDS", "SAMPLE_S", "run_sweep_bench", "format_table", "main"]

#: Impacts -> (number of v0, number of delta); two liquids each.
GRIDS: dict[int, tuple[int, int]] = {10_000: (100, 50), 100_000: (250, 200), 1_000_000: (500, 1000)}
#: The sampling period of the process tree's RSS [s].
SAMPLE_S = 0.2
_MB = 2.0**20


def sweep_argv(n: int, store: str | os.PathLike[str], scheduler: str = "serial") -> list[str]:
    """The ``impact sweep`` command line of the case of ``n`` impacts (a key of :data:`GRIDS`)."""
    if n not in GRIDS:
        raise ValueError(f"no grid of {n} impacts (one of {', '.join(map(str, GRIDS))})")
    nv, nd = GRIDS[n]
    argv = ["sweep", "--store", str(store), "--name", "bench", "--no-progress", "--json", "--v0",
            f"lin:0.2:3:{nv}", "--delta", f"log:1e-5:2e-3:{nd}", "--liquid", "M5,M50", "--rtol", "1e-6"]
    if scheduler != "serial":
        argv += ["--scheduler", scheduler]
    return argv  # fmt: skip


#: What the child process runs (``python -c``, so that it can run another checkout's ``impact``, see
#: ``code``): ``impact`` with the argv given, then one JSON line with its summary and its peak RSS.
_CHILD = """
import contextlib, io, json, resource, sys
from impact.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = main(json.loads(sys.argv[1]))
text = out.getvalue()
summary = json.loads(text[text.index("{"):]) if "{" in text else {}
peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kilobytes on Linux
print(json.dumps({"code": code, "summary": summary, "main_peak_mb": peak_kb / 1024.0}))
"""


def _sample(proc: Any) -> tuple[int, int]:
    """The summed RSS of a psutil process and its children, and the process's own RSS less its
    file-backed pages [bytes] (zeros for one that is gone)."""
    import psutil

    try:
        procs = [proc, *proc.children(recursive=True)]
        mine = proc.memory_info()
    except psutil.Error:
        return 0, 0
    total = 0
    for p in procs:
        try:
            total += p.memory_info().rss
        except psutil.Error:
            pass
    return total, mine.rss - mine.shared


def run_case(n: int, scheduler: str = "serial", folder: str | os.PathLike[str] | None = None,
             code: str | os.PathLike[str] | None = None) -> dict[str, Any]:  # fmt: skip
    """One case in a fresh process: its wall time, sweep time, main and tree peak RSS [MB], outcomes.
    ``code``: a checkout whose ``impact`` and ``afmpipe`` the child imports instead of the installed
    ones (e.g. the main branch's, to compare both in one run with the same environment)."""
    import psutil

    env = dict(os.environ)
    if code is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(Path(code).resolve()), env.get("PYTHONPATH", "")]).rstrip(
            os.pathsep)

    with tempfile.TemporaryDirectory(dir=folder, prefix="bench-sweep-") as tmp:
        store = Path(tmp) / "store.nc"
        cmd = [sys.executable, "-c", _CHILD, json.dumps(sweep_argv(n, store, scheduler))]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        ps = psutil.Process(proc.pid)
        tree = anon = 0
        while proc.poll() is None:
            t, a = _sample(ps)
            tree, anon = max(tree, t), max(anon, a)
            time.sleep(SAMPLE_S)
        out, err = proc.communicate()
        wall = time.perf_counter() - t0
        size = store.stat().st_size if store.exists() else 0
    lines = [line for line in out.splitlines() if line.startswith("{")]
    if proc.returncode or not lines:
        raise RuntimeError(f"the {n}-impact {scheduler} sweep failed (exit {proc.returncode}): {err[-2000:]}")
    rec = json.loads(lines[-1])
    summary = rec["summary"]
    return {
        "n": n, "scheduler": scheduler, "wall_s": wall, "sweep_s": float(summary.get("seconds", math.nan)),
        "main_peak_mb": rec["main_peak_mb"], "tree_peak_mb": max(tree / _MB, rec["main_peak_mb"]),
        "main_anon_peak_mb": anon / _MB,
        "store_mb": size / _MB, "outcomes": summary.get("outcomes", {}),
    }  # fmt: skip


def run_sweep_bench(sizes: Sequence[int] = tuple(GRIDS), schedulers: Sequence[str] = ("serial", "local:2"),
                    folder: str | os.PathLike[str] | None = None,
                    code: str | os.PathLike[str] | None = None,
                    compare: str | os.PathLike[str] | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Every case (:func:`run_case`), schedulers outer, sizes inner; ``ratio`` on each row after the first
    of a scheduler: its main peak over the previous size's. With ``compare`` (another checkout), each
    case is run on it right after this one (interleaved, so that both see the same load); each row
    names its ``code``."""
    rows = []
    codes = [code] if compare is None else [code, compare]
    for sched in schedulers:
        prev: dict[Any, float] = {}
        for n in sizes:
            for c in codes:
                row = run_case(int(n), sched, folder, c)
                row["code"] = "this checkout" if c is None else str(c)
                row["ratio"] = row["main_peak_mb"] / prev[c] if c in prev else math.nan
                prev[c] = row["main_peak_mb"]
                rows.append(row)
    return rows


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""
    codes = sorted({r.get("code", "") for r in rows} - {""})
    if len(codes) > 1:  # a comparison: one table per checkout
        return "\n".join(f"{c}:\n\n" + format_table([dict(r, code="") for r in rows if r.get("code") == c])
                         for c in dict.fromkeys(r["code"] for r in rows))  # fmt: skip
    head = ("| impacts | scheduler | wall [s] | sweep [s] | main peak RSS [MB] | ratio to the size before "
            "| main anon peak [MB] | tree peak RSS [MB] | store [MB] |\n"
            "|---|---|---|---|---|---|---|---|---|\n")  # fmt: skip
    body = ""
    for r in rows:
        ratio = "" if math.isnan(r["ratio"]) else f"{r['ratio']:.3f}"
        sched = "serial" if r["scheduler"] == "serial" else f"LocalCluster ({r['scheduler']})"
        body += (f"| {r['n']:.0e} | {sched} | {r['wall_s']:.1f} | {r['sweep_s']:.1f} "
                 f"| {r['main_peak_mb']:.0f} | {ratio} | {r['main_anon_peak_mb']:.0f} "
                 f"| {r['tree_peak_mb']:.0f} | {r['store_mb']:.1f} |\n")
    return head + body


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m impact.bench_sweep [--sizes 10000,100000] [--schedulers serial,local:2] [--code DIR]
    [--compare DIR] [--json]``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m impact.bench_sweep", description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default=",".join(map(str, GRIDS)), help="impacts per case (of %(default)s)")
    p.add_argument("--schedulers", default="serial,local:2",
                   help="serial and/or local:N (default %(default)s)")
    p.add_argument("--code", metavar="CHECKOUT",
                   help="measure the impact package of another checkout (e.g. the main branch's)")
    p.add_argument("--compare", metavar="CHECKOUT",
                   help="run each case on another checkout too, right after this one (e.g. /work/main)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = p.parse_args(argv)
    rows = run_sweep_bench([int(float(s)) for s in args.sizes.split(",")], args.schedulers.split(","),
                           code=args.code, compare=args.compare)
    print(json.dumps(rows, indent=2) if args.json else format_table(rows), end="" if not args.json else "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
