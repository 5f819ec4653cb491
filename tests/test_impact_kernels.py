"""One copy of the physics: the compiled force laws and stage kernels behind both integration paths.

The force laws of :mod:`impact.forces` are scalar numba functions whose array forms are ufuncs
generated from the same source; the right-hand side, events and regime rule are the compiled point
functions of :mod:`impact.kernels`, called by the reference path (:mod:`impact.model`'s wrappers, under
scipy's solvers) and by the fast integrator (:mod:`impact.batch`). These tests prove the two paths call
the very same compiled objects, that the wrappers return what the kernels compute, and check the
kernels against an independent plain-float transcription (:mod:`impact.bench_baseline`).
"""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from impact import batch, kernels, model
from impact import bench_baseline as bb
from impact import forces as fl
from impact.chain import simulate_batch
from impact.scene import Scene

LAWS = ("cap_volume", "particle_mass", "added_mass", "gravity", "buoyancy", "surface_tension",
        "drag_coefficient", "drag", "lubrication", "bridge", "film_reynolds", "film_reynolds_excess",
        "capillary_number", "static_rupture_distance", "rupture_distance", "rupture_excess")  # fmt: skip


@pytest.mark.parametrize("name", LAWS)
def test_every_law_is_one_compiled_source_with_a_generated_ufunc(name):
    law = getattr(fl, name)
    assert law.scalar.py_func is law.py_func  # the dispatcher compiles the one Python source
    ufunc = law.vectorized()
    assert ufunc._dispatcher.py_func is law.py_func  # its ufunc is generated from it (numba.vectorize)
    assert ufunc.types == ["d" * ufunc.nin + "->d"]  # one float64 loop
    assert law.vectorized() is ufunc  # built once
    assert law.scalar._cache.__class__.__name__ != "NullCache"  # cached on disk (cache=True)


SPLIT = ("gravity", "buoyancy", "surface_tension", "bridge", "drag", "lubrication", "rupture_excess")


def test_the_kernels_call_the_force_laws_dispatchers_themselves():
    for name in ("particle_mass", "added_mass", "film_reynolds_excess"):
        assert getattr(kernels, f"_{name}") is getattr(fl, name).scalar
    for name in SPLIT:  # the laws evaluated in two halves: the kernels hold the law's own halves
        law = getattr(fl, name)
        assert getattr(kernels, f"_{name}_coef") is law.coef
        assert getattr(kernels, f"_{name}_at") is law.at


@pytest.mark.parametrize("name", SPLIT)
def test_a_split_law_is_its_two_halves(name):
    # the law's one body is at(h, v, coef(params)); the halves are module globals it calls by name
    law = getattr(fl, name)
    src = inspect.getsource(law.py_func)
    assert f"_{name}_at(h, v, _{name}_coef(" in src
    assert law.py_func.__globals__[f"_{name}_at"] is law.at
    assert law.py_func.__globals__[f"_{name}_coef"] is law.coef


@pytest.mark.parametrize("stage", [1, 3])
def test_the_stage_constants_give_the_whole_laws_bit_for_bit(stage):
    # derive() once per stage, then the halves per point == each law evaluated whole, to the last bit
    scenes, h, v, _ = _random_points(30, 100 + stage)
    for j, sc in enumerate(scenes):
        p = model.stage_params(sc.params(), stage, regime=0.0)
        P = kernels.pack(p, 1)
        parts, ev = np.empty((11, 1)), np.empty((3, 1))
        Y = np.array([[h[j]], [v[j]]] + [[0.0]] * (kernels.N_STATE - 2))
        kernels.parts_cols(Y, P, parts)
        kernels.events_cols(Y, P, np.zeros(1), ev)
        on = set(p["terms"])
        whole = {name: float(term(h[j], v[j], p)) if name in on else 0.0 for name, term in fl.FORCES.items()}
        got = dict(zip(fl.FORCES, parts[:6, 0], strict=True))
        assert got == whole
        assert parts[6, 0] == fl.particle_mass.scalar(p["r"], p["rho_s"])
        if stage == 3:
            args = (p["mu"], p["gamma"], p["theta"], p["V_b"], p["motion"], p["ca_max"])
            assert ev[0, 0] == fl.rupture_excess.scalar(h[j], v[j], *args)


def test_both_paths_call_the_same_compiled_kernels():
    # the reference path: model's wrappers call the kernels' column loops, which call the point kernels
    for wrapper, loop in [(model.rhs, "rhs_cols"), (model.choose_regime, "choose_regime_cols"),
                          (model.next_regime, "next_regime_cols")]:  # fmt: skip
        assert f"kn.{loop}(" in inspect.getsource(wrapper)
    assert "kn.events_cols(" in inspect.getsource(model._event)
    assert "rhs_point(" in inspect.getsource(kernels.rhs_cols.py_func)
    assert "events_point(" in inspect.getsource(kernels.events_cols.py_func)
    # the fast path: the compiled integrator resolves `kn` to the same module, hence the same dispatchers
    assert batch._solve_one.py_func.__globals__["kn"] is kernels
    src = inspect.getsource(batch._solve_one.py_func)
    assert "kn.rhs_point(" in src and "kn.events_point(" in src
    assert kernels.KERNELS["rhs"] is kernels.rhs_point
    # inside a step the integrator takes the same right-hand side as a tuple (rhs_values, which
    # rhs_point writes out), and the event searches the same event values
    assert "rhs_values(" in inspect.getsource(kernels.rhs_point.py_func)
    assert "events_values(" in inspect.getsource(kernels.events_point.py_func)
    assert batch._trial_step.py_func.__globals__["kn"] is kernels
    assert "kn.rhs_values(" in inspect.getsource(batch._trial_step.py_func)
    assert "kn.events_point(" in inspect.getsource(batch._value.py_func)


def _random_points(n, seed):
    rng = np.random.default_rng(seed)
    scenes = [Scene.make(rng.choice(["M5", "M50"]), delta=10 ** rng.uniform(-5, -2.7), v0=rng.uniform(0.1, 3))
              for _ in range(n)]  # fmt: skip
    h = 10 ** rng.uniform(-8, -3, n)
    v = rng.uniform(-3, 3, n)
    return scenes, h, v, rng


@pytest.mark.parametrize("stage", [1, 3])
def test_wrapper_rhs_equals_an_independent_plain_float_transcription(stage):
    scenes, h, v, rng = _random_points(40, stage)
    for s, hj, vj in zip(scenes, h, v, strict=True):
        imp = s.params()
        p = model.stage_params(imp, stage)
        c = bb._stage_consts(imp, stage)
        for regime in (0, 1, 2):
            p["regime"] = float(regime)
            y = model.initial_state(hj, vj)
            got = model.rhs(0.0, y, p)
            ref = np.array(bb._rhs(c, regime)(0.0, y))
            scale = np.abs(ref).max(axis=None) + 1e-300
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * scale)
        assert model.choose_regime(y, p) == bb._choose(hj, vj, c)


def test_batch_of_columns_equals_one_column_at_a_time():
    scenes, h, v, _ = _random_points(16, 7)
    ps = [model.stage_params(s.params(), 3) for s in scenes]
    p = {k: (np.array([q[k] for q in ps]) if isinstance(ps[0][k], float) else ps[0][k]) for k in ps[0]}
    p["regime"] = np.zeros(16)
    y = np.stack([h, v, *np.zeros((7, 16))])
    many = model.rhs(0.0, y, p)
    for j in range(16):
        pj = dict(ps[j], regime=0.0)
        np.testing.assert_array_equal(many[:, j], model.rhs(0.0, y[:, j], pj))
        np.testing.assert_array_equal(model.ev_rupture(0.0, y, p)[j], model.ev_rupture(0.0, y[:, j], pj))


def test_the_fast_path_and_the_reference_path_agree_on_random_scenes():
    scenes, _, _, rng = _random_points(12, 11)
    imp = {k: np.array([s.params()[k] for s in scenes]) for k in model.IMPACT_KEYS}
    fast = simulate_batch(imp, rtol=1e-9)
    ref = simulate_batch(imp, rtol=1e-9, method="RK45")
    assert list(fast.outcome) == list(ref.outcome)
    np.testing.assert_array_equal(fast.nsteps, ref.nsteps)  # the same scheme takes the same steps
    np.testing.assert_allclose(fast.v3, ref.v3, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast.de_wet, ref.de_wet, rtol=1e-7)


def test_the_scalar_law_and_its_ufunc_give_the_same_numbers():
    rng = np.random.default_rng(3)
    h, v = 10 ** rng.uniform(-9, -2, 50), rng.uniform(-3, 3, 50)
    args = (2.75e-3, 0.0192, math.radians(10), 5e-6, 1e-8, 1.0, 1.0)
    arr = fl.bridge(h, v, *args)
    one = [fl.bridge.scalar(a, b, *args) for a, b in zip(h, v, strict=True)]
    np.testing.assert_array_equal(arr, one)
