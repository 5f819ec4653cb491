"""The fast batch integrator: many impacts at once, each with its own adaptive step (SPEC section 6,
"Speed against error"; issue 7).

Two layers, both physics-free (they call :func:`impact.model.rhs`, the model's events and its regime
logic, which call :mod:`impact.forces`; nothing here knows a force law):

:class:`BatchBackend` (registered as ``"batch"`` in :data:`impact.solvers.BACKENDS`)
    The Dormand-Prince 5(4) pair with scipy's ``RK45`` coefficients, step-size controller and error
    norm, vectorised across the ``N`` columns of a batch: every impact has its own time, step size,
    rejection flag and step count; the right-hand side is evaluated once per stage for all impacts
    still running, and finished impacts are masked out (the working arrays are compacted, so late
    steps cost only what is still running). After each accepted step the stage's terminal events are
    evaluated for every column; a column whose event changed sign in its direction is located by a
    vectorised Illinois (regula falsi) root search on the step's quartic dense output (scipy's
    ``RK45`` interpolant), the earliest event of a column wins. It honours the backend contract of
    :mod:`impact.solvers` (``t0`` and ``max_steps`` may also be per-impact arrays), so
    ``impact.model.simulate(..., method="batch")`` and ``impact.scene.solve`` use it for one impact.

:func:`simulate_batch`
    Stage chaining across the batch, the vectorised twin of :func:`impact.model.simulate`: stage I
    for every wet impact, regime switches (Re_f = 1, Filippov sliding) restarted only for the
    impacts that hit one, the dry bounce, stage III, the same outcomes. Returns a
    :class:`BatchResult` of arrays.

Why NumPy and not a compiled kernel: see ``docs``/the issue-7 note; in short, the force laws stay
the very same vectorised NumPy functions, and across a batch of a few thousand impacts NumPy's
per-call overhead is spread so thin that a compiled per-impact kernel would gain little and would
need a second, compilable copy of the physics.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import RK45

from . import forces as fl
from . import model
from .forces import TINY, WORK_TERMS
from .model import (
    IMPACT_KEYS,
    MAX_STEPS,
    MAX_SWITCHES,
    STAGE_EVENTS,
    STAGE_TIME_LIMIT,
    choose_regime,
    initial_state,
    next_regime,
    rhs,
    stage_params,
    state_scales,
)
from .solvers import FAILED, STEP_LIMIT, T_BOUND, StageSolution, crossed, get_backend, register_backend

__all__ = ["BatchBackend", "BatchResult", "OUTCOMES", "simulate_batch", "next_regime"]

# Dormand-Prince 5(4), exactly scipy's RK45 tableau, controller constants and interpolant.
_A, _B, _C, _E, _P = RK45.A, RK45.B, RK45.C, RK45.E, RK45.P
_N_STAGES = RK45.n_stages
_ERR_EXP = -1.0 / (RK45.error_estimator_order + 1)
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0
_EPS = np.finfo(float).eps
_ROOT_ITER = 80

#: Outcome names; :class:`BatchResult` stores indices into this tuple.
OUTCOMES: tuple[str, ...] = ("rebound", "captured", "stalled", "step_limit", "failed")
_OUT = {name: k for k, name in enumerate(OUTCOMES)}


def _rms(x):
    return np.sqrt(np.mean(x * x, axis=0))


def _take(params: Mapping[str, Any], sel, n: int) -> dict[str, Any]:
    """Columns ``sel`` of a batch of ``n``: ``(n,)`` arrays indexed, scalars (and 0-d arrays) kept as
    scalars so that a parameter shared by the whole batch is computed once (unlike
    :func:`impact.solvers.take`, which broadcasts every value)."""
    out = {}
    for k, v in params.items():
        if isinstance(v, np.ndarray) and v.ndim == 1 and v.shape[0] == n:
            out[k] = v[sel]
        elif isinstance(v, np.ndarray) and v.ndim == 0:
            out[k] = float(v)
        else:
            out[k] = v
    return out


def _subset(params: Mapping[str, Any], sel) -> dict[str, Any]:
    """Columns ``sel`` of parameters whose array values are ``(m,)``; scalars and static values kept."""
    out = {}
    for k, v in params.items():
        out[k] = v[sel] if isinstance(v, np.ndarray) and v.ndim == 1 else v
    return out


class BatchBackend:
    """Vectorised Dormand-Prince 5(4) with per-impact step control (see the module docstring).

    Follows :class:`impact.solvers.Backend`; in addition ``t0`` and ``max_steps`` may be arrays of
    shape ``(N,)`` (impacts restarting a stage after a regime switch at their own times).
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
    ) -> StageSolution:
        """Integrate every column of ``y0`` to its first terminal event, ``t_bound`` or the step limit."""
        y0 = np.asarray(y0, dtype=float)
        n_state, n = y0.shape
        t_start = np.broadcast_to(np.asarray(t0, dtype=float), (n,)).copy()
        limit = np.broadcast_to(np.asarray(max_steps), (n,)).astype(np.int64)
        atol = np.asarray(atol, dtype=float)
        if atol.ndim == 1:
            atol = atol[:, None]
        atol_full = np.ascontiguousarray(np.broadcast_to(atol, (n_state, n)), dtype=float)
        rtol = float(rtol)

        t_out = t_start.copy()
        y_out = y0.copy()
        status = np.full(n, T_BOUND, dtype=int)
        nfev = np.zeros(n, dtype=np.int64)
        nsteps = np.zeros(n, dtype=np.int64)
        hist = [([t_start[j]], [y0[:, j].copy()]) for j in range(n)] if history else None
        messages = [""] * n

        # working (compacted) arrays of the impacts still running
        idx = np.arange(n)
        p = _take(params, idx, n)
        t = t_start.copy()
        t_first = t_start.copy()
        y = y0.copy()
        at = atol_full
        f = fun(t, y, p)
        nfev += 1
        h_abs = self._initial_step(fun, t, y, f, p, t_bound, rtol, at)
        nfev += 1
        rejected = np.zeros(n, dtype=bool)
        steps = np.zeros(n, dtype=np.int64)
        lim = limit.copy()
        g_old = np.array([np.broadcast_to(ev(t, y, p), (n,)) for ev in events], dtype=float).reshape(
            len(events), n
        )
        direction = np.array([getattr(ev, "direction", 0) for ev in events]).reshape(-1, 1)

        while idx.size:
            m = idx.size
            finish = np.zeros(m, dtype=bool)
            # --- step limit reached before this step
            over = steps >= lim
            if over.any():
                status[idx[over]] = STEP_LIMIT
                messages_idx = idx[over]
                for j in messages_idx:
                    messages[j] = "step limit"
                t_out[idx[over]], y_out[:, idx[over]] = t[over], y[:, over]
                finish |= over
            # --- one trial step for every running impact
            min_step = 10.0 * np.abs(np.nextafter(t, np.inf) - t)
            h = np.minimum(h_abs, t_bound - t)
            tiny_step = (h < min_step) & ~finish
            if tiny_step.any():
                status[idx[tiny_step]] = FAILED
                for j in idx[tiny_step]:
                    messages[j] = "step size underflow"
                t_out[idx[tiny_step]], y_out[:, idx[tiny_step]] = t[tiny_step], y[:, tiny_step]
                finish |= tiny_step
            if finish.all():
                break
            if finish.any():
                keep = ~finish
                idx, t, t_first, y, f, h_abs, h = _keep(keep, idx, t, t_first, y, f, h_abs, h)
                rejected, steps, lim, g_old, at = _keep(keep, rejected, steps, lim, g_old, at)
                p = _subset(p, keep)
                m = idx.size
            Kw = np.empty((_N_STAGES + 1, n_state, m))
            K2 = Kw.reshape(_N_STAGES + 1, n_state * m)
            Kw[0] = f
            for s in range(1, _N_STAGES):
                dy = (_A[s, :s] @ K2[:s]).reshape(n_state, m) * h
                Kw[s] = fun(t + _C[s] * h, y + dy, p)
            y_new = y + h * (_B @ K2[:_N_STAGES]).reshape(n_state, m)
            t_new = t + h
            f_new = fun(t_new, y_new, p)
            Kw[_N_STAGES] = f_new
            nfev[idx] += _N_STAGES
            scale = at + np.maximum(np.abs(y), np.abs(y_new)) * rtol
            err = _rms(h * (_E @ K2).reshape(n_state, m) / scale)
            finite = np.isfinite(err) & np.isfinite(y_new[0]) & np.isfinite(y_new[1])
            err = np.where(finite, err, np.inf)  # a non-finite step is rejected (then fails as too small)
            acc = err < 1.0
            # --- step-size control (scipy's RK45 rule, per impact)
            with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
                fac_acc = np.where(err == 0.0, _MAX_FACTOR, np.minimum(_MAX_FACTOR, _SAFETY * err**_ERR_EXP))
                fac_acc = np.where(rejected, np.minimum(1.0, fac_acc), fac_acc)
                fac_rej = np.where(
                    np.isfinite(err), np.maximum(_MIN_FACTOR, _SAFETY * err**_ERR_EXP), _MIN_FACTOR
                )
            h_abs = np.where(acc, h * fac_acc, h * fac_rej)
            rejected = ~acc
            # --- accepted steps: events (evaluated full width; only accepted columns count)
            g_new = np.array(
                [np.broadcast_to(ev(t_new, y_new, p), (m,)) for ev in events], dtype=float
            ).reshape(len(events), m)
            fired = crossed(g_old, g_new, direction)
            fired &= ~((g_old == 0.0) & (t == t_first)) & acc  # not the surface a stage restarted on
            steps += acc
            nsteps[idx] += acc
            fired_col = fired.any(axis=0)
            done = fired_col.copy()
            if fired_col.any():
                c = np.nonzero(fired_col)[0]
                Q = np.tensordot(Kw[:, :, c], _P, axes=(0, 0))  # (n_state, nc, 4)
                hc, tc, yc, pc = h[c], t[c], y[:, c], _subset(p, c)
                best_x = np.full(c.size, np.inf)
                best_k = np.full(c.size, -1)
                for k, ev in enumerate(events):
                    sel = np.nonzero(fired[k, c])[0]
                    if not sel.size:
                        continue
                    cc = c[sel]
                    xk = self._locate(
                        ev,
                        g_old[k, cc],
                        g_new[k, cc],
                        tc[sel],
                        hc[sel],
                        yc[:, sel],
                        Q[:, sel],
                        _subset(pc, sel),
                    )
                    better = xk < best_x[sel]
                    best_x[sel] = np.where(better, xk, best_x[sel])
                    best_k[sel] = np.where(better, k, best_k[sel])
                t_ev = tc + best_x * hc
                y_ev = yc + hc * _dense(Q, best_x)
                cols = idx[c]
                status[cols] = best_k
                t_out[cols], y_out[:, cols] = t_ev, y_ev
                if history:
                    for i, j in enumerate(cols):
                        hist[j][0].append(t_ev[i])
                        hist[j][1].append(y_ev[:, i].copy())
            if history:
                for i in np.nonzero(acc & ~fired_col)[0]:
                    hist[idx[i]][0].append(t_new[i])
                    hist[idx[i]][1].append(y_new[:, i].copy())
            # move the accepted impacts forward
            if acc.all():
                t, y, f, g_old = t_new, y_new, f_new, g_new
            else:
                t = np.where(acc, t_new, t)
                y = np.where(acc, y_new, y)
                f = np.where(acc, f_new, f)
                g_old = np.where(acc, g_new, g_old)
            at_bound = acc & (t >= t_bound) & ~fired_col
            if at_bound.any():
                status[idx[at_bound]] = T_BOUND
                t_out[idx[at_bound]], y_out[:, idx[at_bound]] = t[at_bound], y[:, at_bound]
            done |= at_bound
            if done.any():
                keep = ~done
                idx, t, t_first, y, f, h_abs = _keep(keep, idx, t, t_first, y, f, h_abs)
                rejected, steps, lim, g_old, at = _keep(keep, rejected, steps, lim, g_old, at)
                p = _subset(p, keep)

        hist_out = None
        if history:
            hist_out = [(np.asarray(ts), np.stack(ys, axis=1)) for ts, ys in hist]
        return StageSolution(t_out, y_out, status, nfev, nsteps, hist_out, messages)

    @staticmethod
    def _initial_step(fun, t0, y0, f0, p, t_bound, rtol, atol):
        """scipy's ``select_initial_step`` (Hairer, Norsett & Wanner II.4), per column."""
        interval = np.maximum(t_bound - t0, 0.0)
        scale = atol + np.abs(y0) * rtol
        d0, d1 = _rms(y0 / scale), _rms(f0 / scale)
        h0 = np.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / np.maximum(d1, TINY))
        h0 = np.minimum(h0, interval)
        f1 = fun(t0 + h0, y0 + h0 * f0, p)
        d2 = _rms((f1 - f0) / scale) / np.maximum(h0, TINY)
        with np.errstate(divide="ignore"):
            h1 = np.where(
                (d1 <= 1e-15) & (d2 <= 1e-15),
                np.maximum(1e-6, h0 * 1e-3),
                (0.01 / np.maximum(np.maximum(d1, d2), TINY)) ** (1.0 / (RK45.error_estimator_order + 1)),
            )
        return np.minimum(np.minimum(100 * h0, h1), interval)

    @staticmethod
    def _locate(ev, ga, gb, t_old, h, y_old, Q, p):
        """Where in ``[0, 1]`` (fraction of the step) event ``ev`` crosses zero, per column.

        Illinois regula falsi on the dense output, to ``4 eps`` of the time (as ``brentq`` in
        :class:`impact.solvers.ScipyBackend`); a zero at an end point is that end point.
        """
        x_out = np.where(ga == 0.0, 0.0, 1.0)
        todo = (ga * gb < 0) & np.isfinite(ga) & np.isfinite(gb)
        if not todo.any():
            return x_out
        w = np.nonzero(todo)[0]
        x_res = np.full(w.size, 0.5)
        a, b = np.zeros(w.size), np.ones(w.size)
        fa, fb = ga[w].copy(), gb[w].copy()
        tol = 4 * _EPS * (np.abs(t_old[w]) + np.abs(h[w])) / h[w] + 4 * _EPS
        side = np.zeros(w.size, dtype=np.int8)
        pos = np.arange(w.size)  # positions (in w) of the searches still running
        pw, Qw, yw, tw, hw = _subset(p, w), Q[:, w], y_old[:, w], t_old[w], h[w]
        for _ in range(_ROOT_ITER):
            den = fb - fa
            xr = (a * fb - b * fa) / np.where(den != 0, den, 1.0)
            bad = ~((xr > a) & (xr < b)) | (den == 0)
            xr = np.where(bad, 0.5 * (a + b), xr)
            yx = yw + hw * _dense(Qw, xr)
            fx = np.asarray(np.broadcast_to(ev(tw + xr * hw, yx, pw), xr.shape), dtype=float)
            x_res[pos] = xr
            left = np.sign(fx) == np.sign(fa)
            # Illinois: halve the value kept at an end point that stays twice in a row
            fb = np.where(left & (side == 1), 0.5 * fb, fb)
            fa = np.where(~left & (side == -1), 0.5 * fa, fa)
            a, fa = np.where(left, xr, a), np.where(left, fx, fa)
            b, fb = np.where(left, b, xr), np.where(left, fb, fx)
            side = np.where(left, 1, -1).astype(np.int8)
            live = ~((fx == 0.0) | ((b - a) <= tol) | ~np.isfinite(fx))
            if not live.any():
                break
            if not live.all():
                pos, a, b, fa, fb, tol, side, tw, hw = _keep(live, pos, a, b, fa, fb, tol, side, tw, hw)
                pw, Qw, yw = _subset(pw, live), Qw[:, live], yw[:, live]
        x_out[w] = x_res
        return x_out


def _keep(mask, *arrays):
    """Each array's columns (last axis for 1-d and 2-d arrays) where ``mask``."""
    return tuple(a[..., mask] for a in arrays)


def _dense(Q, x):
    """``sum_k Q[..., k] x^(k+1)`` (scipy's ``RkDenseOutput`` without ``y_old`` and ``h``)."""
    x = np.asarray(x, dtype=float)
    return x * (Q[..., 0] + x * (Q[..., 1] + x * (Q[..., 2] + x * Q[..., 3])))  # Horner


register_backend("batch", BatchBackend())


@dataclass
class BatchResult:
    """Many impacts, all stages (arrays of shape ``(N,)``; same meanings as
    :class:`impact.model.ImpactResult`, whose formulas for the derived energies it reuses)."""

    v0: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    v3: np.ndarray
    outcome_code: np.ndarray
    mass: np.ndarray
    works_stage1: dict[str, np.ndarray]
    works_stage3: dict[str, np.ndarray]
    closure: np.ndarray
    nfev: np.ndarray
    nsteps: np.ndarray
    switches: np.ndarray
    duration_stage1: np.ndarray
    duration_stage3: np.ndarray
    method: str = "batch"
    rtol: float = float("nan")
    extra: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(np.size(self.v0))

    @property
    def outcome(self) -> np.ndarray:
        """Outcome names (``numpy`` array of str)."""
        return np.asarray(OUTCOMES, dtype=object)[self.outcome_code]

    e0 = property(lambda self: 0.5 * self.mass * self.v0**2, doc="Initial kinetic energy [J].")
    works = model.ImpactResult.works
    de_wet = model.ImpactResult.de_wet
    de_wet_paper = model.ImpactResult.de_wet_paper
    de_dissipated = model.ImpactResult.de_dissipated

    @property
    def e_wet(self) -> np.ndarray:
        """``|v3| / |v0|``."""
        return np.abs(self.v3) / np.maximum(np.abs(self.v0), TINY)


def _impact_arrays(impact: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], int]:
    arrs = {k: np.asarray(impact[k], dtype=float) for k in IMPACT_KEYS}
    shape = np.broadcast_shapes(*(a.shape for a in arrs.values()))
    n = int(np.prod(shape)) if shape else 1
    return {k: np.broadcast_to(a, shape).reshape(n).copy() for k, a in arrs.items()}, n


def simulate_batch(
    impact: Mapping[str, Any],
    *,
    method: str = "batch",
    rtol: float = 1e-8,
    atol: float | None = None,
    max_steps: int = MAX_STEPS,
    max_switches: int = MAX_SWITCHES,
    terms: Iterable[str] | None = None,
    t_bound: float = STAGE_TIME_LIMIT,
) -> BatchResult:
    """Chain stages I, II, III for a batch of impacts (impact parameters of :data:`impact.model.IMPACT_KEYS`,
    each a float or an array; they broadcast to ``N`` impacts).

    With ``method="batch"`` all impacts are integrated together by :class:`BatchBackend`; with any
    other registered method (``"RK45"``, ...) each impact goes through :func:`impact.model.simulate`
    (the reference path). Arguments as :func:`impact.model.simulate`.
    """
    imp, n = _impact_arrays(impact)
    # parameters shared by the whole batch stay scalars in the stage parameters (computed once)
    shared = {k for k in IMPACT_KEYS if np.ndim(impact[k]) == 0 or np.all(imp[k] == imp[k][0])}
    if method != "batch":
        return _loop(
            imp,
            n,
            method=method,
            rtol=rtol,
            atol=atol,
            max_steps=max_steps,
            max_switches=max_switches,
            terms=terms,
            t_bound=t_bound,
        )
    backend = get_backend("batch")
    v0 = -np.abs(imp["v0"])
    m = fl.particle_mass(imp["r"], imp["rho_s"])
    atol_all = (1e-3 * rtol if atol is None else atol) * state_scales(imp)
    nfev = np.zeros(n, dtype=np.int64)
    nsteps = np.zeros(n, dtype=np.int64)
    switches = np.zeros(n, dtype=np.int64)
    zero_w = {k: np.zeros(n) for k in WORK_TERMS}
    w1 = {k: v.copy() for k, v in zero_w.items()}
    w3 = {k: v.copy() for k, v in zero_w.items()}
    v1, v2, v3 = v0.copy(), np.full(n, np.nan), np.full(n, np.nan)
    outcome = np.full(n, _OUT["failed"], dtype=np.int8)
    closure = np.zeros(n)
    d1, d3 = np.zeros(n), np.zeros(n)

    dry = imp["delta"] <= 0.0
    v2[dry] = -imp["e_dry"][dry] * v0[dry]
    v3[dry] = v2[dry]
    outcome[dry] = np.where(v2[dry] > 0, _OUT["rebound"], _OUT["captured"])

    def run_stage(stage, cols, y0):
        """Stage ``stage`` for impacts ``cols``; returns (y_end, status name index, t_end)."""
        sub = {k: (float(v[0]) if k in shared else v[cols]) for k, v in imp.items()}
        p = stage_params(sub, stage, terms)
        k = cols.size
        p["regime"] = np.broadcast_to(choose_regime(y0, p), (k,)).astype(float).copy()
        events = STAGE_EVENTS[stage]
        exit_k = [e.__name__ for e in events].index("ev_regime_exit")
        t = np.zeros(k)
        y = y0.copy()
        stat = np.full(k, STEP_LIMIT)
        pend = np.arange(k)
        for _ in range(max_switches + 1):
            budget = max_steps - nsteps[cols[pend]]
            out = budget <= 0
            stat[pend[out]] = STEP_LIMIT
            pend = pend[~out]
            if not pend.size:
                break
            sol = backend.solve(
                rhs, t[pend], y[:, pend], _take(p, pend, k), events,
                t_bound=t_bound, rtol=rtol, atol=atol_all[:, cols[pend]], max_steps=budget[~out],
            )  # fmt: skip
            nfev[cols[pend]] += sol.nfev
            nsteps[cols[pend]] += sol.nsteps
            t[pend], y[:, pend], stat[pend] = sol.t, sol.y, sol.status
            sw = sol.status == exit_k
            if not sw.any():
                pend = pend[:0]
                break
            pend = pend[sw]
            switches[cols[pend]] += 1
            pp = _take(p, pend, k)
            p["regime"][pend] = next_regime(y[:, pend], pp)
        stat[pend] = STEP_LIMIT  # still switching after max_switches
        return y, stat, t

    def works_into(dst, cols, y):
        for j, name in enumerate(WORK_TERMS):
            dst[name][cols] = y[2 + j]

    wet = np.nonzero(~dry)[0]
    if wet.size:
        y1, s1, t1 = run_stage(1, wet, initial_state(imp["delta"][wet], v0[wet]))
        works_into(w1, wet, y1)
        v1[wet] = y1[1]
        d1[wet] = t1
        closure[wet] = np.abs(0.5 * m[wet] * (y1[1] ** 2 - v0[wet] ** 2) - y1[2:].sum(axis=0))
        names1 = [e.__name__ for e in STAGE_EVENTS[1]]
        stalled = s1 == names1.index("ev_stall")
        wall = s1 == names1.index("ev_wall")
        cs = wet[stalled]
        v1[cs] = v2[cs] = v3[cs] = 0.0
        outcome[cs] = _OUT["stalled"]
        other = wet[~stalled & ~wall]
        outcome[other] = np.where(
            s1[~stalled & ~wall] == FAILED,
            _OUT["failed"],
            np.where(s1[~stalled & ~wall] == T_BOUND, _OUT["failed"], _OUT["step_limit"]),
        )
        cw = wet[wall]
        v2[cw] = -imp["e_dry"][cw] * v1[cw]
        capt = cw[v2[cw] <= 0.0]
        v3[capt] = 0.0
        outcome[capt] = _OUT["captured"]
        c3 = cw[v2[cw] > 0.0]
        if c3.size:
            y3, s3, t3 = run_stage(3, c3, initial_state(np.zeros(c3.size), v2[c3]))
            works_into(w3, c3, y3)
            v3[c3] = y3[1]
            d3[c3] = t3
            closure[c3] += np.abs(0.5 * m[c3] * (y3[1] ** 2 - v2[c3] ** 2) - y3[2:].sum(axis=0))
            names3 = [e.__name__ for e in STAGE_EVENTS[3]]
            rup = s3 == names3.index("ev_rupture")
            cap = s3 == names3.index("ev_captured")
            outcome[c3[rup]] = _OUT["rebound"]
            outcome[c3[cap]] = _OUT["captured"]
            v3[c3[cap]] = 0.0
            rest = ~rup & ~cap
            outcome[c3[rest]] = np.where(s3[rest] == STEP_LIMIT, _OUT["step_limit"], _OUT["failed"])
    return BatchResult(
        v0, v1, v2, v3, outcome, m, w1, w3, closure, nfev, nsteps, switches, d1, d3, method="batch", rtol=rtol
    )


def _loop(imp, n, **kwargs) -> BatchResult:
    """The reference path: :func:`impact.model.simulate` per impact, gathered into a BatchResult."""
    rows = [model.simulate({k: v[j] for k, v in imp.items()}, **kwargs) for j in range(n)]
    arr = lambda name: np.array([getattr(r, name) for r in rows], dtype=float)  # noqa: E731
    w1 = {k: np.array([r.works_stage1[k] for r in rows]) for k in WORK_TERMS}
    w3 = {k: np.array([r.works_stage3[k] for r in rows]) for k in WORK_TERMS}
    code = np.array([_OUT.get(r.outcome, _OUT["failed"]) for r in rows], dtype=np.int8)
    return BatchResult(
        arr("v0"), arr("v1"), arr("v2"), arr("v3"), code, arr("mass"), w1, w3, arr("closure"),
        arr("nfev").astype(np.int64), arr("nsteps").astype(np.int64), arr("switches").astype(np.int64),
        arr("duration_stage1"), arr("duration_stage3"),
        method=str(kwargs["method"]), rtol=float(kwargs["rtol"]),
    )  # fmt: skip
