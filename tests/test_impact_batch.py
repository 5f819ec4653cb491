"""The batch integrator (impact.batch, through impact.chain.simulate_batch) against the reference path.

References are independent solves: scipy's DOP853 at rtol 1e-11 through :func:`impact.chain.simulate`,
one impact at a time; the outcome must be identical and v3, dE_wet within the asked tolerance. The
batch integrator uses RK45's tableau and controller, so against ``simulate(method="RK45")`` at the same
rtol it must agree to round-off (same steps, same events), a much stronger check.
"""

from __future__ import annotations

import numpy as np
import pytest
from impact_cases import random_scenes, stack

from impact import solvers
from impact.batch import BatchBackend
from impact.chain import OUTCOMES, simulate, simulate_batch
from impact.model import IMPACT_KEYS, STAGE_EVENTS, choose_regime, initial_state, rhs, stage_params
from impact.scene import Scene

HARD = {
    "viscous 1 Pa s": Scene.make("M5", mu=1.0),
    "slow, captured": Scene.make("M50", v0=0.02),
    "thinner than h_r": Scene.make("M5", delta=1e-6),
    "dry": Scene.make("M5", delta=0.0),
    "h_r 1 nm": Scene.make("M5", h_r=1e-9),
    "v0 10 m/s": Scene.make("M5", v0=10.0),
    "e_dry 0": Scene.make("M5", e_dry=0.0),
    "e_dry 1": Scene.make("M50", e_dry=1.0),
}


def test_registered_and_usable_through_simulate():
    assert isinstance(solvers.get_backend("batch"), BatchBackend)
    s = Scene.make("M50")
    a = simulate(s.params(), method="batch", rtol=1e-8)
    b = simulate(s.params(), method="RK45", rtol=1e-8)
    assert a.outcome == b.outcome == "rebound"
    assert a.v3 == pytest.approx(b.v3, rel=1e-10)
    assert a.nsteps == b.nsteps


@pytest.mark.parametrize("rtol", [1e-5, 1e-8])
def test_same_steps_as_rk45_onrandom_scenes(rtol):
    imp = stack(random_scenes(24, seed=7))
    fast = simulate_batch(imp, rtol=rtol)
    ref = simulate_batch(imp, rtol=rtol, method="RK45")  # the per-impact loop through simulate
    assert list(fast.outcome) == list(ref.outcome)
    np.testing.assert_array_equal(fast.nsteps, ref.nsteps)
    np.testing.assert_array_equal(fast.switches, ref.switches)
    for name in ("v1", "v2", "v3"):
        np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast.de_wet, ref.de_wet, rtol=0, atol=1e-9 * fast.e0.max())


def test_agrees_with_a_tight_other_method_within_tolerance():
    scenes = random_scenes(20, seed=11)
    imp = stack(scenes)
    tol = 1e-6  # asked: error of v3 / |v0| and dE_wet / E0
    fast = simulate_batch(imp, rtol=1e-3 * tol)
    ref = simulate_batch(imp, rtol=1e-11, method="DOP853")
    assert list(fast.outcome) == list(ref.outcome)
    assert set(fast.outcome) <= set(OUTCOMES)
    assert np.max(np.abs(fast.v3 - ref.v3) / np.abs(fast.v0)) < tol
    assert np.max(np.abs(fast.de_wet - ref.de_wet) / fast.e0) < tol
    assert np.max(fast.closure / fast.e0) < 1e-6


def test_hard_cases_outcomes_and_values():
    scenes = list(HARD.values())
    imp = stack(scenes)
    fast = simulate_batch(imp, rtol=1e-9)
    ref = simulate_batch(imp, rtol=1e-11, method="DOP853")
    assert list(fast.outcome) == list(ref.outcome), dict(zip(HARD, fast.outcome, strict=True))
    assert np.all(np.isfinite(fast.v3))
    assert np.max(np.abs(fast.v3 - ref.v3) / np.abs(fast.v0)) < 1e-6
    dry = list(HARD).index("dry")
    assert fast.e_wet[dry] == pytest.approx(HARD["dry"].e_dry)
    assert fast.outcome[list(HARD).index("e_dry 0")] == "captured"


def test_batch_mixes_dry_stalled_and_rebound():
    # scalars broadcast against arrays; a strong meniscus force stalls a slow sphere on a thick film
    base = Scene.make("M5").params()
    imp = dict(base, v0=np.array([-1.0, -1.0, -0.01]), delta=np.array([0.0, 5e-4, 2e-3]))
    imp["gamma"] = np.array([base["gamma"], base["gamma"], 5.0])
    fast = simulate_batch(imp, rtol=1e-8)
    one = [simulate({k: np.asarray(imp[k]).reshape(-1)[min(j, np.size(imp[k]) - 1)] for k in IMPACT_KEYS},
                    method="RK45", rtol=1e-8) for j in range(3)]  # fmt: skip
    assert list(fast.outcome) == [r.outcome for r in one]
    assert fast.outcome[0] == "rebound" and fast.outcome[2] == "stalled"


def test_backend_contract_step_limit_t_bound_and_history():
    s = Scene.make("M5")
    y0 = np.repeat(initial_state(s.delta, -1.0).reshape(-1, 1), 3, axis=1)
    p = stage_params(s.params(), 1)
    p["regime"] = choose_regime(y0, p)  # inertial: Re_f = 118 at the film surface
    be = BatchBackend()
    t_bound = 4e-4  # before the wall (about 5e-4 s at 1 m/s through 0.5 mm)
    sol = be.solve(rhs, 0.0, y0, p, STAGE_EVENTS[1], t_bound=t_bound, rtol=1e-9, atol=1e-15,
                   max_steps=np.array([1, 10_000, 10_000]), history=True)  # fmt: skip
    assert sol.status[0] == solvers.STEP_LIMIT and sol.nsteps[0] == 1
    assert sol.status[1] == solvers.T_BOUND and sol.t[1] == pytest.approx(t_bound)
    t_hist, y_hist = sol.history[1]
    assert t_hist[0] == 0.0 and t_hist[-1] == pytest.approx(t_bound) and y_hist.shape[0] == y0.shape[0]
    assert np.all(np.diff(t_hist) > 0)
    p["regime"] = p["regime"][:1]
    wall_or_stall = STAGE_EVENTS[1][:2]  # (the regime would switch to lubrication near the wall)
    sol = be.solve(
        rhs, 0.0, y0[:, :1], p, wall_or_stall, t_bound=1.0, rtol=1e-8, atol=1e-14, max_steps=10_000
    )
    assert sol.status[0] == 0  # the wall
    assert abs(sol.y[0, 0]) < 1e-12


def test_the_fired_event_is_named_by_the_callers_order_with_or_without_history():
    """``status`` indexes the caller's list of events, in whatever order it gives them: the same event
    with and without the history (the history path once mapped the index twice), and the one a
    scipy backend names (another integrator)."""
    s = Scene.make("M5")
    y0 = initial_state(s.delta, -1.0).reshape(-1, 1)
    p = stage_params(s.params(), 1)
    p["regime"] = choose_regime(y0, p)
    reordered = list(STAGE_EVENTS[1])[::-1]
    kw = {"t_bound": 1.0, "rtol": 1e-8, "atol": 1e-14, "max_steps": 10_000}
    be = BatchBackend()
    fired = {h: be.solve(rhs, 0.0, y0, p, reordered, history=h, **kw).status[0] for h in (False, True)}
    ref = solvers.get_backend("RK45").solve(rhs, 0.0, y0, p, reordered, **kw).status[0]
    assert fired[False] == fired[True] == ref >= 0


@pytest.mark.slow
def test_afm_particle_on_a_water_film():
    # a hard case: the AFM colloidal probe (15.52 um) on a 100 nm water film: thousands of steps
    s = Scene.make("water", particle="SiO2", d=15.52e-6, delta=100e-9)
    fast = simulate_batch(s.params(), rtol=1e-8)
    ref = simulate(s.params(), method="DOP853", rtol=1e-11)
    assert fast.outcome[0] == ref.outcome
    assert abs(fast.v3[0] - ref.v3) < 1e-6 * abs(fast.v0[0])


def test_the_tableau_is_scipys_rk45_value_for_value():
    """The coefficients written out in impact.batch are scipy RK45's (tableau, error weights, dense
    output, orders), so the compiled integrator steps as scipy's does."""
    from scipy.integrate import RK45

    from impact import batch

    for name in "ABCEP":
        ours, theirs = getattr(batch, f"_{name}"), np.asarray(getattr(RK45, name), dtype=float)
        assert ours.dtype == np.float64 and ours.flags.c_contiguous, name
        np.testing.assert_array_equal(ours, theirs, err_msg=name)
    assert batch._NS == RK45.n_stages and batch._ERROR_ORDER == RK45.error_estimator_order


def test_a_sweep_does_not_import_scipy_integrate():
    """impact.sweep (the compiled path) leaves scipy.integrate unimported: ~37 MB of every sweep."""
    import subprocess
    import sys

    code = "import sys, impact.sweep, impact.batch; print('scipy.integrate' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr
