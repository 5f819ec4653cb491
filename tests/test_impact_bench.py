"""The work-precision benchmark: its baseline backend, its error measure, and a tiny end-to-end run.

Benchmarks are programs, not timed assertions: nothing here asserts a speed.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from impact.bench import USER, SolveIvpBackend, bench_scenes, headline_axes, rel_error, run_bench
from impact.bench_baseline import simulate_many
from impact.chain import simulate_batch
from impact.scene import Scene


def test_solve_ivp_baseline_is_the_same_model_as_the_reference_path():
    imp = bench_scenes(4, seed=1, n_impacts=400)
    a = simulate_batch(imp, rtol=1e-9, method=SolveIvpBackend("RK45"))
    b = simulate_batch(imp, rtol=1e-11, method="DOP853")
    assert list(a.outcome) == list(b.outcome)
    assert np.max(rel_error(a.v3, b.v3, a.v0)) < 1e-6


def test_the_honest_baseline_agrees_with_the_package_on_random_scenes():
    # the plain-float solve_ivp loop is an independent transcription of the model: same outcomes, and
    # v3 and dE_wet within its tolerance of a tight reference solved by the package with another method
    imp = bench_scenes(16, seed=4, n_impacts=10_000)
    ref = simulate_batch(imp, rtol=1e-11, method="DOP853")
    user = simulate_many(imp, rtol=1e-9)
    assert list(user["outcome"]) == list(ref.outcome)
    assert np.max(rel_error(user["v3"], ref.v3, ref.v0)) < 1e-6
    assert np.max(rel_error(user["de_wet"], ref.de_wet, ref.v0)) < 1e-6
    np.testing.assert_allclose(user["v1"], ref.v1, rtol=1e-6)


def test_the_honest_baseline_finds_a_rupture_just_before_the_apex():
    # M50 on a 0.5 mm film just above the capture threshold (0.366 m/s, issue 14): both roots of the
    # rupture function can fall in one step; the user's apex check must still see the rebound
    imp = Scene.make("M50", delta=0.5e-3, v0=0.3665).params()
    ref = simulate_batch(imp, rtol=1e-11, method="LSODA")
    user = simulate_many({k: np.array([v]) for k, v in imp.items()}, rtol=1e-8)
    assert user["outcome"][0] == ref.outcome[0]


def test_rel_error_falls_back_to_v0_where_the_reference_is_zero():
    np.testing.assert_allclose(rel_error([1.1, 0.01], [1.0, 0.0], [-2.0, -2.0]), [0.1, 0.005])


def test_headline_axes_have_ten_thousand_impacts():
    ax = headline_axes(10_000)
    assert len(ax["v0"]) * len(ax["delta"]) * len(ax["liquid"]) == 10_000
    assert ax["liquid"] == ["M5", "M50"]


def test_tiny_bench_run_writes_table_json_and_png(tmp_path):
    res = run_bench(
        tmp_path,
        n_scenes=3,
        tolerances=(1e-5, 1e-8),
        repeats=1,
        n_impacts=40,
        methods=(USER, "RK45", "batch"),
        quiet=True,
        jit=False,
    )
    for key in ("speedup", "baseline_error", "fast_error"):
        assert np.isfinite(res[key])
    assert {r["method"] for r in res["table"]} == {USER, "RK45", "batch"}
    assert res["baseline"]["rtol"] in (1e-5, 1e-8) and res["package_baseline"]["impacts_timed"] > 0
    assert res["fast"]["single_thread_seconds"] > 0 and res["outcome_check"]["misclassified"] == 0
    assert all(r["outcomes_equal"] for r in res["table"])
    assert res["fast_error"] <= res["baseline_error"] * 1.01
    saved = json.loads((tmp_path / "impact_bench.json").read_text())
    assert saved["speedup"] == pytest.approx(res["speedup"])
    assert (tmp_path / "impact_bench.png").stat().st_size > 1000
    assert "HEADLINE" in (tmp_path / "impact_bench.txt").read_text()


def test_scene_default_is_the_papers_case():
    # [paper] section 4: d = 5.5 mm, rho_s = 2580 kg/m^3, e_dry = 0.985, h_r = 5 um, M5; beta, theta =
    # 120, 111 deg in stage I and 80, 10 deg in stage III
    s = Scene()
    assert s.d == pytest.approx(5.5e-3)
    assert s.density == pytest.approx(2580.0)
    assert s.e_dry == pytest.approx(0.985) and s.h_r == pytest.approx(5e-6)
    assert s.liquid.name == "M5"
    np.testing.assert_allclose(np.degrees([s.beta1, s.theta1, s.beta3, s.theta3]), [120, 111, 80, 10])


@pytest.mark.slow
def test_bench_every_method(tmp_path):
    res = run_bench(tmp_path, n_scenes=3, tolerances=(1e-5, 1e-8), repeats=1, n_impacts=40, quiet=True)
    assert {r["method"] for r in res["table"]} == {USER, "RK45", "DOP853", "Radau", "LSODA", "batch"}
    assert res["jit"]["first_process_seconds"] >= res["jit"]["cached_process_seconds"]
    assert all(r["outcomes_equal"] for r in res["table"])
    assert res["reference"]["dop853_vs_radau_error"] < 1e-9


def test_the_fast_row_has_equal_or_better_error_literally():
    # a fast row at the baseline's rtol that is worse by round-off (1e-4 relative) is not "equal error"
    from impact.bench import USER, _operating_points

    def row(method, rtol, error):
        return {"method": method, "rtol": rtol, "error": error}

    rows = [row(USER, 1e-7, 2e-6), row(USER, 1e-8, 1.3486e-7), row("batch", 1e-8, 1.3488e-7),
            row("batch", 5.6e-9, 1.3486e-7), row("batch", 1e-9, 1.1e-8)]  # fmt: skip
    base, fast, _ = _operating_points(rows)
    assert base["rtol"] == 1e-8
    assert fast["rtol"] == 5.6e-9 and fast["error"] <= base["error"]
