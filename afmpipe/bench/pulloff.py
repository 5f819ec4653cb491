"""``afmpipe bench pulloff``: accuracy against speed of the pull-off methods.

Two parts, both on curves from :func:`afmpipe.synth.synth_retract_curves` with known F_crit:

1. **Error against S/N.** For S/N from 3 to 1000, each case class of :data:`SHAPES` (``clean``;
   ``tilt+drift``: tilt and drift each uniform in +-10 % of F_crit over the retract; ``multi``:
   2-3 rupture events; and, each tilted and drifting too, ``tether``: a sawtooth whose deepest
   tooth is not its last; ``narrow_dip``: 25 adhesive samples, narrower than a block;
   ``slow_recovery``: a well with a slow exponential tail; ``quantised``: an export rounded to
   1.5 noise sigmas; ``no_contact``: a ramp that never touched, only ringing) and each method:
   median and 95th percentile of |F_crit,est / F_crit,true - 1|, the median of the signed error
   (the estimator's bias), the fractions of curves with a finite result, with a quality flag and
   admitted by the default quality policy, whether the rupture events were counted right, and
   microseconds per curve.
2. **A force map** of 10^4 curves x 2048 samples (1024 approach + 1024 retract, segments labelled):
   the default method's time against one plain NumPy pass over the same array
   (``force.min(axis=1)``, the cheapest full pass; ``force.mean(axis=1)`` is shown too) and against
   a straightforward per-curve Python loop (per curve: retract mask, ``argmin``, ``np.polyfit`` of
   the far half after the minimum, baseline minus minimum -- what a user would write first).

Times are the best of ``repeat`` runs (the force-map timings interleaved, best of at least 7);
the kernels of :mod:`afmpipe.pulloff` are compiled (numba, cached on disk), and the time of the
process's first call, which loads or compiles them, is reported apart (``t_first_call_s``).
A benchmark prints a table; it asserts nothing.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..pulloff import DEFAULT_METHOD, METHODS, pulloff_arrays
from ..synth import synth_retract_curves

__all__ = ["run_bench", "format_table", "loop_reference", "main", "SNRS", "QUICK"]

SNRS = (3, 5, 10, 20, 50, 100, 300, 1000)
#: The case classes: the demo's shapes, then those real instruments show (each with tilt and drift
#: uniform in +-10 % of F_crit, as ``tilt+drift``).
SHAPES = ("clean", "tilt+drift", "multi", "tether", "narrow_dip", "slow_recovery", "quantised", "no_contact")
#: The arguments of :func:`run_bench` for a smoke run (``afmpipe bench pulloff --quick``).
QUICK = {"n_curves": 100, "map_curves": 1000, "repeat": 1, "snrs": (3, 10, 1000)}


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def loop_reference(force: np.ndarray, z: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """The straightforward per-curve loop: minimum of the retract minus a polyfit baseline."""
    out = np.full(force.shape[0], np.nan)
    for i in range(force.shape[0]):
        r = seg[i] == 2
        y, zz = force[i, r], z[i, r]
        j = int(np.argmin(y))
        tail = slice(j + (y.size - j) // 2, y.size)
        if y.size - j < 8:
            continue
        p = np.polyfit(zz[tail], y[tail], 1)
        out[i] = np.polyval(p, zz[j]) - y[j]
    return out


def _first_call() -> float:
    """Time of this process's first pull-off (10 curves): loading the compiled kernels from numba's
    on-disk cache, or compiling them where the cache is empty or stale (the first run on a machine);
    every later call pays neither."""
    sc = synth_retract_curves(np.full(10, 1e-6), 512, 50.0, rng=np.random.default_rng(0))
    t = time.perf_counter()
    pulloff_arrays(sc.force, sc.piezo_height)
    return time.perf_counter() - t


def _shape_args(shape: str, n: int, rng: np.random.Generator) -> dict[str, Any]:
    if shape in ("clean", "multi"):
        return {"tilt": 0.0, "drift": 0.0, "kind": shape}
    kind = "clean" if shape == "tilt+drift" else shape
    return {"tilt": rng.uniform(-0.1, 0.1, n), "drift": rng.uniform(-0.1, 0.1, n), "kind": kind}


def _row(shape: str, snr: float, method: str, res: dict, sc, t: float, n_curves: int) -> dict[str, Any]:
    """One table row: the error against the truth (signed median = the estimator's bias), the
    fractions with a pull-off force, with any quality flag and admitted by the default quality
    policy (``usable``; for ``no_contact`` curves it should be 0), and the time."""
    from ..quality import QualityPolicy, verdict

    ratio = res["f_crit"] / sc.f_crit - 1.0
    rel = np.abs(ratio)
    ok = np.isfinite(rel)
    usable = verdict(QualityPolicy(), f_crit=res["f_crit"], rh=np.full(n_curves, 50.0),
                     quality=res["quality"]).usable
    return {
        "shape": shape,
        "snr": float(snr),
        "method": method,
        "median_rel_error": float(np.median(rel[ok])) if ok.any() else float("nan"),
        "p95_rel_error": float(np.percentile(rel[ok], 95)) if ok.any() else float("nan"),
        "bias": float(np.median(ratio[ok])) if ok.any() else float("nan"),
        "finite_fraction": float(np.isfinite(res["f_crit"]).mean()),
        "flagged": float(np.mean(res["quality"] != 0)),
        "usable": float(usable.mean()),
        "event_count_correct": float(np.mean(res["n_events"] == sc.n_events)),
        "us_per_curve": 1e6 * t / n_curves,
    }


def _accuracy(
    rng: np.random.Generator,
    n_curves: int,
    n_samples: int,
    snrs: tuple[float, ...],
    methods: tuple[str, ...],
    repeat: int,
) -> list[dict[str, Any]]:
    """Part 1: error and time of each method against S/N, for each curve shape (one row each)."""
    rows = []
    for shape in SHAPES:
        for snr in snrs:
            f = rng.uniform(0.2e-6, 2.0e-6, n_curves)
            sc = synth_retract_curves(f, n_samples, snr, rng=rng, **_shape_args(shape, n_curves, rng))
            for method in methods:
                res = pulloff_arrays(sc.force, sc.piezo_height, method=method)
                t = _best(lambda m=method, s=sc: pulloff_arrays(s.force, s.piezo_height, method=m), repeat)
                rows.append(_row(shape, snr, method, res, sc, t, n_curves))
    return rows


def _force_map_arrays(rng: np.random.Generator, map_curves: int, map_samples: int):
    """The force map: tilted retracts at S/N 50, each after its mirror image as the approach."""
    f = rng.uniform(0.2e-6, 2.0e-6, map_curves)
    half = map_samples // 2
    sc = synth_retract_curves(f, half, 50.0, rng=rng, tilt=rng.uniform(-0.1, 0.1, map_curves))
    force = np.empty((map_curves, map_samples))
    force[:, :half] = sc.force[:, ::-1]  # approach: the retract mirrored (labelled approach, not used)
    force[:, half:] = sc.force
    z = np.concatenate([sc.piezo_height[:, ::-1], sc.piezo_height], axis=1)
    seg = np.zeros((map_curves, map_samples), dtype=np.int8)
    seg[:, half:] = 2
    return sc, force, z, seg


def _force_map(
    rng: np.random.Generator, map_curves: int, map_samples: int, methods: tuple[str, ...], repeat: int
) -> dict[str, Any]:
    """Part 2: the default method on a force map against one NumPy pass and a per-curve loop."""
    sc, force, z, seg = _force_map_arrays(rng, map_curves, map_samples)
    # interleaved, best of several: a busy machine slows all three alike; CPU time beside wall time
    t_min = t_mean = t_default = c_min = c_default = np.inf
    for _ in range(max(repeat, 7)):
        c0 = time.process_time()
        t_min = min(t_min, _best(lambda: force.min(axis=1), 1))
        c1 = time.process_time()
        t_mean = min(t_mean, _best(lambda: force.mean(axis=1), 1))
        c2 = time.process_time()
        t_default = min(t_default, _best(lambda: pulloff_arrays(force, z, seg, method=DEFAULT_METHOD), 1))
        c3 = time.process_time()
        c_min, c_default = min(c_min, c1 - c0), min(c_default, c3 - c2)
    t_methods = {
        m: _best(lambda m=m: pulloff_arrays(force, z, seg, method=m), repeat) for m in methods
    }
    n_loop = min(map_curves, 2000)
    t_loop = _best(lambda: loop_reference(force[:n_loop], z[:n_loop], seg[:n_loop]), 1) * map_curves / n_loop
    res = pulloff_arrays(force, z, seg, method=DEFAULT_METHOD)
    rel = np.abs(res["f_crit"] / sc.f_crit - 1.0)
    loop_rel = np.abs(loop_reference(force[:n_loop], z[:n_loop], seg[:n_loop]) / sc.f_crit[:n_loop] - 1.0)
    return {
        "n_curves": map_curves,
        "n_samples": map_samples,
        "snr": 50.0,
        "numpy_pass": "force.min(axis=1)",
        "t_numpy_pass_s": t_min,
        "t_numpy_mean_s": t_mean,
        "default_method": DEFAULT_METHOD,
        "t_default_s": t_default,
        "t_methods_s": t_methods,
        "t_loop_s": t_loop,
        "loop_timed_on": n_loop,
        "ratio_to_numpy_pass": t_default / t_min,
        "ratio_to_numpy_mean": t_default / t_mean,
        "ratio_to_numpy_pass_cpu_time": c_default / c_min,
        "ratio_to_loop": t_default / t_loop,
        "speedup_over_loop": t_loop / t_default,
        "median_rel_error_default": float(np.nanmedian(rel)),
        "median_rel_error_loop": float(np.nanmedian(loop_rel)),
    }


def run_bench(
    *,
    n_curves: int = 2000,
    n_samples: int = 1024,
    map_curves: int = 10_000,
    map_samples: int = 2048,
    repeat: int = 3,
    seed: int = 20260302,
    snrs: tuple[float, ...] = SNRS,
    methods: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """Run both parts; returns a JSON-able dict (``ratio_to_numpy_pass`` at the top level)."""
    rng = np.random.default_rng(seed)
    methods = tuple(methods or METHODS)
    t_first = _first_call()
    rows = _accuracy(rng, n_curves, n_samples, snrs, methods, repeat)
    force_map = _force_map(rng, map_curves, map_samples, methods, repeat)
    return {
        "benchmark": "pulloff",
        "curves_per_point": n_curves,
        "samples_per_retract": n_samples,
        "methods": {m: METHODS[m] for m in methods},
        "accuracy": rows,
        "force_map": force_map,
        "ratio_to_numpy_pass": force_map["ratio_to_numpy_pass"],
        "t_first_call_s": t_first,
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "processor": platform.machine()},
    }


def format_table(result: dict[str, Any]) -> str:
    """The result as a plain-text table."""
    lines = [
        f"pull-off benchmark: {result['curves_per_point']} curves x {result['samples_per_retract']} "
        "samples per point; |error| = |F_est / F_true - 1|",
        f"{'shape':<13} {'S/N':>6} {'method':<6} {'median':>9} {'p95':>9} {'bias':>9} {'finite':>7} "
        f"{'flagged':>7} {'usable':>7} {'events ok':>9} {'us/curve':>9}",
    ]
    for r in result["accuracy"]:
        lines.append(
            f"{r['shape']:<13} {r['snr']:>6g} {r['method']:<6} {100 * r['median_rel_error']:>8.3f}% "
            f"{100 * r['p95_rel_error']:>8.3f}% {100 * r['bias']:>+8.3f}% {r['finite_fraction']:>7.3f} "
            f"{r['flagged']:>7.3f} {r['usable']:>7.3f} {r['event_count_correct']:>9.3f} "
            f"{r['us_per_curve']:>9.2f}"
        )
    fm = result["force_map"]
    lines += [
        "",
        f"force map {fm['n_curves']} x {fm['n_samples']} (S/N {fm['snr']:g}):",
        f"  one NumPy pass ({fm['numpy_pass']}): {1e3 * fm['t_numpy_pass_s']:.1f} ms"
        f"   (force.mean(axis=1): {1e3 * fm['t_numpy_mean_s']:.1f} ms)",
        f"  default method '{fm['default_method']}': {1e3 * fm['t_default_s']:.1f} ms"
        f" = {fm['ratio_to_numpy_pass']:.1f} x the NumPy pass ({fm['ratio_to_numpy_mean']:.1f} x the mean;"
        f" CPU time {fm['ratio_to_numpy_pass_cpu_time']:.1f} x)",
    ]
    for m, t in fm["t_methods_s"].items():
        lines.append(f"  method '{m}': {1e3 * t:.1f} ms")
    lines += [
        f"  first call in this process (compiled kernels loaded from numba's cache, or compiled): "
        f"{1e3 * result['t_first_call_s']:.0f} ms",
        f"  per-curve Python loop (timed on {fm['loop_timed_on']} curves, scaled): "
        f"{1e3 * fm['t_loop_s']:.0f} ms"
        f"  -> default is {fm['speedup_over_loop']:.1f} x faster (ratio {fm['ratio_to_loop']:.3f})",
        f"  median |error|: default {100 * fm['median_rel_error_default']:.3f}%, loop "
        f"{100 * fm['median_rel_error_loop']:.3f}%",
    ]
    return "\n".join(lines)


def main(json_out: bool = False, out_dir: str | Path = "processed", **kwargs: Any) -> dict[str, Any]:
    """Run (``kwargs`` as for :func:`run_bench`), print (table or JSON) and write
    ``OUT_DIR/bench_pulloff.{json,txt}``."""
    result = run_bench(**kwargs)
    text = format_table(result)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_pulloff.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    (out / "bench_pulloff.txt").write_text(text + "\n", encoding="utf-8")
    print(json.dumps(result, indent=2) if json_out else text)
    return result
