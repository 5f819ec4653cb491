"""The ODE model of one stage: state layout, right-hand side, regimes and events ([paper] section 3).

:mod:`impact.chain` chains the stages (I, the dry bounce, III) with these pieces; a backend of
:mod:`impact.solvers` integrates them. Everything here is pure and vectorised over impacts.

State layout
------------
One impact's state is a vector of :data:`N_STATE` numbers; a batch is an array ``(N_STATE, N)``::

    y[0]            h      gap between the sphere's bottom and the wall [m]
    y[1]            v      dh/dt [m/s], negative downward
    y[2 + k]        W_k    work done so far in this stage by term WORK_TERMS[k] [J]

with :data:`impact.forces.WORK_TERMS` = ``(gravity, buoyancy, surface_tension, bridge, drag,
lubrication, added_mass)``. A term that is not active in a stage has zero work rate. Energy closure
is ``(m_p/2)(v_end^2 - v_start^2) - sum_k W_k = 0`` per stage: it checks the integrator, because every
work is integrated on its own (``dW_k/dt = F_k v``; for the added mass ``-m_a (dv/dt) v``).

Stage parameters
----------------
:func:`stage_params` turns the *impact parameters* (a mapping of floats or ``(N,)`` arrays, see
:data:`IMPACT_KEYS`; :meth:`impact.scene.Scene.params` builds it) into the mapping the right-hand side
takes: ``r, rho_s, g, rho_f, gamma, mu, h_r, V_b, geometry, beta, theta`` (the stage's angles),
``motion`` (the stage's direction of motion, -1 in stage I and +1 in stage III: the ``v/|v|`` of F_s
and F_c, fixed per stage so that the right-hand side is smooth where a stage ends at ``v = 0``),
``regime`` (per impact, see below), the model options ``buoyancy`` and ``ca_max`` (below), and two
static entries, ``stage`` (1 or 3) and ``terms`` (the tuple of active force names, the same for the
whole batch).

Model options
-------------
Two of the paper's modelling choices are impact parameters, so that they are recorded with every
impact and can be swept: ``buoyancy`` (:data:`BUOYANCY`: 0 ``"paper"``, buoyancy switched off with the
drag where Re_f < 1; 1 ``"always"``, buoyancy is hydrostatic and acts in every regime, only the drag
gives way to lubrication) and ``ca_max`` (the rupture correlation's capillary number is clipped
there; ``inf``, the paper's, uses the correlation at any Ca). The bridge volume, the third, is the
value ``V_b`` itself (:func:`impact.forces.bridge_volume`).

Regimes (the Re_f = 1 switch)
-----------------------------
``regime`` is a float array of codes: :data:`INERTIAL` (0; Re_f >= 1: buoyancy + drag, or the drag
alone with ``buoyancy = "always"``),
:data:`LUBRICATION` (1; Re_f < 1: F_l), :data:`SLIDING` (2). The switch is an event
(:func:`ev_regime_exit`), never a silent discontinuity. Where both regimes push the state back onto
Re_f = 1 (the hard case "parameters that hover at Re_f = 1"), the driver does not chatter: it
follows the Filippov sliding solution, in which the resistance is the blend
``alpha F_l + (1 - alpha)(F_b + F_d)`` with the ``alpha`` in [0, 1] that keeps ``v^2 h`` (hence Re_f)
constant, i.e. ``dv/dt = -v^2 / (2 h)``; it leaves sliding when ``alpha`` reaches 0 or 1.
:func:`choose_regime` makes the decision, vectorised.

Events (all terminal; direction +1 or -1 as listed)
---------------------------------------------------
Stage I (h from delta down to 0): :func:`ev_wall` (h = 0, -1), :func:`ev_stall` (v = 0, +1: the
meniscus holds the sphere), :func:`ev_regime_exit` (+1). Stage III (h from 0 up): :func:`ev_rupture`
(h = h_rup(v), +1), :func:`ev_captured` (v = 0, -1), :func:`ev_regime_exit` (+1).
:data:`STAGE_EVENTS` lists them per stage.

References
----------
See ``docs/references.md``: [paper] section 3 and Eq. 1 (the stages, the forces, the Re_f = 1
switch); [Lian 1993] and [Pitois 2000] (the rupture distance of the stage III event);
[Filippov 1988] (the sliding solution, the standard treatment of a discontinuous right-hand side).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from . import forces as fl
from . import kernels as kn
from .forces import WORK_TERMS

__all__ = [
    "N_STATE",
    "STATE_NAMES",
    "INERTIAL",
    "LUBRICATION",
    "SLIDING",
    "IMPACT_KEYS",
    "stage_params",
    "stage_terms",
    "rhs",
    "force_parts",
    "sliding_alpha",
    "choose_regime",
    "ev_wall",
    "ev_stall",
    "ev_rupture",
    "ev_captured",
    "ev_regime_exit",
    "next_regime",
    "STAGE_EVENTS",
    "state_scales",
    "initial_state",
    "WORK_INDEX",
    "BUOYANCY",
    "MAX_STEPS",
    "MAX_NFEV",
    "MAX_SWITCHES",
    "STAGE_TIME_LIMIT",
    "TIME_LIMIT",
]

N_WORK = len(WORK_TERMS)
#: Length of one impact's state vector.
N_STATE = 2 + N_WORK
#: Names of the state components, in order.
STATE_NAMES: tuple[str, ...] = ("h", "v", *(f"work_{k}" for k in WORK_TERMS))
#: Work term name -> its row in the state.
WORK_INDEX: dict[str, int] = {name: 2 + k for k, name in enumerate(WORK_TERMS)}

INERTIAL, LUBRICATION, SLIDING = kn.INERTIAL, kn.LUBRICATION, kn.SLIDING

#: Keys of the impact parameters (SI; angles in rad). ``v0`` is signed (negative, falling),
#: ``geometry`` is 1 for the paper's equal-sphere bridge (Eq. 3), 2 for sphere-plate; ``buoyancy`` and
#: ``ca_max`` are the model options (module docstring).
IMPACT_KEYS: tuple[str, ...] = (
    "r", "rho_s", "g", "rho_f", "gamma", "mu", "h_r", "V_b", "geometry",
    "beta1", "theta1", "beta3", "theta3", "delta", "v0", "e_dry", "buoyancy", "ca_max",
)  # fmt: skip

#: The buoyancy option -> its code in the impact parameters: ``"paper"`` switches buoyancy off with the
#: drag where Re_f < 1 ([paper] section 3); ``"always"`` keeps it in every regime (it is hydrostatic).
BUOYANCY: dict[str, float] = {"paper": 0.0, "always": 1.0}

#: Default bounds of a solve (both drivers, :func:`impact.chain.simulate` and
#: :func:`impact.chain.simulate_batch`): accepted steps and right-hand-side evaluations (the bound on
#: *attempted* steps) over the whole impact, regime switches per stage, stage-local time [s], and the
#: wall-clock time of one call [s].
MAX_STEPS = 200_000
MAX_NFEV = 4_000_000
MAX_SWITCHES = 100
STAGE_TIME_LIMIT = 1.0e4
TIME_LIMIT = 600.0

# on the switching surface within kn.SURFACE_EPS; sliding ends when the Filippov weight leaves
# [-kn.SLIDING_EPS, 1 + kn.SLIDING_EPS]: a touch of 0 or 1 (a pure regime's field tangent to the surface,
# and back) is no exit, and the regime entered pushes off the surface at once


def stage_terms(stage: int, terms: Iterable[str] | None = None) -> tuple[str, ...]:
    """The force terms active in ``stage`` (1 or 3), optionally restricted to ``terms``.

    Stage I has the meniscus force F_s and no bridge; stage III the bridge F_c and no F_s. The
    added mass is named ``"added_mass"``.

    References
    ----------
    [paper] section 3 (the forces of each stage).
    """
    drop = "bridge" if stage == 1 else "surface_tension"
    wanted = WORK_TERMS if terms is None else tuple(terms)
    return tuple(k for k in WORK_TERMS if k != drop and k in wanted)


def stage_params(
    impact: Mapping[str, Any], stage: int, terms: Iterable[str] | None = None, regime=None
) -> dict[str, Any]:
    """The right-hand-side parameters of ``stage`` from the impact parameters (see module docstring)."""
    p = {k: impact[k] for k in ("r", "rho_s", "g", "rho_f", "gamma", "mu", "h_r", "V_b", "geometry")}
    p["buoyancy"] = impact.get("buoyancy", BUOYANCY["paper"])
    p["ca_max"] = impact.get("ca_max", np.inf)
    p["beta"] = impact["beta1"] if stage == 1 else impact["beta3"]
    p["theta"] = impact["theta1"] if stage == 1 else impact["theta3"]
    p["motion"] = -1.0 if stage == 1 else 1.0  # v/|v| of F_s and F_c: down in stage I, up in III
    p["regime"] = np.asarray(LUBRICATION if regime is None else regime, dtype=float)
    p["stage"] = int(stage)
    p["terms"] = stage_terms(stage, terms)
    return p


_NUMBER = (float, int, np.floating, np.integer)


def _scalar_columns(y, p: Mapping[str, Any]):
    """:func:`_columns` for one point of one impact (``y`` of shape ``(N_STATE,)``, every parameter a
    number): the reference path's case, without broadcasting (``None`` when it does not apply)."""
    if y.ndim != 1:
        return None
    regime = p.get("regime", LUBRICATION)
    vals = [p.get(k, kn.PARAM_DEFAULTS.get(k)) for k in kn.PARAM_NAMES]
    if not isinstance(regime, _NUMBER) or not all(isinstance(v, _NUMBER) for v in vals):
        return None
    P = np.array([*vals, *kn.flags(tuple(p["terms"]), float(p["stage"]))], dtype=float).reshape(-1, 1)
    return np.ascontiguousarray(y.reshape(-1, 1)), P, np.array([float(regime)]), ()


def _columns(y, p: Mapping[str, Any]):
    """``y`` as ``(N_STATE, n)`` columns, the packed parameters ``(N_PAR, n)``, the regimes ``(n,)`` and
    the shape of one state component (``y[0]`` broadcast against the array parameters)."""
    y = np.asarray(y, dtype=float)
    one = _scalar_columns(y, p)
    if one is not None:
        return one
    regime = np.asarray(p.get("regime", LUBRICATION), dtype=float)
    shapes = [np.shape(p[k]) for k in kn.PARAM_NAMES if k in p]
    shape = np.broadcast_shapes(y.shape[1:], regime.shape, *shapes)
    n = int(np.prod(shape)) if shape else 1
    lead = (1,) * (len(shape) - (y.ndim - 1))
    Y = np.broadcast_to(y.reshape(y.shape[0], *lead, *y.shape[1:]), (y.shape[0], *shape))
    Y = np.ascontiguousarray(Y.reshape(y.shape[0], n))
    regime = np.ascontiguousarray(np.broadcast_to(regime, shape).reshape(n))
    return Y, kn.pack(p, n), regime, shape


def force_parts(h, v, p: Mapping[str, Any]) -> dict[str, Any]:
    """Every active force at ``(h, v)`` and the sums the regime logic needs (from the compiled
    :func:`impact.kernels.parts_point`).

    Returns a dict with one entry per active force term (N), plus ``m`` (particle mass), ``m_eff``
    (with the added mass), ``other`` (gravity + meniscus or bridge, and buoyancy where the option
    ``buoyancy`` is ``"always"``), ``inertial`` (drag, and buoyancy with the paper's option) and ``lub``
    (lubrication).
    """
    h, v = np.broadcast_arrays(np.asarray(h, float), np.asarray(v, float))
    Y, P, _, shape = _columns(np.stack([h, v]), p)
    out = np.empty((11, Y.shape[1]))
    kn.parts_cols(Y, P, out)
    names = ("gravity", "buoyancy", "surface_tension", "bridge", "drag", "lubrication")
    res = {k: out[i].reshape(shape) for i, k in enumerate(names) if k in p["terms"]}
    for i, k in enumerate(("m", "m_eff", "other", "inertial", "lub")):
        res[k] = out[6 + i].reshape(shape)
    return res


def sliding_alpha(t, y, p) -> np.ndarray:
    """The Filippov weight ``alpha`` (unclipped) at state ``y`` (shape of ``y[0]``): the blend
    ``alpha F_l + (1 - alpha)(F_b + F_d)`` that keeps Re_f constant on the switching surface
    (:func:`impact.kernels.sliding_alpha_point`).

    References
    ----------
    Filippov's sliding solution (module docstring) on the [paper]'s Re_f = 1 switch (section 3).
    """
    Y, P, _, shape = _columns(y, p)
    out = np.empty(Y.shape[1])
    kn.sliding_alpha_cols(Y, P, out)
    return out.reshape(shape)


def rhs(t, y, p: Mapping[str, Any]) -> np.ndarray:
    """Right-hand side ``dy/dt`` of a stage (state layout in the module docstring).

    ``(m_p + m_a) dv/dt = F_g + F_b + F_s + F_c + F_d + F_l`` (paper Eq. 1, F_a moved left), with
    buoyancy and drag weighted by ``1 - w`` and lubrication by ``w``, ``w`` = 0 (inertial),
    1 (lubrication) or the clipped sliding weight; with ``buoyancy = "always"`` buoyancy has weight 1.
    Pure; ``y`` of shape ``(N_STATE,)`` or ``(N_STATE, N)``, array parameters broadcastable to ``y[0]``.
    A thin wrapper: the physics is the compiled :func:`impact.kernels.rhs_point`, the one the fast
    integrator calls.

    References
    ----------
    [paper] Eq. 1 (the equation of motion) and section 3 (lubrication below Re_f = 1, buoyancy and
    drag above).
    """
    Y, P, regime, shape = _columns(y, p)
    out = np.empty_like(Y)
    kn.rhs_cols(Y, P, regime, out)
    return out.reshape((N_STATE, *shape))


def choose_regime(y, p: Mapping[str, Any]) -> np.ndarray:
    """The regime code at state ``y``, vectorised (:func:`impact.kernels.choose_regime_point`).

    Off the switching surface: inertial where Re_f > 1, lubrication where Re_f < 1. On it (within
    a relative 1e-8): lubrication if its field moves Re_f below 1, else inertial if its field moves
    Re_f above 1, else sliding (both fields push onto the surface: Filippov).

    References
    ----------
    [paper] section 3 (the Re_f = 1 switch); Filippov's sliding solution (module docstring).
    """
    Y, P, _, shape = _columns(y, p)
    out = np.empty(Y.shape[1])
    kn.choose_regime_cols(Y, P, out)
    return out.reshape(shape)


def _event(direction: int, index: int):
    def deco(f):
        def ev(t, y, p):
            Y, P, regime, shape = _columns(y, p)
            out = np.empty((3, Y.shape[1]))
            kn.events_cols(Y, P, regime, out)
            return out[index].reshape(shape)

        ev.__name__, ev.__qualname__, ev.__doc__ = f.__name__, f.__name__, f.__doc__
        ev.direction, ev.terminal, ev.index = direction, True, index
        return ev

    return deco


@_event(-1, 0)
def ev_wall(t, y, p):
    """Stage I reaches the wall: ``h`` crosses 0 downward."""


@_event(+1, 1)
def ev_stall(t, y, p):
    """Stage I stalls: ``v`` crosses 0 upward (the meniscus force exceeds the net weight)."""


@_event(+1, 0)
def ev_rupture(t, y, p):
    """Stage III: the bridge ruptures, the gap reaches ``h_rup(v)`` going up.

    The value is :func:`impact.forces.rupture_excess` (the sign of ``h - h_rup(v)``, smooth through
    the apex), so that a rupture just before the apex is not lost between two roots of one step.

    References
    ----------
    [paper] Eq. 4 corrected after [Lian 1993] and [Pitois 2000] (:func:`impact.forces.rupture_distance`).
    """


@_event(-1, 1)
def ev_captured(t, y, p):
    """Stage III: the bridge stops the sphere before rupture, ``v`` crosses 0 downward."""


@_event(+1, 2)
def ev_regime_exit(t, y, p):
    """Leaving the current regime: crosses 0 upward when Re_f crosses 1 out of the regime's side, or,
    while sliding, when the Filippov weight leaves [0, 1] (by more than 1e-8: a touch of a bound, where
    a pure regime's field is tangent to the surface and turns back, is no exit)."""


#: Events per stage, in the order whose indices a backend's ``status`` reports (the compiled
#: :func:`impact.kernels.events_point` computes them, in this order, directions
#: :data:`impact.kernels.DIRECTIONS`).
STAGE_EVENTS = {1: (ev_wall, ev_stall, ev_regime_exit), 3: (ev_rupture, ev_captured, ev_regime_exit)}


def next_regime(y: np.ndarray, p: Mapping[str, Any]) -> np.ndarray:
    """The regime after a regime-exit event, vectorised (:func:`impact.kernels.next_regime_point`;
    the fast integrator calls the same function).

    From sliding: lubrication if the Filippov weight left [0, 1] above (``alpha >= 1/2``), else
    inertial. From a pure regime, on the surface Re_f = 1: the other regime if its field leaves the
    surface on its own side, else sliding.
    """
    Y, P, regime, shape = _columns(y, p)
    out = np.empty(Y.shape[1])
    kn.next_regime_cols(Y, P, regime, out)
    return out.reshape(shape)


def state_scales(impact: Mapping[str, Any]) -> np.ndarray:
    """Typical magnitude of each state component (length, speed, energy), shape ``(N_STATE, ...)``:
    multiply by a relative tolerance to get an absolute one."""
    v0 = np.abs(impact["v0"])
    length = np.maximum.reduce(
        [np.asarray(impact["delta"], float), np.cbrt(impact["V_b"]) * 1.0, np.asarray(impact["h_r"], float)]
    )
    speed = np.maximum(v0, np.sqrt(2.0 * impact["g"] * length))
    m = fl.particle_mass(impact["r"], impact["rho_s"])
    energy = 0.5 * m * speed**2
    return np.stack([length, speed, *([energy] * N_WORK)])


def initial_state(h0, v0) -> np.ndarray:
    """A stage's initial state: gap, velocity, zero works (shape ``(N_STATE,) + shape(h0)``)."""
    h0, v0 = np.broadcast_arrays(np.asarray(h0, float), np.asarray(v0, float))
    y = np.zeros((N_STATE,) + h0.shape)
    y[0], y[1] = h0, v0
    return y
