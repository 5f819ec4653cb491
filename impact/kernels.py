"""The compiled model of one stage: right-hand side, regime rule and events, point by point.

The one copy of the stage's physics above the force laws. Every function here is a scalar
``numba.njit(cache=True)`` function of one point ``(h, v)`` and one impact's parameter vector ``P``
(layout below); they call the compiled force laws of :mod:`impact.forces` (``law.scalar``). Two
callers use the very same functions:

* the reference path: :mod:`impact.model`'s ``rhs``, events, ``choose_regime`` and ``next_regime``
  are thin Python wrappers that pack the stage parameters into ``P`` (:func:`pack`) and call the
  column loops at the end of this module (``*_cols``), which call the point functions;
* the fast path: the compiled Dormand-Prince integrator of :mod:`impact.batch` calls the point
  functions directly, inside its ``prange`` loop over impacts; the hot ones are inlined into it at
  numba's level (``inline="always"``), and it takes the right-hand side and the event values as tuples
  (:func:`rhs_values`, :func:`events_values`, which ``rhs_point`` and ``events_point`` write out).

Parameter vector ``P`` (float64, length :data:`N_PAR`)
------------------------------------------------------
``r, rho_s, g, rho_f, gamma, mu, h_r, V_b, geometry, beta, theta, motion, buoyancy, ca_max``
(indices ``P_R`` ... ``P_CA_MAX``; the stage's angles and direction of motion, the model options),
then one flag (1.0 or 0.0) per work term of :data:`impact.forces.WORK_TERMS` (whether the term is
active in the stage, ``P_ON + k``), then the stage (1.0 or 3.0, ``P_STAGE``).

The equations are those of :mod:`impact.model`'s docstring ([paper] Eq. 1, section 3; the Filippov
sliding solution [Filippov 1988]); the events are those of :data:`impact.model.STAGE_EVENTS`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numba
import numpy as np

from . import forces as fl
from .forces import GAP_FLOOR, TINY, WORK_TERMS

__all__ = ["N_PAR", "PARAM_NAMES", "pack", "rhs_values", "rhs_point", "events_values", "events_point",
           "choose_regime_point", "next_regime_point", "sliding_alpha_point", "derive", "N_C", "rhs_cols",
           "events_cols", "choose_regime_cols", "next_regime_cols", "sliding_alpha_cols", "DIRECTIONS",
           "KERNELS"]  # fmt: skip

#: The named entries of the parameter vector, in order.
PARAM_NAMES: tuple[str, ...] = (
    "r", "rho_s", "g", "rho_f", "gamma", "mu", "h_r", "V_b", "geometry", "beta", "theta", "motion",
    "buoyancy", "ca_max",
)  # fmt: skip
(P_R, P_RHO_S, P_G, P_RHO_F, P_GAMMA, P_MU, P_H_R, P_V_B, P_GEOM, P_BETA, P_THETA, P_MOTION, P_BUOY,
 P_CA_MAX) = range(len(PARAM_NAMES))  # fmt: skip
P_ON = len(PARAM_NAMES)
P_STAGE = P_ON + len(WORK_TERMS)
N_PAR = P_STAGE + 1
N_STATE = 2 + len(WORK_TERMS)

INERTIAL, LUBRICATION, SLIDING = 0.0, 1.0, 2.0
SURFACE_EPS = 1e-8  # |(Re_f - 1)/(Re_f + 1)| below this counts as "on the switching surface"
SLIDING_EPS = 1e-8  # sliding ends when the Filippov weight leaves [-eps, 1 + eps]
#: Event directions per stage (rows: stage I, stage III), the order of :data:`impact.model.STAGE_EVENTS`.
DIRECTIONS = np.array([[-1.0, 1.0, 1.0], [1.0, -1.0, 1.0]])

# the work terms' positions (WORK_TERMS order) -- fixed here, checked against forces.WORK_TERMS
_W = {name: k for k, name in enumerate(WORK_TERMS)}
W_GRAV, W_BUOY, W_ST, W_BR, W_DRAG, W_LUB, W_ADDED = (_W[k] for k in (
    "gravity", "buoyancy", "surface_tension", "bridge", "drag", "lubrication", "added_mass"))  # fmt: skip
if (W_GRAV, W_BUOY, W_ST, W_BR, W_DRAG, W_LUB, W_ADDED) != tuple(range(len(WORK_TERMS))):
    raise ImportError("impact.kernels.rhs_values returns the work rates in the order gravity, buoyancy, "
                      f"surface_tension, bridge, drag, lubrication, added_mass; WORK_TERMS is {WORK_TERMS}")

# the force laws, as their two compiled halves (``law.coef`` once per stage into ``C``, ``law.at`` per
# point: :func:`impact.forces._halves`), and the laws used whole
_gravity_coef, _gravity_at = fl.gravity.coef, fl.gravity.at
_buoyancy_coef, _buoyancy_at = fl.buoyancy.coef, fl.buoyancy.at
_surface_tension_coef, _surface_tension_at = fl.surface_tension.coef, fl.surface_tension.at
_bridge_coef, _bridge_at = fl.bridge.coef, fl.bridge.at
_drag_coef, _drag_at = fl.drag.coef, fl.drag.at
_lubrication_coef, _lubrication_at = fl.lubrication.coef, fl.lubrication.at
_rupture_excess_coef, _rupture_excess_at = fl.rupture_excess.coef, fl.rupture_excess.at
_particle_mass = fl.particle_mass.scalar
_added_mass = fl.added_mass.scalar
_film_reynolds_excess = fl.film_reynolds_excess.scalar

#: The point functions' decorator: compiled and cached, and inlined into their compiled callers at numba's
#: level (``inline="always"``). A call between compiled functions that is not inlined passes every array
#: argument with a reference-count increment and decrement (atomic) and keeps the callee's error checks:
#: inlined, a right-hand side costs about half (33 ns instead of 65 ns per call, measured).
_point = numba.njit(cache=True, inline="always")

#: The stage constants ``C`` (:func:`derive`): the laws' ``coef`` halves, the masses.
(C_FG, C_FB, C_FS, C_BR0, C_BR1, C_D0, C_D1, C_D2, C_D3, C_D4, C_LUB, C_M, C_MA, C_H0,
 C_H0SQ) = range(15)  # fmt: skip
N_C = 15


#: The values of the parameter vector's entries that stage parameters may leave out (the paper's options).
PARAM_DEFAULTS = {"buoyancy": 0.0, "ca_max": np.inf}


@functools.lru_cache(maxsize=64)
def flags(terms: tuple[str, ...], stage: float) -> tuple[float, ...]:
    """The tail of the parameter vector: one flag per work term (active or not), then the stage."""
    return (*(1.0 if name in terms else 0.0 for name in WORK_TERMS), float(stage))


def pack(p: Mapping[str, Any], n: int | None = None) -> np.ndarray:
    """The parameter matrix ``(N_PAR, n)`` of stage parameters ``p`` (:func:`impact.model.stage_params`:
    floats or ``(n,)`` arrays, ``terms`` and ``stage`` static); ``n`` defaults to the arrays' length."""
    shapes = [np.shape(p[k]) for k in PARAM_NAMES if k in p]
    if n is None:
        shape = np.broadcast_shapes(*shapes)
        n = int(np.prod(shape)) if shape else 1
    out = np.empty((N_PAR, n))
    for i, k in enumerate(PARAM_NAMES):
        val = p.get(k, PARAM_DEFAULTS.get(k))
        out[i] = np.broadcast_to(np.asarray(val, dtype=float).reshape(-1), (n,))
    out[P_ON:, :] = np.array(flags(tuple(p["terms"]), float(p["stage"])))[:, None]
    return out


@numba.njit(cache=True)
def derive(P, C):
    """The stage's constants into ``C`` (length :data:`N_C`), once per stage and impact: the ``coef``
    halves of the active force laws (the factors that do not depend on ``h, v``), the particle's and
    the added mass, the static rupture distance (stage III). 0 where a term is off."""
    r, rho_f, beta, mu, g = P[P_R], P[P_RHO_F], P[P_BETA], P[P_MU], P[P_G]
    for i in range(N_C):
        C[i] = 0.0
    if P[P_ON + W_GRAV] != 0.0:
        C[C_FG] = _gravity_coef(r, P[P_RHO_S], g)[0]
    if P[P_ON + W_BUOY] != 0.0:
        C[C_FB] = _buoyancy_coef(r, rho_f, beta, g)[0]
    if P[P_ON + W_ST] != 0.0:
        C[C_FS] = _surface_tension_coef(r, P[P_GAMMA], beta, P[P_THETA])[0]
    if P[P_ON + W_BR] != 0.0:
        C[C_BR0], C[C_BR1] = _bridge_coef(r, P[P_GAMMA], P[P_THETA], P[P_V_B], P[P_GEOM])
    if P[P_ON + W_DRAG] != 0.0:
        C[C_D0], C[C_D1], C[C_D2], C[C_D3], C[C_D4] = _drag_coef(r, rho_f, mu, beta)
    if P[P_ON + W_LUB] != 0.0:
        C[C_LUB] = _lubrication_coef(r, mu)[0]
    C[C_M] = _particle_mass(r, P[P_RHO_S])
    if P[P_ON + W_ADDED] != 0.0:
        C[C_MA] = _added_mass(r, rho_f, beta)
    if P[P_STAGE] != 1.0:
        C[C_H0], C[C_H0SQ] = _rupture_excess_coef(P[P_THETA], P[P_V_B])


@_point
def parts_point(h, v, P, C):
    """Every force at ``(h, v)`` (0 where a term is off) and the sums of the regime logic:
    ``(F_g, F_b, F_s, F_c, F_d, F_l, m, m_eff, other, inertial, lub)`` (see
    :func:`impact.model.force_parts`); ``C`` the stage's constants (:func:`derive`)."""
    fg = _gravity_at(h, v, (C[C_FG],)) if P[P_ON + W_GRAV] != 0.0 else 0.0
    fb = _buoyancy_at(h, v, (C[C_FB],)) if P[P_ON + W_BUOY] != 0.0 else 0.0
    fs = 0.0
    if P[P_ON + W_ST] != 0.0:
        fs = _surface_tension_at(h, v, (C[C_FS],), P[P_MOTION])
    fc = 0.0
    if P[P_ON + W_BR] != 0.0:
        fc = _bridge_at(h, v, (C[C_BR0], C[C_BR1]), P[P_H_R], P[P_MOTION])
    fd = 0.0
    if P[P_ON + W_DRAG] != 0.0:
        fd = _drag_at(h, v, (C[C_D0], C[C_D1], C[C_D2], C[C_D3], C[C_D4]))
    fl_ = _lubrication_at(h, v, (C[C_LUB],), P[P_H_R]) if P[P_ON + W_LUB] != 0.0 else 0.0
    m = C[C_M]
    ma = C[C_MA]
    always = P[P_BUOY]
    other = fg + fs + fc + always * fb
    inertial = fd + (1.0 - always) * fb
    return fg, fb, fs, fc, fd, fl_, m, m + ma, other, inertial, fl_


@_point
def _sliding_acceleration(h, v):
    """``dv/dt = -v^2 / (2 h)``: the acceleration that keeps ``v^2 h``, hence Re_f, constant."""
    return -(v**2) / (2.0 * max(h, GAP_FLOOR))


@_point
def _alpha_raw(h, v, m_eff, other, inertial, lub):
    need = m_eff * _sliding_acceleration(h, v) - other - inertial
    den = lub - inertial
    if not abs(den) > TINY:
        den = TINY
    return need / den


@_point
def sliding_alpha_point(h, v, P, C):
    """The Filippov weight ``alpha`` (unclipped) of lubrication that keeps Re_f constant
    ([Filippov 1988] on the [paper]'s Re_f = 1 switch)."""
    pr = parts_point(h, v, P, C)
    return _alpha_raw(h, v, pr[7], pr[8], pr[9], pr[10])


@_point
def rhs_values(h, v, P, C, regime):
    """``dy/dt`` at one point, as a tuple of ``N_STATE`` floats: ``(m_p + m_a) dv/dt = F_g + F_b + F_s
    + F_c + F_d + F_l`` ([paper] Eq. 1, F_a moved left), buoyancy and drag weighted by ``1 - w``,
    lubrication by ``w`` (0 inertial, 1 lubrication, the clipped Filippov weight sliding); with the
    ``buoyancy = "always"`` option buoyancy has weight 1. The works' rates are ``F_k v``, in the order
    of :data:`impact.forces.WORK_TERMS`. A tuple, so that a compiled caller keeps it in registers."""
    fg, fb, fs, fc, fd, flub, m, m_eff, other, inertial, lub = parts_point(h, v, P, C)
    if regime == SLIDING:
        w = min(max(_alpha_raw(h, v, m_eff, other, inertial, lub), 0.0), 1.0)
    elif regime == LUBRICATION:
        w = 1.0
    else:
        w = 0.0
    total = other + (1.0 - w) * inertial + w * lub
    a = total / m_eff
    always = P[P_BUOY]
    return (v, a, fg * v, (always + (1.0 - always) * (1.0 - w)) * fb * v, fs * v, fc * v, (1.0 - w) * fd * v,
            w * flub * v, -(m_eff - m) * a * v if P[P_ON + W_ADDED] != 0.0 else 0.0)  # fmt: skip


@_point
def rhs_point(h, v, P, C, regime, dy):
    """:func:`rhs_values` into the array ``dy`` (length ``N_STATE``)."""
    r = rhs_values(h, v, P, C, regime)
    for i in range(N_STATE):
        dy[i] = r[i]


@_point
def regime_q(h, v, P):
    """``(Re_f - 1)/(Re_f + 1)`` in [-1, 1], computed without dividing by mu ([paper] section 3)."""
    num = _film_reynolds_excess(h, v, P[P_R], P[P_RHO_F], P[P_MU])
    den = num + 4.0 * P[P_MU]  # = rho_f |v| sqrt(r h) + 2 mu >= 0
    return num / den if den > TINY else -1.0  # no liquid at all: call it lubrication


@numba.njit(cache=True)
def _regimes_ok(h, v, P, C):
    """Which pure regime is consistent with its side of Re_f = 1: each regime's acceleration against
    the sliding one (lubrication must drive Re_f down, inertial up)."""
    pr = parts_point(h, v, P, C)
    m_eff, other, inertial, lub = pr[7], pr[8], pr[9], pr[10]
    a_s = _sliding_acceleration(h, v)
    a_lub = (other + lub) / m_eff
    a_in = (other + inertial) / m_eff
    sv = fl._sign(v)
    return sv * (a_lub - a_s) < 0.0, sv * (a_in - a_s) > 0.0


@numba.njit(cache=True)
def choose_regime_point(h, v, P, C):
    """The regime code at ``(h, v)``: inertial where Re_f > 1, lubrication where Re_f < 1; on the
    surface (within 1e-8) lubrication if its field moves Re_f below 1, else inertial if its field
    moves it above, else sliding (Filippov)."""
    q = regime_q(h, v, P)
    if q > SURFACE_EPS:
        return INERTIAL
    if q < -SURFACE_EPS:
        return LUBRICATION
    lub_ok, in_ok = _regimes_ok(h, v, P, C)
    if lub_ok:
        return LUBRICATION
    return INERTIAL if in_ok else SLIDING


@numba.njit(cache=True)
def next_regime_point(h, v, P, C, old):
    """The regime after a regime-exit event: from sliding, lubrication if the weight left [0, 1] above
    (``alpha >= 1/2``), else inertial; from a pure regime, the other one if its field leaves the
    surface on its own side, else sliding."""
    if old == SLIDING:
        return LUBRICATION if sliding_alpha_point(h, v, P, C) >= 0.5 else INERTIAL
    lub_ok, in_ok = _regimes_ok(h, v, P, C)
    if old == INERTIAL:
        return LUBRICATION if lub_ok else SLIDING
    return INERTIAL if in_ok else SLIDING


@_point
def regime_exit_point(h, v, P, C, regime):
    """The regime-exit event's value: crosses 0 upward when Re_f crosses 1 out of the regime's side,
    or, sliding, when the Filippov weight leaves [0, 1] by more than 1e-8."""
    if regime == SLIDING:
        alpha = sliding_alpha_point(h, v, P, C)
        return max(alpha - 1.0, -alpha) - SLIDING_EPS
    q = regime_q(h, v, P)
    return -q if regime == INERTIAL else q


@_point
def events_values(h, v, P, C, regime):
    """The stage's three event values (a tuple): stage I ``(h, v, exit)`` (wall, stall, regime exit),
    stage III ``(rupture excess, v, exit)`` (rupture, captured, regime exit); directions
    :data:`DIRECTIONS`. The rupture value is :func:`impact.forces.rupture_excess` ([paper] Eq. 4
    corrected, smooth through the apex)."""
    if P[P_STAGE] == 1.0:
        first = h
    else:
        first = _rupture_excess_at(h, v, (C[C_H0], C[C_H0SQ]), P[P_MU], P[P_GAMMA], P[P_MOTION], P[P_CA_MAX])
    return first, v, regime_exit_point(h, v, P, C, regime)


@_point
def events_point(h, v, P, C, regime, out):
    """:func:`events_values` into the array ``out`` (length 3)."""
    out[0], out[1], out[2] = events_values(h, v, P, C, regime)


# ---- column loops: the reference path's entry points (one column = one point of one impact) -------


@numba.njit(cache=True)
def rhs_cols(Y, P, regime, out):
    """:func:`rhs_point` for every column of ``Y`` ``(N_STATE, n)``, parameters ``P`` ``(N_PAR, n)``."""
    dy = np.empty(N_STATE)
    C = np.empty(N_C)
    for j in range(Y.shape[1]):
        derive(P[:, j], C)
        rhs_point(Y[0, j], Y[1, j], P[:, j], C, regime[j], dy)
        out[:, j] = dy


@numba.njit(cache=True)
def events_cols(Y, P, regime, out):
    """:func:`events_point` for every column (``out`` of shape ``(3, n)``)."""
    g = np.empty(3)
    C = np.empty(N_C)
    for j in range(Y.shape[1]):
        derive(P[:, j], C)
        events_point(Y[0, j], Y[1, j], P[:, j], C, regime[j], g)
        out[:, j] = g


@numba.njit(cache=True)
def choose_regime_cols(Y, P, out):
    """:func:`choose_regime_point` for every column."""
    C = np.empty(N_C)
    for j in range(Y.shape[1]):
        derive(P[:, j], C)
        out[j] = choose_regime_point(Y[0, j], Y[1, j], P[:, j], C)


@numba.njit(cache=True)
def next_regime_cols(Y, P, old, out):
    """:func:`next_regime_point` for every column."""
    C = np.empty(N_C)
    for j in range(Y.shape[1]):
        derive(P[:, j], C)
        out[j] = next_regime_point(Y[0, j], Y[1, j], P[:, j], C, old[j])


@numba.njit(cache=True)
def sliding_alpha_cols(Y, P, out):
    """:func:`sliding_alpha_point` for every column."""
    C = np.empty(N_C)
    for j in range(Y.shape[1]):
        derive(P[:, j], C)
        out[j] = sliding_alpha_point(Y[0, j], Y[1, j], P[:, j], C)


@numba.njit(cache=True)
def parts_cols(Y, P, out):
    """:func:`parts_point` for every column (``out`` of shape ``(11, n)``)."""
    C = np.empty(N_C)
    for j in range(Y.shape[1]):
        derive(P[:, j], C)
        pr = parts_point(Y[0, j], Y[1, j], P[:, j], C)
        for i in range(11):
            out[i, j] = pr[i]


#: The compiled point functions both paths call (the identity a test checks).
KERNELS = {"rhs": rhs_point, "events": events_point, "choose_regime": choose_regime_point,
           "next_regime": next_regime_point, "sliding_alpha": sliding_alpha_point}  # fmt: skip
