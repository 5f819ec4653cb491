"""The benchmark's honest baseline: what a careful user writes with ``scipy.integrate.solve_ivp``.

Kept apart from the package's physics on purpose: nothing here imports :mod:`impact.forces`,
:mod:`impact.kernels` or :mod:`impact.model`. It is an independent transcription of the same model
(the force laws of [paper] Eq. 1-4 with the misprints corrected as in ``docs/impact_model.md``, the
Re_f = 1 regimes and their Filippov sliding, the stages I -> dry bounce -> III) in plain Python floats
and :mod:`math`, one ``solve_ivp(method="RK45")`` per stage segment, stages and regime switches chained
with ``solve_ivp``'s own terminal events, as the paper did with MATLAB's ``ode45``.

The one thing a careful user adds to ``solve_ivp``'s events: a rupture just before the apex can leave
both roots of the rupture function in one step (``docs/impact_model.md``, issue 14), so at a capture
(the apex, ``v = 0``) the rupture function is checked there; if it is positive, the bridge ruptured
in the last step, and the root is found with ``scipy.optimize.brentq`` on ``solve_ivp``'s dense output.

:func:`simulate_one` returns ``(outcome, v1, v2, v3, nfev)`` for one impact given the impact parameters
(:data:`impact.model.IMPACT_KEYS`, floats); :func:`simulate_many` loops over a batch's columns.
``tests/test_impact_bench.py`` checks it against the package on random scenes.

References
----------
``docs/references.md``: [paper] Eqs. 1-4 and section 3; [Lian 1993], [Pitois 2000] (rupture distance);
[Filippov 1988] (sliding).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

__all__ = ["simulate_one", "simulate_many"]

_T_END = 1.0e4  # stage-local time bound [s]
_EPS_SURFACE = 1e-8
_EPS_SLIDING = 1e-8
_MAX_SWITCHES = 100


def _stage_consts(p: Mapping[str, float], stage: int) -> dict[str, float]:
    """Everything a stage's right-hand side needs, computed once (angles, masses, areas)."""
    r, rho_s, rho_f, mu, gamma = p["r"], p["rho_s"], p["rho_f"], p["mu"], p["gamma"]
    beta = p["beta1"] if stage == 1 else p["beta3"]
    theta = p["theta1"] if stage == 1 else p["theta3"]
    cb = math.cos(beta)
    v_cap = math.pi / 3.0 * r**3 * (cb**3 - 3.0 * cb + 2.0)
    m = 4.0 / 3.0 * math.pi * r**3 * rho_s
    c = {
        "stage": stage, "r": r, "mu": mu, "rho_f": rho_f, "gamma": gamma, "h_r": p["h_r"], "theta": theta,
        "m": m, "m_eff": m + 0.5 * rho_f * v_cap, "f_g": -m * p["g"], "f_b": rho_f * v_cap * p["g"],
        "always": p["buoyancy"], "area": math.pi * (r * math.sin(beta)) ** 2, "d": 2.0 * r,
        "sq": 2.0 * math.sqrt(mu * rho_f / (2.0 * r)), "ca_max": p["ca_max"],
        # stage I: the meniscus force, pointing up while the sphere falls (v/|v| = -1)
        "f_s": 2.0 * math.pi * gamma * r * math.sin(beta) * math.sin(beta + theta - math.pi),
        "h0": (1.0 + 0.5 * theta) * max(p["V_b"], 0.0) ** (1.0 / 3.0),
    }  # fmt: skip
    k = p["geometry"]
    c["bridge_amp"] = k * 2.0 * math.pi * gamma * r * math.cos(theta)
    c["bridge_len"] = math.sqrt(2.0 * max(p["V_b"], 0.0) / max(k * math.pi * r, 1e-300))
    return c


def _forces(h, v, c):
    """(other, inertial, lubrication, drag, buoyancy, meniscus or bridge) at (h, v), in N."""
    if c["stage"] == 1:
        f_sb = c["f_s"]
    else:
        s = max(max(h, 0.0) + c["h_r"], 1e-15)
        x = min(s / max(c["bridge_len"], 1e-300), 1e150)
        root = math.sqrt(1.0 + x * x)
        f_sb = -c["bridge_amp"] / ((root + x) * root)
    av = abs(v)
    drag = -c["area"] * (12.0 * c["mu"] * v / c["d"] + c["sq"] * math.sqrt(av) * v
                         + 0.2 * c["rho_f"] * av * v)  # fmt: skip
    lub = -6.0 * math.pi * c["mu"] * c["r"] ** 2 * v / max(max(h, 0.0) + c["h_r"], 1e-15)
    fb = c["f_b"]
    other = c["f_g"] + f_sb + c["always"] * fb
    inertial = drag + (1.0 - c["always"]) * fb
    return other, inertial, lub, drag, fb, f_sb


def _alpha(h, v, c):
    """The Filippov weight of lubrication that keeps v^2 h (Re_f) constant."""
    other, inertial, lub = _forces(h, v, c)[:3]
    need = c["m_eff"] * (-(v * v) / (2.0 * max(h, 1e-15))) - other - inertial
    den = lub - inertial
    return need / (den if abs(den) > 1e-300 else 1e-300)


def _rhs(c, regime):
    """``f(t, y)`` of a stage in one regime (0 inertial, 1 lubrication, 2 sliding); y = (h, v, works)."""

    def f(t, y):
        h, v = y[0], y[1]
        other, inertial, lub, drag, fb, f_sb = _forces(h, v, c)
        if regime == 2:
            w = min(max(_alpha(h, v, c), 0.0), 1.0)
        else:
            w = float(regime)
        a = (other + (1.0 - w) * inertial + w * lub) / c["m_eff"]
        always = c["always"]
        return [v, a, c["f_g"] * v, (always + (1.0 - always) * (1.0 - w)) * fb * v,
                f_sb * v if c["stage"] == 1 else 0.0, f_sb * v if c["stage"] == 3 else 0.0,
                (1.0 - w) * drag * v, w * lub * v, -(c["m_eff"] - c["m"]) * a * v]  # fmt: skip

    return f


def _q(h, v, c):
    """(Re_f - 1)/(Re_f + 1) without dividing by mu."""
    num = c["rho_f"] * abs(v) * math.sqrt(c["r"] * max(h, 0.0)) - 2.0 * c["mu"]
    den = num + 4.0 * c["mu"]
    return num / den if den > 1e-300 else -1.0


def _fields_ok(h, v, c):
    """Whether lubrication drives Re_f down and whether inertia drives it up, at (h, v)."""
    other, inertial, lub = _forces(h, v, c)[:3]
    a_s = -(v * v) / (2.0 * max(h, 1e-15))
    sv = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
    lub_ok = sv * ((other + lub) / c["m_eff"] - a_s) < 0
    in_ok = sv * ((other + inertial) / c["m_eff"] - a_s) > 0
    return lub_ok, in_ok


def _choose(h, v, c):
    q = _q(h, v, c)
    if q > _EPS_SURFACE:
        return 0
    if q < -_EPS_SURFACE:
        return 1
    lub_ok, in_ok = _fields_ok(h, v, c)
    return 1 if lub_ok else (0 if in_ok else 2)


def _next(h, v, c, old):
    if old == 2:
        return 1 if _alpha(h, v, c) >= 0.5 else 0
    lub_ok, in_ok = _fields_ok(h, v, c)
    if old == 0:
        return 1 if lub_ok else 2
    return 0 if in_ok else 2


def _rupture(c):
    def g(t, y):
        h, v = y[0], y[1]
        ca = min(c["mu"] * v / max(c["gamma"], 1e-300), c["ca_max"])
        gap = h - c["h0"]
        return gap * abs(gap) - c["h0"] ** 2 * ca

    return g


def _exit(c, regime):
    def g(t, y):
        if regime == 2:
            a = _alpha(y[0], y[1], c)
            return max(a - 1.0, -a) - _EPS_SLIDING
        q = _q(y[0], y[1], c)
        return -q if regime == 0 else q

    return g


def _terminal(f, direction):
    f.terminal, f.direction = True, direction
    return f


def _stage(c, y0, rtol, atol):
    """One stage through its regime switches: ``(name of the event, y at it, nfev)``."""
    regime = _choose(y0[0], y0[1], c)
    t0, y, nfev = 0.0, np.asarray(y0, dtype=float), 0
    for _ in range(_MAX_SWITCHES + 1):
        if c["stage"] == 1:
            events = [_terminal(lambda t, y: y[0], -1), _terminal(lambda t, y: y[1], 1)]
        else:
            events = [_terminal(_rupture(c), 1), _terminal(lambda t, y: y[1], -1)]
        events.append(_terminal(_exit(c, regime), 1))
        f = _rhs(c, regime)
        sol = solve_ivp(f, (t0, t0 + _T_END), y, method="RK45", rtol=rtol, atol=atol, events=events,
                        dense_output=c["stage"] == 3)  # fmt: skip
        nfev += sol.nfev
        if sol.status != 1:
            return "t_bound" if sol.status == 0 else "failed", sol.y[:, -1], nfev
        k, t_ev = min(((te[0], k) for k, te in enumerate(sol.t_events) if len(te)))[::-1]
        y_ev = sol.y_events[k][0]
        if c["stage"] == 3 and k == 1:  # the apex: a rupture of the last step, both roots in it?
            g = events[0]
            t_a = sol.t[-2] if len(sol.t) >= 2 else t0
            if g(t_ev, y_ev) > 0.0 and g(t_a, sol.sol(t_a)) < 0.0:
                dense = sol.sol
                t_r = brentq(lambda t, g=g, dense=dense: g(t, dense(t)), t_a, t_ev, xtol=1e-15,
                             rtol=4 * np.finfo(float).eps)  # fmt: skip
                return "rupture", dense(t_r), nfev
        if k < 2:
            return ("wall", "stall")[k] if c["stage"] == 1 else ("rupture", "captured")[k], y_ev, nfev
        regime = _next(y_ev[0], y_ev[1], c, regime)
        t0, y = t_ev, y_ev
    return "step_limit", y, nfev


def _atol(p: Mapping[str, float], rtol: float) -> np.ndarray:
    """The absolute tolerances: 1e-3 rtol of each component's scale (gap, speed, energy)."""
    length = max(p["delta"], max(p["V_b"], 0.0) ** (1.0 / 3.0), p["h_r"])
    speed = max(abs(p["v0"]), math.sqrt(2.0 * p["g"] * length))
    energy = 0.5 * (4.0 / 3.0 * math.pi * p["r"] ** 3 * p["rho_s"]) * speed**2
    return 1e-3 * rtol * np.array([length, speed] + [energy] * 7)


def simulate_one(p: Mapping[str, float], rtol: float = 1e-8) -> tuple[str, float, float, float, int]:
    """One impact: ``(outcome, v1, v2, v3, nfev)``; outcomes ``rebound``, ``captured``, ``stalled``."""
    p = {k: float(v) for k, v in p.items()}
    v0 = -abs(p["v0"])
    if p["delta"] <= 0.0:
        v2 = -p["e_dry"] * v0
        return ("rebound" if v2 > 0 else "captured"), v0, v2, v2, 0
    atol = _atol(p, rtol)
    y0 = [p["delta"], v0] + [0.0] * 7
    ev, y1, nfev = _stage(_stage_consts(p, 1), y0, rtol, atol)
    if ev == "stall":
        return "stalled", 0.0, 0.0, 0.0, nfev
    if ev != "wall":
        return ev, float(y1[1]), math.nan, math.nan, nfev
    v1 = float(y1[1])
    v2 = -p["e_dry"] * v1
    if v2 <= 0.0:
        return "captured", v1, v2, 0.0, nfev
    ev, y3, n3 = _stage(_stage_consts(p, 3), [0.0, v2] + [0.0] * 7, rtol, atol)
    if ev == "rupture":
        return "rebound", v1, v2, float(y3[1]), nfev + n3
    if ev == "captured":
        return "captured", v1, v2, 0.0, nfev + n3
    return ev, v1, v2, float(y3[1]), nfev + n3


def simulate_many(imp: Mapping[str, np.ndarray], rtol: float = 1e-8) -> dict[str, np.ndarray]:
    """:func:`simulate_one` per impact of a batch of parameter arrays; arrays ``outcome, v0, v1, v2, v3,
    nfev, mass, de_wet`` (``de_wet = m/2 (v0^2 - v1^2 + v2^2 - v3^2)``)."""
    n = int(np.size(imp["v0"]))
    rows = [simulate_one({k: np.asarray(v).reshape(-1)[j] for k, v in imp.items()}, rtol) for j in range(n)]
    out = {"outcome": np.array([r[0] for r in rows], dtype=object)}
    for i, name in enumerate(("v1", "v2", "v3", "nfev"), start=1):
        out[name] = np.array([r[i] for r in rows], dtype=float)
    out["v0"] = -np.abs(np.asarray(imp["v0"], dtype=float))
    out["mass"] = 4.0 / 3.0 * math.pi * np.asarray(imp["r"], float) ** 3 * np.asarray(imp["rho_s"], float)
    v0, v1, v2, v3 = (out[k] for k in ("v0", "v1", "v2", "v3"))
    out["de_wet"] = 0.5 * out["mass"] * ((v0**2 - v1**2) + (v2**2 - v3**2))
    return out
