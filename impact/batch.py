"""The fast integrator: a compiled per-impact Dormand-Prince 5(4), parallel across impacts.

:class:`BatchBackend` (registered as ``"batch"`` in :data:`impact.solvers.BACKENDS`) integrates each
column of a batch to its first terminal event with scipy ``RK45``'s tableau, step-size controller,
error norm, initial step and quartic dense output ([Dormand & Prince 1980]; [Hairer 1993] section
II.4), compiled with numba and run in a ``prange`` loop over the impacts (numba's threads: all
cores by default, ``numba.set_num_threads`` to change).

The physics is not here: every right-hand side and event value is a call of the compiled point
functions of :mod:`impact.kernels` (``rhs_point``, ``events_point``), the very functions behind
:func:`impact.model.rhs` and :data:`impact.model.STAGE_EVENTS` on the reference path.

Event location is the logic of :mod:`impact.events` (the reference path's copy, NumPy), written
here for one impact on its step's dense output: an event fires where it crosses zero in its
direction *once armed* (its value has been strictly on the side it fires from; an unarmed one on its
firing side is searched on ``x = 2^-k`` for the arming side, or holds at the step's start); a pair
of roots inside a step is found at the extremum between them (the events' slopes at the step's
ends, a golden-section search); every event is checked again at the earliest one located (the apex
check of stage III); roots by Illinois to ``4 eps`` of the time. The equality of the two copies is
tested event by event (``tests/test_impact_batch.py``: the same outcomes and step counts as
``simulate(method="RK45")``).

Every solve is bounded: accepted steps, right-hand-side evaluations (every attempt counts, 6 per
step), and, between calls, the wall clock; a non-finite right-hand side fails the impact with the
point where it happened; a step below ``10 ulp`` of the time is a failure (step size underflow).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numba
import numpy as np
from numba import prange

from . import kernels as kn
from .events import ROOT_ITER, SLOPE_STEP
from .forces import TINY
from .solvers import FAILED, STEP_LIMIT, T_BOUND, StageSolution, non_finite_message, register_backend

__all__ = ["BatchBackend", "solve_columns", "solve_columns_serial"]

# Dormand-Prince 5(4) (Dormand & Prince 1980, J. Comput. Appl. Math. 6, 19) with the quartic dense
# output of Shampine (1986, Math. Comp. 46, 135): the coefficients of scipy's RK45, written out here so
# that a sweep does not import scipy.integrate (~37 MB of scipy.optimize/sparse/spatial beside it);
# tests/test_impact_batch.py checks them against scipy.integrate.RK45 value for value.
_C = np.array([0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1])
_A = np.array([
    [0, 0, 0, 0, 0],
    [1 / 5, 0, 0, 0, 0],
    [3 / 40, 9 / 40, 0, 0, 0],
    [44 / 45, -56 / 15, 32 / 9, 0, 0],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
])
_B = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
_E = np.array([-71 / 57600, 0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
_P = np.array([
    [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0, 0, 0, 0],
    [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
    [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
    [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
])
_NS = 6  # stages; K has 7 rows (the last is f at the step's end, FSAL)
_ERROR_ORDER = 4  # the embedded error estimator's order
_ERR_EXP = -1.0 / (_ERROR_ORDER + 1)
_INIT_EXP = 1.0 / (_ERROR_ORDER + 1)
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0
_EPS = float(np.finfo(float).eps)
_SCAN = 64
_GOLDEN_ITER = 48
_INV_PHI = (np.sqrt(5.0) - 1.0) / 2.0
_N_EV = 3
_NS_STATE = kn.N_STATE

#: The decorator of the small helpers of the stepping loop: compiled, cached and inlined into their
#: compiled callers (as the point functions of :mod:`impact.kernels`): a call that is not inlined passes
#: each array argument with an atomic reference-count increment and decrement.
_inline = numba.njit(cache=True, inline="always")

#: Why a compiled solve stopped without an event (the ``kind`` output): the reasons' texts.
_KIND_NONE, _KIND_STEPS, _KIND_NFEV, _KIND_UNDERFLOW, _KIND_NONFINITE = 0, 1, 2, 3, 4


# ---- the event rules of impact.events, for one impact --------------------------------------------


@_inline
def _crossed(g0, g1, d):
    up = (g0 <= 0.0) and (g1 >= 0.0) and (g0 != g1)
    down = (g0 >= 0.0) and (g1 <= 0.0) and (g0 != g1)
    return (up and d > 0) or (down and d < 0) or ((up or down) and d == 0)


@_inline
def _armed_side(g, d):
    if d > 0:
        return g < 0.0
    if d < 0:
        return g > 0.0
    return g != 0.0


@_inline
def _firing_side(g, d):
    if d > 0:
        return g > 0.0
    if d < 0:
        return g < 0.0
    return False


@_inline
def _candidate(g0, g1, d, armed):
    if armed:
        return _crossed(g0, g1, d)
    return _firing_side(g1, d) and not (d * (g1 - g0) < 0.0)


@_inline
def _turning(d0, d1, d):
    towards = not (d * d0 <= 0.0)  # NaN counts as towards
    return towards and (d * d1 < 0.0) and d != 0


@_inline
def _dense1(x, y_old, h, Q, i):
    """scipy's RK45 interpolant of component ``i`` at fraction ``x`` of the step (Horner)."""
    return y_old[i] + h * (x * (Q[i, 0] + x * (Q[i, 1] + x * (Q[i, 2] + x * Q[i, 3]))))


@_inline
def _dense(x, y_old, h, Q, out):
    """scipy's RK45 interpolant at fraction ``x`` of the step, every component."""
    for i in range(y_old.shape[0]):
        out[i] = _dense1(x, y_old, h, Q, i)


@_inline
def _value(x, k, y_old, h, Q, P, C, regime, g):
    """Event ``k`` at fraction ``x`` of the step (``k = -1``: all of them into ``g``). The events see
    ``(h, v)`` only: the work integrals are not interpolated."""
    kn.events_point(_dense1(x, y_old, h, Q, 0), _dense1(x, y_old, h, Q, 1), P, C, regime, g)
    return g[k] if k >= 0 else 0.0


@_inline
def _sgn(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else x)


@numba.njit(cache=True)
def _illinois(k, a, b, fa, fb, tol, y_old, h, Q, P, C, regime, g):
    x = a if fa == 0.0 else b
    if not (fa * fb < 0.0 and np.isfinite(fa) and np.isfinite(fb)):
        return x
    side = 0
    for _ in range(ROOT_ITER):
        den = fb - fa
        xr = (a * fb - b * fa) / (den if den != 0.0 else 1.0)
        if not (xr > a and xr < b) or den == 0.0:
            xr = 0.5 * (a + b)
        fx = _value(xr, k, y_old, h, Q, P, C, regime, g)
        x = xr
        left = _sgn(fx) == _sgn(fa)
        if left and side == 1:
            fb = 0.5 * fb
        if (not left) and side == -1:
            fa = 0.5 * fa
        if left:
            a, fa = xr, fx
        else:
            b, fb = xr, fx
        side = 1 if left else -1
        if fx == 0.0 or (b - a) <= tol or not np.isfinite(fx):
            break
    return x


@numba.njit(cache=True)
def _extremum(k, d, y_old, h, Q, P, C, regime, g):
    a, b = 0.0, 1.0
    c, e = b - _INV_PHI * (b - a), a + _INV_PHI * (b - a)
    fc = d * _value(c, k, y_old, h, Q, P, C, regime, g)
    fe = d * _value(e, k, y_old, h, Q, P, C, regime, g)
    x_hit = c if fc >= fe else e
    top = fc if fc >= fe else fe
    hit = (top >= 0.0) and np.isfinite(fc) and np.isfinite(fe)
    if not hit:
        for _ in range(_GOLDEN_ITER):
            left = fc >= fe  # the maximum is in [a, e]
            if left:
                b, e, fe = e, c, fc
                c = b - _INV_PHI * (b - a)
                new_x = c
            else:
                a, c, fc = c, e, fe
                e = a + _INV_PHI * (b - a)
                new_x = e
            f_new = d * _value(new_x, k, y_old, h, Q, P, C, regime, g)
            if left:
                fc = f_new
            else:
                fe = f_new
            if f_new >= 0.0:
                x_hit, hit = new_x, True
                break
    return x_hit, _value(x_hit, k, y_old, h, Q, P, C, regime, g), hit


@numba.njit(cache=True)
def _locate(k, top, g_start, g_top, d, armed, x_min, y_old, h, Q, P, C, regime, g):
    lo, hi, g_lo, g_hi = 0.0, top, g_start, g_top
    bracket = armed
    if not armed:  # the arming scan: x = top 2^-i until the value is on the arming side
        found = False
        x = hi
        g_lo = 0.0
        for _ in range(_SCAN):
            x = 0.5 * x
            if not (x >= x_min):
                break
            gx = _value(x, k, y_old, h, Q, P, C, regime, g)
            if _armed_side(gx, d):
                lo, g_lo, found = x, gx, True
                break
            hi, g_hi = x, gx
        bracket = found  # not found: the event holds at the step's start
    if bracket:
        return _illinois(k, lo, hi, g_lo, g_hi, x_min, y_old, h, Q, P, C, regime, g)
    return 0.0


@numba.njit(cache=True)
def _first_event(g_old, g_new, dirs, armed, x_min, d_old, d_new, y_old, h, Q, P, C, regime, g_at, g, on):
    """:func:`impact.events.first_event` for one impact (the events ``on``): ``(x, k)`` or ``(inf, -1)``
    (``g_at``, ``g``: scratch for the event values)."""
    best_x, best_k = np.inf, -1
    for k in range(_N_EV):
        if not on[k]:
            continue
        cand = _candidate(g_old[k], g_new[k], dirs[k], armed[k])
        turn = _turning(d_old[k], d_new[k], dirs[k]) and armed[k] and not cand
        top, g_top, go = 1.0, g_new[k], cand
        if turn:  # a pair of roots around an extremum inside the step: bracket up to the extremum
            x_ext, g_ext, hit = _extremum(k, dirs[k], y_old, h, Q, P, C, regime, g)
            if hit:
                go, top, g_top = True, x_ext, g_ext
        if go:
            xk = _locate(k, top, g_old[k], g_top, dirs[k], armed[k], x_min, y_old, h, Q, P, C, regime,
                         g)
            if xk < best_x:
                best_x, best_k = xk, k
    if best_k >= 0 and best_x > 0.0:  # re-check every event at the earliest one
        for _ in range(_N_EV):
            _value(best_x, -1, y_old, h, Q, P, C, regime, g_at)
            changed = False
            for k in range(_N_EV):
                if on[k] and k != best_k and _candidate(g_old[k], g_at[k], dirs[k], armed[k]):
                    xk = _locate(k, best_x, g_old[k], g_at[k], dirs[k], armed[k], x_min, y_old, h, Q, P,
                                 C, regime, g)  # fmt: skip
                    if xk < best_x:
                        best_x, best_k, changed = xk, k, True
            if not changed or not best_x > 0.0:
                break
    return best_x, best_k


# ---- one stage of one impact ----------------------------------------------------------------------


@_inline
def _rms_scaled(x, scale):
    s = 0.0
    for i in range(x.shape[0]):
        s += (x[i] / scale[i]) ** 2
    return np.sqrt(s / x.shape[0])


@_inline
def _stage_sum(K, s, i):
    """``sum_q A[s, q] K[q, i]`` over the stages before ``s`` (in order)."""
    acc_ = 0.0
    for q in range(s):
        acc_ += _A[s, q] * K[q, i]
    return acc_


@_inline
def _store(K, s, f):
    """The right-hand side's tuple ``f`` into row ``s`` of ``K``; whether every component is finite."""
    ok = True
    for i in range(kn.N_STATE):
        K[s, i] = f[i]
        if not np.isfinite(f[i]):
            ok = False
    return ok


@_inline
def _finite(x):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@numba.njit(cache=True)
def _initial_step(t0, y0, f0, P, C, regime, t_bound, rtol, atol, tmp, f1, scale):
    """scipy's ``select_initial_step`` (Hairer, Norsett & Wanner II.4); ``tmp``, ``scale``: scratch."""
    n = y0.shape[0]
    interval = max(t_bound - t0, 0.0)
    for i in range(n):
        scale[i] = atol[i] + abs(y0[i]) * rtol
    d0, d1 = _rms_scaled(y0, scale), _rms_scaled(f0, scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / max(d1, TINY)
    h0 = min(h0, interval)
    for i in range(n):
        tmp[i] = y0[i] + h0 * f0[i]
    kn.rhs_point(tmp[0], tmp[1], P, C, regime, f1)
    for i in range(n):
        tmp[i] = f1[i] - f0[i]
    d2 = _rms_scaled(tmp, scale) / max(h0, TINY)
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(max(d1, d2), TINY)) ** _INIT_EXP
    return min(min(100.0 * h0, h1), interval)


@_inline
def _ev_slopes(y_end, back, f_end, P, C, regime, g_end, g_back, d):
    """The events' slopes at a point, per unit fraction of the step (:func:`impact.events.slopes`):
    ``(g(y_end) - g(y_end - back f_end)) / SLOPE_STEP`` (``back < 0``: ahead of the point)."""
    kn.events_point(y_end[0] - back * f_end[0], y_end[1] - back * f_end[1], P, C, regime, g_back)
    for k in range(_N_EV):
        d[k] = (g_end[k] - g_back[k]) / SLOPE_STEP


@_inline
def _trial_step(t, y, h, P, C, regime, rtol, atol, K, y_new, info):
    """One Dormand-Prince 5(4) trial step of size ``h`` from ``(t, y)`` (``K[0]`` = f(y)): the stages
    into ``K[1:]``, the new state into ``y_new``; returns scipy's scaled error norm, or -1.0 where a
    stage's right-hand side is not finite (``info`` then gets its ``(t, h, v)``)."""
    n = y.shape[0]
    for s in range(1, _NS):  # the stages need (h, v) only: the works' stage values are never used
        h_s = y[0] + h * _stage_sum(K, s, 0)
        v_s = y[1] + h * _stage_sum(K, s, 1)
        if not _store(K, s, kn.rhs_values(h_s, v_s, P, C, regime)):
            info[0], info[1], info[2] = t + _C[s] * h, h_s, v_s
            return -1.0
    for i in range(n):  # every component: the works are the b-weighted quadrature of F_k v
        acc_ = 0.0
        for q in range(_NS):
            acc_ += _B[q] * K[q, i]
        y_new[i] = y[i] + h * acc_
    if not _store(K, _NS, kn.rhs_values(y_new[0], y_new[1], P, C, regime)):
        info[0], info[1], info[2] = t + h, y_new[0], y_new[1]
        return -1.0
    acc_ = 0.0  # scipy's norm: rms over every component of err / (atol + max(|y|, |y_new|) rtol)
    for i in range(n):
        e = 0.0
        for q in range(_NS + 1):
            e += _E[q] * K[q, i]
        acc_ += (h * e / (atol[i] + max(abs(y[i]), abs(y_new[i])) * rtol)) ** 2
    return np.sqrt(acc_ / n)


@_inline
def _next_step(h, en, rejected):
    """scipy RK45's step-size rule: ``(next |h|, accepted)`` after a trial of error norm ``en`` (no
    growth right after a rejection)."""
    if en < 1.0:
        fac = _MAX_FACTOR if en == 0.0 else min(_MAX_FACTOR, _SAFETY * en**_ERR_EXP)
        if rejected:
            fac = min(1.0, fac)
        return h * fac, True
    return h * max(_MIN_FACTOR, _SAFETY * en**_ERR_EXP), False


@_inline
def _dense_coefficients(K, Q, lo, hi):
    """The quartic dense output's coefficients of the step (``Q = K^T P``, scipy's RK45), components
    ``lo`` to ``hi - 1``."""
    for i in range(lo, hi):
        for c in range(4):
            s_ = 0.0
            for q in range(_NS + 1):
                s_ += K[q, i] * _P[q, c]
            Q[i, c] = s_


@_inline
def _may_fire(g_old, g_new, d_old, d_new, dirs, armed, on):
    """Whether any enabled event may fire in the step: a sign change towards its side, or a slope that
    turns (a root pair inside the step) for an armed one."""
    for k in range(_N_EV):
        if on[k] and (_candidate(g_old[k], g_new[k], dirs[k], armed[k])
                      or (_turning(d_old[k], d_new[k], dirs[k]) and armed[k])):
            return True
    return False


@_inline
def _record(hist, hist_n, t, y):
    """Append the point ``(t, y)`` to ``hist`` while it has room."""
    if hist_n[0] < hist.shape[0]:
        hist[hist_n[0], 0] = t
        hist[hist_n[0], 1:] = y
        hist_n[0] += 1


@numba.njit(cache=True)
def _workspace(n):
    """The scratch arrays of :func:`_solve_one` for a state of ``n`` components, allocated once per
    strand: the stage constants, the stages ``K``, the state and the trial state, a point, the event
    values and slopes at both ends of a step (and two more), the events' arming, the dense output."""
    g = np.empty((6, _N_EV))
    return (np.empty(kn.N_C), np.empty((_NS + 1, n)), np.empty(n), np.empty(n), np.empty(n), g[0], g[1], g[2],
            g[3], g[4], g[5], np.empty(_N_EV, dtype=np.bool_), np.empty((n, 4)))  # fmt: skip


@numba.njit(cache=True)
def _solve_one(t0, y0, P, regime, rtol, atol, t_bound, max_steps, max_nfev, y_out, info, hist, hist_n, on,
               ws):  # fmt: skip
    """Integrate one impact's stage from ``(t0, y0)`` to its first terminal event (module docstring).

    Returns ``(t, status, nfev, nsteps, kind)``; the state at the stop goes to ``y_out``; ``info`` gets
    ``(t, h, v)`` of a non-finite right-hand side; accepted points go to ``hist`` (rows ``t, y``) while
    it has room, their number to ``hist_n[0]``; only the events ``on`` (booleans) can fire; ``ws`` is
    the scratch space (:func:`_workspace`), reused from one solve to the next."""
    n = y0.shape[0]
    dirs = kn.DIRECTIONS[0] if P[kn.P_STAGE] == 1.0 else kn.DIRECTIONS[1]
    C, K, y, y_new, tmp, g_old, g_new, g_tmp, g_at, d_old, d_new, armed, Q = ws
    kn.derive(P, C)  # the stage's constants, once
    y[:] = y0
    t = t0
    y_out[:] = y0
    kn.rhs_point(y[0], y[1], P, C, regime, K[0])
    nfev = 1
    if not _finite(K[0]):
        info[0], info[1], info[2] = t0, y0[0], y0[1]
        return t0, -3, nfev, 0, _KIND_NONFINITE
    kn.events_point(y[0], y[1], P, C, regime, g_old)
    for k in range(_N_EV):
        armed[k] = _armed_side(g_old[k], dirs[k])
    h_abs = _initial_step(t0, y, K[0], P, C, regime, t_bound, rtol, atol, tmp, K[1], y_new)
    nfev += 1
    _ev_slopes(y, -SLOPE_STEP * h_abs, K[0], P, C, regime, g_old, g_new, d_old)
    for k in range(_N_EV):  # the slope at the start looks ahead: (g(y + tau f) - g(y)) / SLOPE_STEP
        d_old[k] = -d_old[k]
    rejected = False
    steps = 0
    if hist.shape[0] > 0:
        hist_n[0] = 0
        _record(hist, hist_n, t, y)
    while True:
        if steps >= max_steps:
            return t, -2, nfev, steps, _KIND_STEPS
        if nfev >= max_nfev:
            return t, -2, nfev, steps, _KIND_NFEV
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        h = min(h_abs, t_bound - t)
        if not (h >= min_step):
            return t, -3, nfev, steps, _KIND_UNDERFLOW
        en = _trial_step(t, y, h, P, C, regime, rtol, atol, K, y_new, info)
        nfev += _NS
        if en < 0.0:
            return t, -3, nfev, steps, _KIND_NONFINITE
        h_abs, accepted = _next_step(h, en, rejected)
        rejected = not accepted
        if not accepted:
            continue
        # accepted: events at the step's end and their slopes
        kn.events_point(y_new[0], y_new[1], P, C, regime, g_new)
        _ev_slopes(y_new, SLOPE_STEP * h, K[_NS], P, C, regime, g_new, g_tmp, d_new)
        steps += 1
        if _may_fire(g_old, g_new, d_old, d_new, dirs, armed, on):
            _dense_coefficients(K, Q, 0, 2)  # the event search interpolates (h, v) only
            x_min = 4.0 * _EPS * (abs(t) + abs(h)) / abs(h) + 4.0 * _EPS
            x, k_ev = _first_event(g_old, g_new, dirs, armed, x_min, d_old, d_new, y, h, Q, P, C, regime,
                                   g_at, g_tmp, on)  # fmt: skip
            if k_ev >= 0:
                _dense_coefficients(K, Q, 2, n)  # the works at the event
                _dense(x, y, h, Q, y_out)
                _record(hist, hist_n, t + x * h, y_out)
                return t + x * h, k_ev, nfev, steps, _KIND_NONE
        for k in range(_N_EV):
            armed[k] = armed[k] or _armed_side(g_new[k], dirs[k])
            d_old[k] = d_new[k]
            g_old[k] = g_new[k]
        t = t + h
        y[:] = y_new
        K[0, :] = K[_NS]
        y_out[:] = y
        _record(hist, hist_n, t, y)
        if t >= t_bound:
            return t, -1, nfev, steps, _KIND_NONE


#: The impacts of a batch are dealt to this many interleaved strands (strand ``c`` solves the impacts
#: ``c, c + n_strands, ...``), split over the threads by ``prange``: a grid's neighbouring impacts cost
#: alike, so interleaving balances the threads where contiguous halves did not.
N_STRANDS = 256
#: Strands a thread takes at a time (numba's dynamic scheduling, ``set_parallel_chunksize``): on a
#: shared machine a thread that is descheduled would otherwise hold up the whole batch.
STRAND_CHUNK = 4
#: Batches smaller than this run on the calling thread: a few hundred impacts are ~2 ms of work, and
#: a parallel region waits for its slowest thread (on a shared machine, one without a core: 10-30 ms).
SERIAL_BELOW = 256


@numba.njit(cache=True)
def _solve_strand(c, n_strands, t0, Y0, P, regime, rtol, atol, t_bound, max_steps, max_nfev, t_out, Y_out,
                  status, nfev, nsteps, kind, info, on):  # fmt: skip
    """:func:`_solve_one` for the impacts ``c, c + n_strands, ...`` of a batch (one strand), with its
    buffers allocated once."""
    n, m = Y0.shape[1], Y0.shape[0]
    y_out = np.empty(m)
    inf = np.empty(3)
    hist = np.empty((0, m + 1))
    hn = np.zeros(1, dtype=np.int64)
    y0, at = np.empty(m), np.empty(m)
    ws = _workspace(m)
    for j in range(c, n, n_strands):
        y0[:] = Y0[:, j]
        at[:] = atol[:, j]
        t, st, nf, ns, kd = _solve_one(t0[j], y0, P[j], regime[j], rtol, at, t_bound, max_steps[j],
                                       max_nfev[j], y_out, inf, hist, hn, on, ws)  # fmt: skip
        t_out[j], status[j], nfev[j], nsteps[j], kind[j] = t, st, nf, ns, kd
        Y_out[:, j] = y_out
        info[:, j] = inf


@numba.njit(cache=True, parallel=True)
def solve_columns(t0, Y0, P, regime, rtol, atol, t_bound, max_steps, max_nfev, t_out, Y_out, status, nfev,
                  nsteps, kind, info, on):  # fmt: skip
    """:func:`_solve_one` for every impact (row ``j`` of ``P`` ``(n, N_PAR)``, column ``j`` of ``Y0``),
    in parallel (``prange`` over :data:`N_STRANDS` interleaved strands, :func:`_solve_strand`).
    Outputs are filled per impact."""
    n_strands = min(N_STRANDS, Y0.shape[1])
    for c in prange(n_strands):
        _solve_strand(c, n_strands, t0, Y0, P, regime, rtol, atol, t_bound, max_steps, max_nfev, t_out, Y_out,
                      status, nfev, nsteps, kind, info, on)  # fmt: skip


@numba.njit(cache=True)
def solve_columns_serial(t0, Y0, P, regime, rtol, atol, t_bound, max_steps, max_nfev, t_out, Y_out, status,
                         nfev, nsteps, kind, info, on):  # fmt: skip
    """:func:`solve_columns` on the calling thread (a batch below :data:`SERIAL_BELOW` impacts)."""
    _solve_strand(0, 1, t0, Y0, P, regime, rtol, atol, t_bound, max_steps, max_nfev, t_out, Y_out, status,
                  nfev, nsteps, kind, info, on)  # fmt: skip


@numba.njit(cache=True)
def _solve_one_history(t0, y0, P, regime, rtol, atol, t_bound, max_steps, max_nfev, y_out, info, hist, hist_n,
                       on):  # fmt: skip
    """:func:`_solve_one` called from Python for one impact with a history buffer."""
    return _solve_one(t0, y0, P, regime, rtol, atol, t_bound, max_steps, max_nfev, y_out, info, hist, hist_n,
                      on, _workspace(y0.shape[0]))


#: The history buffer of one impact's stage [accepted points] (``history=True`` only; past it the
#: history stops growing, the solve goes on).
HISTORY_CAPACITY = 100_000


def _message(kind: int, nf_lim: float, info) -> str:
    if kind == _KIND_STEPS:
        return "step limit"
    if kind == _KIND_NFEV:
        return f"evaluation limit ({nf_lim:.0f} right-hand-side evaluations)"
    if kind == _KIND_UNDERFLOW:
        return "step size underflow"
    if kind == _KIND_NONFINITE:
        return non_finite_message(info[0], np.array([info[1], info[2]]))
    return ""


class BatchBackend:
    """The compiled Dormand-Prince 5(4) across a batch (see the module docstring).

    Follows :class:`impact.solvers.Backend` for the model's stages: ``fun`` must be
    :func:`impact.model.rhs` and ``events`` the stage's :data:`impact.model.STAGE_EVENTS` (the compiled
    kernels stand for them); ``t0``, ``max_steps`` and ``max_nfev`` may be arrays of shape ``(N,)``.
    """

    name = "batch"

    def solve(
        self,
        fun: Callable[..., np.ndarray],
        t0,
        y0: np.ndarray,
        params: Mapping[str, Any],
        events: Sequence[Callable[..., np.ndarray]],
        *,
        t_bound: float,
        rtol: float,
        atol,
        max_steps,
        history: bool = False,
        max_nfev=None,
        deadline: float | None = None,
    ) -> StageSolution:
        """Integrate every column of ``y0`` to its first terminal event, ``t_bound`` or a bound."""
        from . import model

        stage = int(params["stage"])
        known = model.STAGE_EVENTS[stage]
        if fun is not model.rhs or any(ev not in known for ev in events):
            raise ValueError("the compiled integrator solves the model's stages only (rhs, STAGE_EVENTS)")
        on = np.array([ev in events for ev in known])
        position = np.array([list(events).index(ev) if ev in events else -1 for ev in known])
        y0 = np.ascontiguousarray(y0, dtype=float)
        n_state, n = y0.shape
        t0s = np.ascontiguousarray(np.broadcast_to(np.asarray(t0, dtype=float), (n,)))
        steps = np.ascontiguousarray(np.broadcast_to(np.asarray(max_steps, dtype=np.int64), (n,)))
        nf = np.inf if max_nfev is None else max_nfev
        nf_lim = np.broadcast_to(np.asarray(nf, dtype=float), (n,))
        nf_int = np.ascontiguousarray(np.minimum(nf_lim, 2.0**62).astype(np.int64))
        atol = np.asarray(atol, dtype=float)
        atol = atol[:, None] if atol.ndim == 1 else atol
        atol = np.ascontiguousarray(np.broadcast_to(atol, (n_state, n)), dtype=float)
        P = np.ascontiguousarray(kn.pack(params, n).T)
        regime = np.ascontiguousarray(np.broadcast_to(np.asarray(params["regime"], dtype=float), (n,)))
        t_out, y_out = t0s.copy(), y0.copy()
        status = np.full(n, T_BOUND, dtype=np.int64)
        nfev, nsteps, kind = (np.zeros(n, dtype=np.int64) for _ in range(3))
        info = np.zeros((3, n))
        hist = None
        if deadline is not None and time.monotonic() > deadline:
            status[:] = STEP_LIMIT
            return StageSolution(t_out, y_out, status, nfev, nsteps, None, ["wall-clock limit"] * n)
        if history:
            hist = []
            for j in range(n):
                buf = np.empty((min(int(steps[j]) + 2, HISTORY_CAPACITY), n_state + 1))
                hn = np.zeros(1, dtype=np.int64)
                yj, inf = np.empty(n_state), np.empty(3)
                res = _solve_one_history(t0s[j], y0[:, j].copy(), P[j], regime[j], float(rtol),
                                         atol[:, j].copy(), float(t_bound), steps[j], nf_int[j], yj, inf, buf,
                                         hn, on)  # fmt: skip
                t_out[j], status[j], nfev[j], nsteps[j], kind[j] = res
                y_out[:, j], info[:, j] = yj, inf
                hist.append((buf[: hn[0], 0].copy(), buf[: hn[0], 1:].T.copy()))
        elif 0 < n < SERIAL_BELOW:
            solve_columns_serial(t0s, y0, P, regime, float(rtol), atol, float(t_bound), steps, nf_int, t_out,
                                 y_out, status, nfev, nsteps, kind, info, on)  # fmt: skip
        elif n:
            old_chunk = numba.set_parallel_chunksize(STRAND_CHUNK)  # dynamic: a thread without a core
            try:  # leaves its strands to the others
                solve_columns(t0s, y0, P, regime, float(rtol), atol, float(t_bound), steps, nf_int, t_out,
                              y_out, status, nfev, nsteps, kind, info, on)  # fmt: skip
            finally:
                numba.set_parallel_chunksize(old_chunk)
        fired = status >= 0
        status[fired] = position[status[fired]]  # the index in the caller's list of events
        msgs = [""] * n
        for j in np.flatnonzero(kind):  # a message only where a solve stopped without an event
            msgs[j] = _message(int(kind[j]), float(nf_lim[j]), info[:, j])
        return StageSolution(t_out, y_out, status.astype(int), nfev, nsteps, hist, msgs)


assert (FAILED, STEP_LIMIT, T_BOUND) == (-3, -2, -1)  # the codes the compiled solve returns
register_backend("batch", BatchBackend())
