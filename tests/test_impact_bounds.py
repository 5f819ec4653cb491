"""Every solve ends, with an outcome of one vocabulary: a non-finite right-hand side fails the impact
(no loop on a NaN step), the evaluation and wall-clock bounds hold on every backend, invalid scenes
are refused with the parameter named (an error for a scene, a per-impact failure in a batch or sweep,
exit 2 at the CLI), and both chains name a stage's time bound alike."""

from __future__ import annotations

import contextlib
import json
import signal

import numpy as np
import pytest
from impact_cases import BACKENDS, stack

from afmpipe.core.errors import AfmpipeError
from impact import cli
from impact.bench import SolveIvpBackend
from impact.chain import OUTCOMES, PHYSICAL, simulate, simulate_batch
from impact.model import IMPACT_KEYS, N_STATE, STAGE_EVENTS, choose_regime, initial_state, rhs, stage_params
from impact.ranges import check_impacts
from impact.scene import Scene, solve
from impact.solvers import FAILED, STEP_LIMIT, get_backend
from impact.sweep import sweep


@contextlib.contextmanager
def _deadline(seconds: int):
    """Fail (instead of hanging the suite) if the block runs longer than ``seconds``."""

    def boom(*_):
        raise TimeoutError(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _stage1(scene=None):
    scene = scene or Scene.make("M50")
    p = stage_params(scene.params(), 1)
    y0 = initial_state(scene.delta, -abs(scene.v0)).reshape(N_STATE, 1)
    p["regime"] = choose_regime(y0, p)
    return p, y0


def _nan_after(calls: int):
    """The model's right-hand side, turned NaN after ``calls`` evaluations (a broken force law)."""
    count = {"n": 0}

    def fun(t, y, p):
        count["n"] += 1
        dy = rhs(t, y, p)
        return dy * np.nan if count["n"] > calls else dy

    return fun


ALL_BACKENDS = [*BACKENDS, "solve_ivp:RK45"]


def _backend(name):
    return SolveIvpBackend("RK45") if name == "solve_ivp:RK45" else get_backend(name)


@pytest.mark.parametrize("calls", [0, 15])
@pytest.mark.parametrize("name", ALL_BACKENDS)
def test_a_non_finite_right_hand_side_fails_the_impact_at_once(name, calls):
    """RK45, DOP853 and the batch integrator used to loop for ever on the NaN step size."""
    p, y0 = _stage1(Scene.make("M50", delta=2e-3))
    fun = _nan_after(calls)
    if name == "batch":
        # the compiled integrator runs the model's own kernels only: a NaN comes from the parameters
        # (a negative viscosity, issue 14), at once or, with the regime's drag off, all the same
        fun, p["mu"] = rhs, -1.0
    with _deadline(60):
        sol = _backend(name).solve(fun, 0.0, y0, p, STAGE_EVENTS[1][:2], t_bound=1.0,
                                   rtol=1e-8, atol=1e-14, max_steps=10_000)  # fmt: skip
    assert sol.status[0] == FAILED
    assert "non-finite right-hand side" in sol.message[0]


@pytest.mark.parametrize("name", ALL_BACKENDS)
def test_the_evaluation_bound_holds_on_every_backend(name):
    """A stiff, creeping impact (1 Pa s) allowed 200 right-hand-side evaluations."""
    p, y0 = _stage1(Scene.make("M5", mu=1.0))
    sol = _backend(name).solve(rhs, 0.0, y0, p, STAGE_EVENTS[1], t_bound=1e4, rtol=1e-8, atol=1e-14,
                               max_steps=10_000, max_nfev=200)  # fmt: skip
    assert sol.status[0] == STEP_LIMIT
    assert "evaluation limit" in sol.message[0]
    assert sol.nfev[0] <= 200 + 20  # the bound, and at most one step's evaluations past it


@pytest.mark.parametrize("method", ["batch", "RK45", "LSODA"])
def test_both_chains_stop_at_the_bounds_with_their_reason(method):
    scene = Scene.make("M5", mu=1.0)
    r = simulate(scene.params(), method=method, max_nfev=300)
    assert r.outcome == "step_limit" and "evaluation limit" in r.message and r.nfev <= 330
    r = simulate(scene.params(), method=method, time_limit=0.0)
    assert r.outcome == "step_limit" and r.message == "wall-clock limit"
    b = simulate_batch(stack([scene, Scene.make("M5")]), method=method, time_limit=0.0)
    assert list(b.outcome) == ["step_limit", "step_limit"] and set(b.message) == {"wall-clock limit"}


@pytest.mark.parametrize("method", ["batch", "RK45"])
def test_one_outcome_vocabulary_for_a_stage_at_its_time_bound(method):
    """A stage still running at t_bound is "t_bound" in the one-impact and the batch path alike (the
    batch path called it "failed")."""
    imp = stack([Scene.make("M5", mu=1.0), Scene.make("M5")])
    one = simulate({k: v[0] for k, v in imp.items()}, method=method, t_bound=0.05)
    many = simulate_batch(imp, method=method, t_bound=0.05)
    assert one.outcome == many.outcome[0] == "t_bound"
    assert "still running" in one.message and many.message[0] == one.message
    assert many.outcome[1] in PHYSICAL and many.message[1] == ""
    assert set(OUTCOMES) == {*PHYSICAL, "step_limit", "t_bound", "failed"}


INVALID = [
    ("d", 0.0, "d"), ("rho_s", 0.0, "rho_s"), ("v0", float("nan"), "v0"), ("delta", -1e-4, "delta"),
    ("e_dry", 1.5, "e_dry"), ("h_r", -1e-6, "h_r"), ("mu", -1e-3, "mu"), ("gamma", -0.01, "gamma"),
    ("rho_f", -1.0, "rho_f"), ("V_b", -1e-9, "V_b"), ("beta1", 4.0, "beta1"), ("g", -9.8, "g"),
    ("d_rup", 0.0, "d_rup"), ("ca_max", 0.0, "ca_max"), ("buoyancy", "sometimes", "buoyancy"),
    ("V_b_model", "bucket", "V_b_model"), ("ca_range", "ignore", "ca_range"),
]  # fmt: skip


@pytest.mark.parametrize(("field", "value", "key"), INVALID)
def test_an_invalid_scene_is_refused_naming_the_parameter(field, value, key):
    with pytest.raises(AfmpipeError) as err:
        Scene.make(**{field: value})
    assert err.value.key == key
    assert str(err.value).startswith(f"{key}: ")


@pytest.mark.parametrize(
    ("argv", "key"),
    [(["--d", "0"], "d"), (["--v0", "nan"], "v0"), (["--delta=-1mm"], "delta"), (["--e-dry", "1.5"], "e_dry"),
     (["--h-r=-1um"], "h_r"), (["--mu=-1"], "mu")],
)  # fmt: skip
def test_cli_exit_2_with_one_line_for_an_invalid_scene(argv, key, capsys):
    assert cli.main(["simulate", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{key}: " in err and "Traceback" not in err


def test_a_batch_fails_only_its_invalid_impacts_with_the_reason():
    imp = stack([Scene.make("M5"), Scene.make("M50")])
    imp["e_dry"] = np.array([1.5, 0.985])
    for method in ("batch", "RK45"):
        r = simulate_batch(imp, method=method)
        assert list(r.outcome) == ["failed", "rebound"]
        assert r.message[0] == "invalid scene: e_dry: 1.5 must be in [0, 1] (a restitution coefficient)"
    one = simulate({k: v[0] for k, v in imp.items()})
    assert one.outcome == "failed" and one.message == r.message[0]
    assert check_impacts({k: v[1] for k, v in imp.items()}) == ""
    missing = check_impacts({k: imp[k] for k in IMPACT_KEYS if k != "mu"})
    assert missing.tolist() == ["missing impact parameter 'mu'"] * 2


def test_a_sweep_reports_invalid_points_and_solves_the_others(tmp_path, capsys):
    """A NaN speed and a negative viscosity on the axes: those points fail with their reason (named in
    the ``failures`` attribute with their coordinates), the rest are solved."""
    ds = sweep(Scene(), v0=[0.5, float("nan"), 1.0], mu=[-1e-3, 4.6e-3], chunk=2)
    out = ds["outcome"].values
    assert np.all(out[:, 0] == OUTCOMES.index("failed"))
    assert out[1, 1] == OUTCOMES.index("failed")
    assert np.all(out[[0, 2], 1] == OUTCOMES.index("rebound"))
    listed = json.loads(ds.attrs["failures"])
    assert ds.attrs["outcome_counts"] == {"rebound": 2, "failed": 4}
    assert {f["message"] for f in listed} == {"invalid scene: mu: -0.001 Pa s must be >= 0",
                                              "invalid scene: v0: nan m/s must be finite"}  # fmt: skip
    assert {"v0": 1.0, "mu": -0.001} in [f["at"] for f in listed]
    rc = cli.main(["sweep", "--store", str(tmp_path / "s.nc"), "--name", "bad", "--v0", "0.5,nan",
                   "--delta", "0.5 mm", "--json"])  # fmt: skip
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["outcomes"] == {"rebound": 1, "failed": 1}
    assert summary["failures"][0]["message"] == "invalid scene: v0: nan m/s must be finite"


def test_a_zero_bridge_volume_ruptures_at_once():
    """The rupture event starts at g = 0 and was skipped: ``captured``. Now a rebound at v3 = v2."""
    for method in ("batch", "RK45", "LSODA"):
        r = solve(Scene.make("M5", V_b=0.0), method=method)
        assert r.outcome == "rebound" and r.v3 == r.v2 and r.h3 == 0.0
