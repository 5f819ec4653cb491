"""Work-precision benchmark of the impact model's integrators: speed against error.

A program that prints tables (and writes them to ``processed/``), never a timed assertion.

1. **Work-precision table.** For the honest baseline (``user``: :mod:`impact.bench_baseline`, a
   ``solve_ivp(RK45)`` loop over a plain-float right-hand side, apart from the package's physics),
   scipy's ``RK45``, ``DOP853``, ``Radau``, ``LSODA`` (``solve_ivp(method=...)`` per impact and stage
   segment over the package's compiled right-hand side, through :class:`SolveIvpBackend` and the
   model's stage chaining: the reference path) and the compiled batch integrator, at several
   tolerances, over a seeded random sample of scenes of the sweep's domain: the median and maximum
   relative error of dE_wet and of v3 against a reference solved with *another* method at rtol 1e-12
   (DOP853 through :func:`impact.chain.simulate`; Radau at 1e-12 for the DOP853 rows), and the time
   per impact (median over repeats).
2. **Headline.** A 10,000-impact sweep (v0 x delta x both liquids) timed as the honest baseline loop
   at the loosest tolerance whose maximum error in the table is <= 1e-6 (the ``user`` rows are the
   tolerance scan), against the fast integrator at the loosest tolerance with equal or better error
   (``fast_error <= baseline_error``, literally: where the baseline's own rtol misses it by round-off
   between the two right-hand sides, the fast rows are refined between the decades, :data:`REFINE`),
   on all of numba's threads and on one, interleaved in the same run, and their ratios;
   the package's reference path (``solve_ivp`` over :func:`impact.model.rhs`) as a second baseline,
   timed on :data:`PACKAGE_SAMPLE` impacts and extrapolated (said so); the JIT's cost in two fresh
   processes (:func:`jit_cost`). Both errors are also measured on a seeded random subset of the
   sweep itself against DOP853 at rtol 1e-12. If ``baseline_sample`` is set, the baseline loop is
   timed on that many random impacts and extrapolated, and the output says so.

Relative error: ``|x - x_ref| / |x_ref|``; where ``x_ref = 0`` (a captured sphere's v3) the error is
``|x| / |v0|``.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numba
import numpy as np
from scipy import integrate

from . import forces as fl
from .bench_baseline import simulate_many
from .chain import BatchResult, simulate_batch
from .model import IMPACT_KEYS
from .solvers import FAILED, T_BOUND, GuardedRhs, SolveStopped, StageSolution, take
from .sweep import DEFAULT_CHUNK, grid_parameters

__all__ = [
    "SolveIvpBackend",
    "bench_scenes",
    "headline_axes",
    "rel_error",
    "work_precision",
    "headline",
    "run_bench",
    "outcome_check",
    "TOLERANCES",
    "REFERENCE_RTOL",
]

SCIPY_METHODS = ("RK45", "DOP853", "Radau", "LSODA")
#: The honest baseline's name in the table: a per-impact solve_ivp(RK45) loop over a plain-float
#: right-hand side (:mod:`impact.bench_baseline`); "RK45" is the package's reference path.
USER = "user"
#: The package's reference path timed in the headline on this many impacts (extrapolated, said so).
PACKAGE_SAMPLE = 500
#: The rtol of the tight reference of :func:`outcome_check`.
REFERENCE_RTOL = 1e-11
TOLERANCES = (1e-4, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
TARGET_ERROR = 1e-6
#: Where the fast integrator at the baseline's rtol has a (round-off) larger error than the baseline, its
#: rows are refined at ``rtol 10^(-k/16)`` of it, for these ``k`` in turn, and the first (loosest) one that
#: is no worse taken: sixteenths of a decade, since the miss is round-off and a quarter decade costs steps.
REFINE = (1, 2, 4, 8, 12)
_OUTPUT = Path("processed")


class SolveIvpBackend:
    """A backend (the :mod:`impact.solvers` contract) that calls ``scipy.integrate.solve_ivp`` once per
    impact: what a user writes. A crossing at exactly the stage start is not an event (the contract);
    solve_ivp would report it, so the event value there is nudged to the side it does not fire from."""

    def __init__(self, method: str) -> None:
        self.method = method
        self.name = f"solve_ivp:{method}"

    def solve(self, fun, t0, y0, params, events, *, t_bound, rtol, atol, max_steps, history=False,
              max_nfev=None, deadline=None):  # fmt: skip
        """:meth:`impact.solvers.Backend.solve`: one ``solve_ivp`` call per column of ``y0``
        (``max_steps`` and ``history`` are not passed on: ``solve_ivp`` has neither; the right-hand
        side is guarded, so that a non-finite value, the evaluation limit or the deadline ends the
        call instead of a loop on a NaN step)."""
        y0 = np.asarray(y0, dtype=float)
        n_state, n = y0.shape
        atol = np.asarray(atol, dtype=float)
        t0s = np.broadcast_to(np.asarray(t0, dtype=float), (n,))
        nfevs = np.broadcast_to(np.asarray(np.inf if max_nfev is None else max_nfev, dtype=float), (n,))
        t_out, y_out = np.empty(n), np.empty_like(y0)
        status = np.empty(n, dtype=int)
        nfev, nsteps = np.zeros(n, dtype=int), np.zeros(n, dtype=int)
        msgs = []
        for j in range(n):
            pj = take(params, j, n)
            aj = atol if atol.ndim < 2 else atol[:, j]
            evs = [self._wrap(ev, pj, float(t0s[j])) for ev in events]
            f = GuardedRhs(fun, pj, None if not np.isfinite(nfevs[j]) else int(nfevs[j]), deadline)
            try:
                sol = integrate.solve_ivp(
                    f, (float(t0s[j]), t_bound), y0[:, j], method=self.method, rtol=rtol, atol=aj, events=evs,
                    vectorized=self.method in ("Radau", "BDF"),
                )  # fmt: skip
            except SolveStopped as stop:
                t_out[j], y_out[:, j], status[j], nfev[j] = t0s[j], y0[:, j], stop.status, f.calls
                msgs.append(stop.message)
                continue
            nfev[j], nsteps[j] = sol.nfev, max(len(sol.t) - 1, 0)
            msgs.append("" if sol.status >= 0 else str(sol.message))
            if sol.status == 1:
                k = min((te[0], k) for k, te in enumerate(sol.t_events) if len(te))[1]
                t_out[j], y_out[:, j], status[j] = sol.t_events[k][0], sol.y_events[k][0], k
            else:
                t_out[j], y_out[:, j] = sol.t[-1], sol.y[:, -1]
                status[j] = T_BOUND if sol.status == 0 else FAILED
        return StageSolution(t_out, y_out, status, nfev, nsteps, None, msgs)

    @staticmethod
    def _wrap(ev, p, t0):
        direction = getattr(ev, "direction", 0)

        def g(t, y):
            val = float(np.asarray(ev(t, y, p)).reshape(-1)[0])
            if t == t0 and val == 0.0:
                return float(direction or 1) * 1e-300
            return val

        g.terminal = True
        g.direction = direction
        return g


def bench_scenes(n: int = 32, seed: int = 2026, n_impacts: int = 10_000) -> dict[str, np.ndarray]:
    """A seeded random subset of ``n`` impacts of the headline sweep (impact parameters, arrays)."""
    imp = grid_parameters(headline_axes(n_impacts))
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(imp["v0"].size, size=min(n, imp["v0"].size), replace=False))
    return {k: imp[k][pick] for k in IMPACT_KEYS}


def headline_axes(n_impacts: int = 10_000) -> dict[str, Any]:
    """The headline sweep's axes: v0 x delta x (M5, M50), ``n_v0 = 2 n_delta``, about ``n_impacts``."""
    n_delta = max(1, round(math.sqrt(n_impacts / 4)))
    n_v0 = max(1, round(n_impacts / (2 * n_delta)))
    return {
        "v0": np.linspace(0.2, 3.0, n_v0),
        "delta": np.geomspace(1e-5, 2e-3, n_delta),
        "liquid": ["M5", "M50"],
    }


def rel_error(x, ref, v0) -> np.ndarray:
    """``|x - ref| / |ref|``, or ``|x| / |v0|`` where ``ref == 0``."""
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    den = np.where(ref != 0.0, np.abs(ref), np.abs(v0))
    return np.abs(x - ref) / den


def _user_loop(imp, rtol: float) -> SimpleNamespace:
    """The honest baseline (:func:`impact.bench_baseline.simulate_many`) as a result namespace."""
    return SimpleNamespace(**simulate_many(imp, rtol))


def _run(method: str, imp, rtol: float):
    if method == USER:
        return _user_loop(imp, rtol)
    if method == "batch":
        return simulate_batch(imp, rtol=rtol)
    if method.startswith("solve_ivp:"):
        return simulate_batch(imp, rtol=rtol, method=SolveIvpBackend(method.split(":", 1)[1]))
    return simulate_batch(imp, rtol=rtol, method=method)


def _errors(res, ref) -> dict[str, float]:
    e_de = rel_error(res.de_wet, ref.de_wet, res.v0)
    e_v3 = rel_error(res.v3, ref.v3, res.v0)
    same = np.asarray(res.outcome) == np.asarray(ref.outcome)
    return {
        "de_wet_median": float(np.median(e_de)),
        "de_wet_max": float(np.max(e_de)),
        "v3_median": float(np.median(e_v3)),
        "v3_max": float(np.max(e_v3)),
        "error": float(max(np.max(e_de), np.max(e_v3))),
        "outcomes_equal": bool(np.all(same)),
    }


def _timed(fn, repeats: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def work_precision(
    n_scenes: int = 32,
    tolerances: Sequence[float] = TOLERANCES,
    methods: Sequence[str] = (USER, *SCIPY_METHODS, "batch"),
    repeats: int = 3,
    seed: int = 2026,
    n_impacts: int = 10_000,
    log=print,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The work-precision rows (one per method and tolerance) and the references' own agreement."""
    imp = bench_scenes(n_scenes, seed, n_impacts)
    t0 = time.perf_counter()
    ref_dop = simulate_batch(imp, rtol=1e-12, method="DOP853")
    ref_info: dict[str, Any] = {"reference": "DOP853 rtol 1e-12 (Radau rtol 1e-12 for the DOP853 rows)"}
    ref_rad = None
    if "DOP853" in methods:
        ref_rad = simulate_batch(imp, rtol=1e-12, method="Radau")
        ref_info.update({f"dop853_vs_radau_{k}": v for k, v in _errors(ref_dop, ref_rad).items()})
    log(f"references at rtol 1e-12 on {n_scenes} impacts: {time.perf_counter() - t0:.1f} s")
    rows = []
    for method in methods:
        name = method if method in ("batch", USER) else f"solve_ivp:{method}"
        ref = ref_rad if method == "DOP853" else ref_dop
        for tol in tolerances:
            sec, res = _timed(lambda name=name, tol=tol: _run(name, imp, tol), repeats)
            row = {"method": method, "rtol": tol, "seconds_per_impact": sec / n_scenes,
                   "nfev_median": float(np.median(res.nfev)), **_errors(res, ref)}  # fmt: skip
            rows.append(row)
            log(_fmt_row(row))
    if "batch" in methods:
        base = _operating_points(rows)[0]
        at_base = [r for r in rows if r["method"] == "batch" and r["rtol"] == base["rtol"]]
        if at_base and at_base[0]["error"] > base["error"]:  # missed by round-off: refine the fast rows
            for k in REFINE:
                tol = base["rtol"] * 10.0 ** (-k / 16)
                sec, res = _timed(lambda tol=tol: _run("batch", imp, tol), repeats)
                row = {"method": "batch", "rtol": tol, "seconds_per_impact": sec / n_scenes,
                       "nfev_median": float(np.median(res.nfev)), **_errors(res, ref_dop)}  # fmt: skip
                rows.append(row)
                log(_fmt_row(row) + " (refined)")
                if row["error"] <= base["error"]:
                    break
    return rows, ref_info


_HEAD = f"{'method':<8} {'rtol':>7} {'dE_wet med':>10} {'dE_wet max':>10} {'v3 med':>9} {'v3 max':>9} "
_HEAD += f"{'ms/impact':>10} {'nfev':>6} outcomes"


def _fmt_row(r) -> str:
    return (
        f"{r['method']:<8} {r['rtol']:>7.2g} {r['de_wet_median']:>10.2e} {r['de_wet_max']:>10.2e} "
        f"{r['v3_median']:>9.2e} {r['v3_max']:>9.2e} {1e3 * r['seconds_per_impact']:>10.3f} "
        f"{r['nfev_median']:>6.0f} {'same' if r['outcomes_equal'] else 'DIFFER'}"
    )


def _fast_blocks(imp: Mapping[str, np.ndarray], rtol: float):
    """The fast integrator as ``impact sweep`` runs it: blocks of :data:`impact.sweep.DEFAULT_CHUNK`."""
    n = np.size(imp["v0"])
    parts = [simulate_batch({k: v[a : a + DEFAULT_CHUNK] for k, v in imp.items()}, rtol=rtol)
             for a in range(0, n, DEFAULT_CHUNK)]  # fmt: skip
    return BatchResult.concatenate(parts)


def _pick(rows, method, target) -> dict[str, Any] | None:
    ok = [r for r in rows if r["method"] == method and r["error"] <= target]
    return max(ok, key=lambda r: r["rtol"]) if ok else None


def _operating_points(rows: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any], dict | None]:
    """The baseline's row (the honest user loop at the loosest rtol within :data:`TARGET_ERROR`, else its
    most accurate: the tolerance scan), the fast integrator's (the loosest rtol with equal or better
    error, else its most accurate) and the package reference path's RK45 at the baseline's rtol."""
    user = USER if any(r["method"] == USER for r in rows) else "RK45"
    base = _pick(rows, user, TARGET_ERROR)
    if base is None:
        base = min((r for r in rows if r["method"] == user), key=lambda r: r["error"])
    fast = _pick(rows, "batch", base["error"])
    if fast is None:
        fast = min((r for r in rows if r["method"] == "batch"), key=lambda r: r["error"])
    package = [r for r in rows if r["method"] == "RK45" and r["rtol"] == base["rtol"]]
    return base, fast, (package[0] if package and user == USER else None)


@dataclass
class _Timings:
    """Wall and CPU seconds of the fast sweep's repeats (all threads, one thread) and of the loops."""

    fast_wall: list[float] = field(default_factory=list)
    fast_cpu: list[float] = field(default_factory=list)
    single_wall: list[float] = field(default_factory=list)
    base_wall: float = 0.0
    base_cpu: float = 0.0
    package_wall: float = 0.0
    package_cpu: float = 0.0


def _interleaved(imp, loop_idx, pkg_idx, base_rtol: float, fast_rtol: float, log):
    """All in the same run, interleaved so that a change of the machine's load hits every one: the fast
    sweep (all of ``imp``; all threads, then one) runs before, between the halves of and after the
    honest baseline loop (over ``loop_idx``), and the package's reference path over ``pkg_idx``.
    Returns the first fast result, the baseline's parts, the package loop's result and the timings."""
    n = imp["v0"].size
    full = {k: imp[k] for k in IMPACT_KEYS}
    tm = _Timings()
    base_parts = []
    threads = numba.get_num_threads()

    def run_fast():
        w, c = time.perf_counter(), time.process_time()
        res = _fast_blocks(full, fast_rtol)
        tm.fast_wall.append(time.perf_counter() - w)
        tm.fast_cpu.append(time.process_time() - c)
        numba.set_num_threads(1)
        try:
            w1 = time.perf_counter()
            _fast_blocks(full, fast_rtol)
            tm.single_wall.append(time.perf_counter() - w1)
        finally:
            numba.set_num_threads(threads)
        log(
            f"fast compiled integrator (blocks of {DEFAULT_CHUNK}, as impact sweep runs), "
            f"rtol {fast_rtol:g}: "
            f"{n} impacts in {tm.fast_wall[-1]:.3f} s on {threads} threads (cpu {tm.fast_cpu[-1]:.3f} s),"
            " "
            f"{tm.single_wall[-1]:.3f} s on 1 thread"
        )
        return res

    res_fast = run_fast()
    for half in np.array_split(loop_idx, 2):
        w, c = time.perf_counter(), time.process_time()
        base_parts.append(_user_loop({k: imp[k][half] for k in IMPACT_KEYS}, base_rtol))
        tm.base_wall += time.perf_counter() - w
        tm.base_cpu += time.process_time() - c
        done_n = sum(np.size(r.v0) for r in base_parts)
        log(f"user solve_ivp(RK45) loop, rtol {base_rtol:g}: {done_n} of {loop_idx.size} impacts, "
            f"{tm.base_wall:.1f} s so far")  # fmt: skip
        run_fast()
    w, c = time.perf_counter(), time.process_time()
    package = simulate_batch({k: imp[k][pkg_idx] for k in IMPACT_KEYS}, rtol=base_rtol,
                             method=SolveIvpBackend("RK45"))  # fmt: skip
    tm.package_wall, tm.package_cpu = time.perf_counter() - w, time.process_time() - c
    log(f"package reference path, solve_ivp(RK45) over impact.model.rhs, rtol {base_rtol:g}: "
        f"{pkg_idx.size} impacts in {tm.package_wall:.1f} s")  # fmt: skip
    return res_fast, base_parts, package, tm


def jit_cost(log=print) -> dict[str, float]:
    """The JIT's cost, in two fresh processes that run one small batch: the first with an empty numba
    cache (it compiles everything), the second with that cache (it only loads it) [s, wall]."""
    import subprocess
    import tempfile

    code = ("import time; t = time.perf_counter(); from impact.chain import simulate_batch; "
            "from impact.scene import Scene; simulate_batch(Scene.make('M50', delta=5e-4).params()); "
            "print(time.perf_counter() - t)")  # fmt: skip
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for key in ("first_process_seconds", "cached_process_seconds"):
            run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                 check=True)  # fmt: skip
            out[key] = float(run.stdout.strip().splitlines()[-1])
    out["compile_seconds"] = out["first_process_seconds"] - out["cached_process_seconds"]
    log(f"JIT: a fresh process with an empty numba cache takes {out['first_process_seconds']:.1f} s to "
        f"import and run one impact, with the cache {out['cached_process_seconds']:.1f} s (compile cost "
        f"{out['compile_seconds']:.1f} s, paid once per machine and source change)")
    return out


def _timed_record(method: str, row: Mapping[str, Any], **timing: Any) -> dict[str, Any]:
    """One timed row of the headline's JSON: its method and rtol, the timings, then the row's other
    keys (errors, nfev, ...)."""
    rest = {k: v for k, v in row.items() if k not in ("method", "rtol")}
    return {"method": method, "rtol": row["rtol"], **timing, **rest}


def headline(
    rows: list[dict[str, Any]],
    n_impacts: int = 10_000,
    baseline_sample: int | None = None,
    seed: int = 7,
    log=print,
) -> dict[str, Any]:
    """Time the headline sweep all ways (see the module docstring); returns the JSON-ready result."""
    base, fast, pkg_row = _operating_points(rows)
    axes = headline_axes(n_impacts)
    imp = grid_parameters(axes)
    n = imp["v0"].size
    rng = np.random.default_rng(seed)
    loop_idx = np.arange(n)
    if baseline_sample and baseline_sample < n:
        loop_idx = np.sort(rng.choice(n, size=baseline_sample, replace=False))
    pkg_idx = np.sort(rng.choice(n, size=min(PACKAGE_SAMPLE, n), replace=False))
    res_fast, base_parts, package, tm = _interleaved(imp, loop_idx, pkg_idx, base["rtol"], fast["rtol"], log)
    res_base_v3 = np.concatenate([r.v3 for r in base_parts])
    res_base_outcome = np.concatenate([r.outcome for r in base_parts])
    base_s = tm.base_wall * n / loop_idx.size
    base_cpu_s = tm.base_cpu * n / loop_idx.size
    fast_s, fast_cpu_s = statistics.median(tm.fast_wall), statistics.median(tm.fast_cpu)
    single_s = statistics.median(tm.single_wall)
    pkg_s = tm.package_wall * n / pkg_idx.size
    extrapolated = loop_idx.size < n
    note = f" -> EXTRAPOLATED to {n} impacts: {base_s:.1f} s" if extrapolated else ""
    log(
        f"user solve_ivp(RK45) loop, rtol {base['rtol']:g}: {loop_idx.size} impacts in {tm.base_wall:.1f} s "
        f"(cpu {tm.base_cpu:.1f} s){note}"
    )
    pos = loop_idx
    agree = float(np.max(rel_error(res_fast.v3[pos], res_base_v3, res_fast.v0[pos])))
    full = {k: imp[k] for k in IMPACT_KEYS}
    check = outcome_check(full, res_fast.outcome, (pos, res_base_outcome), log=log)
    return {
        "speedup": base_s / fast_s,
        "baseline_error": base["error"],
        "fast_error": fast["error"],
        "n_impacts": int(n),
        "axes": {
            "v0": [float(axes["v0"][0]), float(axes["v0"][-1]), len(axes["v0"])],
            "delta": [float(axes["delta"][0]), float(axes["delta"][-1]), len(axes["delta"])],
            "liquid": list(axes["liquid"]),
        },  # fmt: skip
        "baseline": _timed_record(
            "solve_ivp(method='RK45') per impact over a plain-float RHS (impact.bench_baseline)", base,
            seconds=base_s, seconds_measured=tm.base_wall, cpu_seconds=base_cpu_s,
            impacts_timed=int(loop_idx.size), extrapolated=extrapolated),
        "package_baseline": _timed_record(
            "solve_ivp(method='RK45') per impact over impact.model.rhs (the reference path)",
            {**(pkg_row or {}), "rtol": base["rtol"]}, seconds=pkg_s, seconds_measured=tm.package_wall,
            impacts_timed=int(pkg_idx.size), extrapolated=bool(pkg_idx.size < n)),
        "fast": _timed_record(
            "impact.batch (compiled Dormand-Prince 5(4), prange over impacts)", fast,
            seconds=fast_s, seconds_repeats=tm.fast_wall, cpu_seconds=fast_cpu_s,
            threads=int(numba.get_num_threads()), single_thread_seconds=single_s,
            single_thread_repeats=tm.single_wall, impacts_timed=int(n)),
        "fast_vs_baseline_v3_max": agree,
        "outcomes_equal_fast_vs_baseline": bool(np.all(res_fast.outcome[pos] == res_base_outcome)),
        "outcomes_equal_fast_vs_package": bool(np.all(res_fast.outcome[pkg_idx] == package.outcome)),
        "speedup_cpu": base_cpu_s / fast_cpu_s,
        "speedup_single_core": base_s / single_s,
        "speedup_vs_package": pkg_s / fast_s,
        "outcome_check": check,
    }


def outcome_check(
    imp: Mapping[str, np.ndarray], outcome, baseline=None, *, sample: int = 200, seed: int = 3, log=print
) -> dict[str, Any]:
    """How many impacts of a sweep (impact parameters ``imp``, outcomes ``outcome``) are misclassified
    against a tight reference, and which.

    The reference: the batch integrator at :data:`REFERENCE_RTOL` over every impact, checked by LSODA
    at the same rtol per impact (another method, the reference path) wherever it matters: every impact
    whose outcome differs from the reference's, every one near the capture threshold (a rebound slower
    than 1 % of v0, a capture whose apex comes within 10 % of the static rupture distance) and a random
    ``sample``; LSODA's outcome is the reference's where the two differ. The apex check counts the
    reference's captures whose apex lies at or above the static rupture distance (a rupture it missed;
    0 if the events are located right). ``baseline`` (positions, outcomes) is checked as well.
    """
    ref = _fast_blocks(imp, REFERENCE_RTOL)
    want = np.asarray(ref.outcome, dtype=object).copy()
    h0 = fl.static_rupture_distance(imp["theta3"], imp["V_b"])
    held = (want == "captured") & np.isfinite(ref.h3)
    near = (want == "rebound") & (np.abs(ref.v3) < 0.01 * np.abs(ref.v0)) | held & (ref.h3 > 0.9 * h0)
    check = near | (np.asarray(outcome) != want)
    if baseline is not None:
        check[baseline[0]] |= np.asarray(baseline[1]) != want[baseline[0]]
    rng = np.random.default_rng(seed)
    check[rng.choice(want.size, size=min(sample, want.size), replace=False)] = True
    idx = np.nonzero(check)[0]
    lsoda = simulate_batch({k: v[idx] for k, v in imp.items()}, method="LSODA", rtol=REFERENCE_RTOL)
    settled = lsoda.outcome != want[idx]
    want[idx] = lsoda.outcome
    wrong = np.nonzero(np.asarray(outcome) != want)[0]
    out = {
        "reference": f"batch rtol {REFERENCE_RTOL:g}, checked by LSODA rtol {REFERENCE_RTOL:g} on {idx.size} "
        f"impacts (near the capture threshold, disagreeing, {sample} at random)",
        "misclassified": int(wrong.size),
        "examples": [{"v0": float(-imp["v0"][j]), "delta": float(imp["delta"][j]), "mu": float(imp["mu"][j]),
                      "outcome": str(outcome[j]), "reference": str(want[j]), "reference_v3": float(ref.v3[j])}
                     for j in wrong[:10]],  # fmt: skip
        "reference_settled_by_lsoda": int(settled.sum()),
        "apex_violations": int(np.sum(held & (ref.h3 >= h0))),
    }
    if baseline is not None:
        out["baseline_misclassified"] = int(np.sum(np.asarray(baseline[1]) != want[baseline[0]]))
    log(f"outcomes against the tight reference ({out['reference']}): {out['misclassified']} misclassified"
        + (f", baseline {out['baseline_misclassified']}" if baseline is not None else ""))
    return out


def _plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for method in dict.fromkeys(r["method"] for r in rows):
        rs = [r for r in rows if r["method"] == method]
        err = [max(r["error"], 1e-17) for r in rs]
        ax.loglog(err, [1e3 * r["seconds_per_impact"] for r in rs], "o-", label=method)
        for r, e in zip(rs, err, strict=True):
            ax.annotate(f"{r['rtol']:.0e}", (e, 1e3 * r["seconds_per_impact"]), fontsize=6)
    ax.axvline(TARGET_ERROR, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("max relative error of dE_wet and v3 (vs. a reference at rtol 1e-12)")
    ax.set_ylabel("time per impact [ms]")
    ax.set_title("Work-precision of the impact integrators")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def run_bench(
    out_dir: str | os.PathLike[str] = _OUTPUT,
    *,
    n_scenes: int = 32,
    tolerances: Sequence[float] = TOLERANCES,
    repeats: int = 3,
    n_impacts: int = 10_000,
    baseline_sample: int | None = None,
    methods: Sequence[str] = (USER, *SCIPY_METHODS, "batch"),
    quiet: bool = False,
    jit: bool = True,
) -> dict[str, Any]:
    """Run the whole benchmark, write ``impact_bench.{txt,json,png}`` to ``out_dir``, return the result."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lines: list[str] = []

    def log(s=""):
        lines.append(s)
        if not quiet:
            print(s, file=sys.stderr, flush=True)

    log(
        f"work-precision on {n_scenes} random impacts of the headline sweep (v0 0.2-3 m/s, delta 10 um-2 mm,"
        f" M5 and M50); time = median of {repeats} repeats; batch = the {n_scenes} impacts as one batch"
    )
    log(_HEAD)
    rows, ref_info = work_precision(
        n_scenes, tolerances, methods=methods, repeats=repeats, n_impacts=n_impacts, log=log
    )
    if "dop853_vs_radau_error" in ref_info:
        log(f"reference agreement DOP853 vs Radau at 1e-12: max {ref_info['dop853_vs_radau_error']:.2e}")
    head = headline(rows, n_impacts=n_impacts, baseline_sample=baseline_sample, log=log)
    head["jit"] = jit_cost(log) if jit else None
    b, f, pk = head["baseline"], head["fast"], head["package_baseline"]
    extra = f" (EXTRAPOLATED from {b['impacts_timed']} impacts)" if b["extrapolated"] else ""
    log(
        f"HEADLINE {head['n_impacts']} impacts: user solve_ivp(RK45) loop at rtol {b['rtol']:g} "
        f"{b['seconds']:.1f} s{extra}"
        f" vs fast compiled at rtol {f['rtol']:g} {f['seconds']:.3f} s on {f['threads']} threads "
        f"(median of 3, interleaved): speedup {head['speedup']:.0f}x (cpu time: {head['speedup_cpu']:.0f}x; "
        f"single thread {f['single_thread_seconds']:.3f} s: {head['speedup_single_core']:.0f}x); "
        f"max relative error baseline {head['baseline_error']:.2e}, fast {head['fast_error']:.2e} "
        f"(the table's {n_scenes} random impacts of the sweep vs a reference at rtol 1e-12); "
        f"package reference path (solve_ivp over model.rhs) {pk['seconds']:.1f} s (extrapolated from "
        f"{pk['impacts_timed']}): {head['speedup_vs_package']:.0f}x; misclassified "
        f"{head['outcome_check']['misclassified']}"
    )  # fmt: skip
    result = {**head, "table": rows, "reference": ref_info, "machine": {"cpus": os.cpu_count(),
              "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}}  # fmt: skip
    (out / "impact_bench.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out / "impact_bench.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    _plot(rows, out / "impact_bench.png")
    return result
