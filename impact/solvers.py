"""Integration backends behind one signature (the habit of ``scipy.integrate._ivp``: a registry of methods).

A backend integrates **one stage** of the impact model for a batch of ``N`` impacts, from ``t0`` until
the first terminal event of each impact, ``t_bound`` or the step limit, and reports what stopped it
as a status code, never an exception. :mod:`impact.chain` chains the stages and :mod:`impact.model`
decides the regimes; the backend knows nothing about the physics.

The contract (what a plug-in such as the batch integrator, :mod:`impact.batch`, must implement)
-------------------------------------------------------------------------------------------
A backend is an object with a ``name`` attribute and a method::

    solve(fun, t0, y0, params, events, *, t_bound, rtol, atol, max_steps, history=False,
          max_nfev=None, deadline=None) -> StageSolution

``fun(t, y, params) -> dydt``
    The right-hand side (:func:`impact.model.rhs`). ``y`` has shape ``(n_state,)`` or ``(n_state, N)``;
    ``params`` is a mapping whose array values broadcast against ``y[0]`` (shape ``()`` or ``(N,)``)
    plus static entries (``"terms"``, ``"stage"``) that are the same for the whole batch. The result has
    the shape of ``y``. ``fun`` is pure: a backend may call it with any subset of columns, provided it
    slices the array-valued ``params`` the same way (:func:`take`).
``t0``
    Start time, a float or one per impact (times are stage-local).
``y0``
    Initial state, shape ``(n_state, N)``.
``events``
    Sequence of callables ``event(t, y, params) -> array`` with the shape of ``y[0]``, each with
    attributes ``direction`` (+1: fires when the value crosses zero upward, -1 downward, 0 both) and
    ``terminal`` (True for every event of this model). Where in a step an event fires is decided by
    :func:`impact.events.first_event`, the one copy of that logic: an event is armed only once its
    value has been on the side it fires from (a stage restarted on the surface where the previous one
    stopped neither loses its next crossing nor fires again at once), pairs of roots inside a step are
    found at the value's extremum, and every event is checked again at the earliest one.
``t_bound, rtol, atol, max_steps``
    Integration end, relative tolerance, absolute tolerance (scalar or shape ``(n_state,)`` or
    ``(n_state, N)``), and the maximum number of accepted steps per impact (or one per impact).
``max_nfev, deadline``
    The bound on right-hand-side evaluations per impact (hence on attempted steps, accepted or not)
    and the wall-clock deadline (``time.monotonic()``), or ``None``: past either, an impact stops with
    :data:`STEP_LIMIT` and the reason. A non-finite right-hand side stops it with :data:`FAILED` and
    the point where it happened.
``history``
    When True, also return every accepted step (for time histories and plots).

It returns a :class:`StageSolution` with, per impact: the time and state at the stop, the status
(``>= 0``: index of the event that fired, :data:`T_BOUND`, :data:`STEP_LIMIT`, :data:`FAILED`),
the number of right-hand-side evaluations and of accepted steps, and the reason of every stop that
is not an event. Event times are located to round-off on the backend's dense output (here:
``OdeSolver.dense_output()``).

Registry
--------
:data:`BACKENDS` maps a method name to a backend: scipy's ``RK45``, ``DOP853``, ``Radau``, ``BDF`` and
``LSODA`` (each driven step by step through its :class:`scipy.integrate.OdeSolver`, so that the step
limit is enforced and ``nfev`` counted by scipy), and :func:`register_backend` adds one (the slot the
fast batch integrator fills, e.g. ``register_backend("batch", BatchBackend())``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .events import SLOPE_STEP, armed_side, first_event, resolution, slopes, to_search

__all__ = [
    "T_BOUND",
    "STEP_LIMIT",
    "FAILED",
    "StageSolution",
    "Backend",
    "ScipyBackend",
    "BACKENDS",
    "register_backend",
    "get_backend",
    "method_names",
    "take",
    "take_columns",
    "non_finite_message",
    "GuardedRhs",
    "SolveStopped",
]

#: Status: ``t_bound`` reached without an event.
T_BOUND = -1
#: Status: the step limit was reached.
STEP_LIMIT = -2
#: Status: the solver failed (step size underflow, non-finite state...).
FAILED = -3


@dataclass
class StageSolution:
    """What a backend returns for a batch of ``N`` impacts (see the module docstring).

    Attributes
    ----------
    t
        Time at the stop, shape ``(N,)``.
    y
        State at the stop, shape ``(n_state, N)``.
    status
        Per impact: index of the terminal event that fired (``>= 0``), or :data:`T_BOUND`,
        :data:`STEP_LIMIT`, :data:`FAILED`; shape ``(N,)``, int.
    nfev, nsteps
        Right-hand-side evaluations and accepted steps per impact, shape ``(N,)``.
    history
        ``None``, or per impact a pair ``(t, y)`` of the accepted steps, ``y`` of shape ``(n_state, k)``.
    message
        Per impact, the solver's message where it failed, else ``""``.
    """

    t: np.ndarray
    y: np.ndarray
    status: np.ndarray
    nfev: np.ndarray
    nsteps: np.ndarray
    history: list[tuple[np.ndarray, np.ndarray]] | None = None
    message: list[str] = field(default_factory=list)


class Backend(Protocol):
    """The backend protocol (see the module docstring for the full contract)."""

    name: str

    def solve(
        self,
        fun: Callable[[float, np.ndarray, Mapping[str, Any]], np.ndarray],
        t0: float,
        y0: np.ndarray,
        params: Mapping[str, Any],
        events: Sequence[Callable[..., np.ndarray]],
        *,
        t_bound: float,
        rtol: float,
        atol: float | np.ndarray,
        max_steps: int,
        history: bool = False,
    ) -> StageSolution: ...


def take(params: Mapping[str, Any], j: int | np.ndarray, n: int) -> dict[str, Any]:
    """The parameters of impact(s) ``j`` of a batch of ``n``: array values broadcast to ``(n,)`` and
    indexed; static values (strings, tuples, ints that are not arrays) passed through."""
    out: dict[str, Any] = {}
    for k, val in params.items():
        if isinstance(val, np.ndarray) or isinstance(val, float):
            arr = np.broadcast_to(np.asarray(val, dtype=float), (n,))
            sel = arr[j]
            out[k] = float(sel) if np.ndim(sel) == 0 else np.array(sel)
        else:
            out[k] = val
    return out


def take_columns(params: Mapping[str, Any], sel, n: int) -> dict[str, Any]:
    """Columns ``sel`` of a batch of ``n``: ``(n,)`` arrays indexed, scalars (and 0-d arrays) kept as
    scalars so that a parameter shared by the whole batch is computed once (unlike :func:`take`,
    which broadcasts every value)."""
    out = {}
    for k, v in params.items():
        if isinstance(v, np.ndarray) and v.ndim == 1 and v.shape[0] == n:
            out[k] = v[sel]
        elif isinstance(v, np.ndarray) and v.ndim == 0:
            out[k] = float(v)
        else:
            out[k] = v
    return out


class SolveStopped(Exception):
    """Raised inside the right-hand side to end a scipy solve: a non-finite value, or a bound of the
    solve passed (evaluations, wall clock)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status, self.message = status, message


class GuardedRhs:
    """The right-hand side of one impact, guarded: a non-finite value or a passed bound raises
    :class:`SolveStopped`, so that no scipy solver loops on a NaN step size or runs past its bounds."""

    def __init__(self, fun, p, max_nfev: int | None, deadline: float | None) -> None:
        self.fun, self.p, self.max_nfev, self.deadline = fun, p, max_nfev, deadline
        self.calls = 0

    def __call__(self, t, y):
        self.calls += 1
        if self.max_nfev is not None and self.calls > self.max_nfev:
            raise SolveStopped(STEP_LIMIT, f"evaluation limit ({self.max_nfev} right-hand-side evaluations)")
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise SolveStopped(STEP_LIMIT, "wall-clock limit")
        dy = self.fun(t, y, self.p)
        if not np.all(np.isfinite(dy)):
            raise SolveStopped(FAILED, non_finite_message(t, y))
        return dy


def non_finite_message(t, y) -> str:
    """The reason of a failed solve whose right-hand side is not finite at ``(t, y)``."""
    y = np.asarray(y, dtype=float).reshape(np.shape(y)[0], -1)[:, 0]
    t = float(np.asarray(t, dtype=float).reshape(-1)[0])
    return f"non-finite right-hand side at t = {t:.6g} s (h = {y[0]:.6g} m, v = {y[1]:.6g} m/s)"


def _dense_values(events, sol, t_old, h, p):
    """The callback of :func:`impact.events.first_event` on a scipy step's dense output ``sol``."""

    def value(x, pos, k=None):
        t = t_old + np.asarray(x, dtype=float) * h
        y = sol(t)
        evs = events if k is None else (events[k],)
        vals = np.array([np.broadcast_to(ev(t, y, p), t.shape) for ev in evs], dtype=float)
        return vals if k is None else vals[0]

    return value


class ScipyBackend:
    """A scipy :class:`~scipy.integrate.OdeSolver` driven step by step, one impact at a time.

    Parameters
    ----------
    name
        ``"RK45"``, ``"DOP853"``, ``"Radau"``, ``"BDF"`` or ``"LSODA"``.
    """

    def __init__(self, name: str) -> None:
        self.name = name

    @property
    def solver_class(self) -> type:
        """The scipy solver class, imported on first use (a sweep never needs scipy.integrate)."""
        from scipy import integrate

        return getattr(integrate, self.name)

    def solve(self, fun, t0, y0, params, events, *, t_bound, rtol, atol, max_steps, history=False,
              max_nfev=None, deadline=None):  # fmt: skip
        """Integrate every column of ``y0`` (see the module docstring)."""
        y0 = np.asarray(y0, dtype=float)
        n_state, n = y0.shape
        atol = np.asarray(atol, dtype=float)
        t0s = np.broadcast_to(np.asarray(t0, dtype=float), (n,))
        steps = np.broadcast_to(np.asarray(max_steps), (n,))
        nfevs = np.broadcast_to(np.asarray(np.inf if max_nfev is None else max_nfev, dtype=float), (n,))
        t_out = np.empty(n)
        y_out = np.empty_like(y0)
        status = np.empty(n, dtype=int)
        nfev = np.zeros(n, dtype=int)
        nsteps = np.zeros(n, dtype=int)
        hist = [] if history else None
        messages = []
        for j in range(n):
            pj = take(params, j, n)
            aj = atol if atol.ndim < 2 else atol[:, j]
            limits = (int(steps[j]), None if not np.isfinite(nfevs[j]) else int(nfevs[j]), deadline)
            res = self._solve_one(fun, float(t0s[j]), y0[:, j], pj, events, t_bound, rtol, aj, limits,
                                  history)
            t_out[j], y_out[:, j], status[j], nfev[j], nsteps[j], h, msg = res
            messages.append(msg)
            if history:
                hist.append(h)
        return StageSolution(t_out, y_out, status, nfev, nsteps, hist, messages)

    def _solve_one(self, fun, t0, y0, p, events, t_bound, rtol, atol, limits, history):
        max_steps, max_nfev, deadline = limits
        f = GuardedRhs(fun, p, max_nfev, deadline)
        kwargs = {"rtol": rtol, "atol": atol}
        if self.name in ("Radau", "BDF"):
            kwargs["vectorized"] = True
        ts, ys = ([t0], [y0.copy()]) if history else (None, None)
        try:
            solver = self.solver_class(f, t0, y0, t_bound, **kwargs)
        except SolveStopped as stop:
            return t0, y0.copy(), stop.status, f.calls, 0, _h(ts, ys), stop.message
        direction = np.array([getattr(ev, "direction", 0) for ev in events])
        g_old = _values(events, t0, y0, p)
        armed = armed_side(g_old, direction)
        try:  # the events' slopes at the start, along the first derivative (only their sign is used)
            tau = SLOPE_STEP * (getattr(solver, "h_abs", None) or 1e-6 * abs(t_bound - t0))
            d_old = slopes(_values(events, t0 + tau, y0 + tau * f(t0, y0), p), g_old)
        except SolveStopped as stop:
            return t0, y0.copy(), stop.status, f.calls, 0, _h(ts, ys), stop.message
        t_old, y_old = t0, y0.copy()
        for step in range(1, max_steps + 1):
            try:
                message = solver.step()
            except SolveStopped as stop:
                return t_old, y_old, stop.status, solver.nfev, step - 1, _h(ts, ys), stop.message
            if solver.status == "failed" or not np.all(np.isfinite(solver.y)):
                return t_old, y_old, FAILED, solver.nfev, step, _h(ts, ys), str(message)
            t_new, y_new, h = solver.t, solver.y, solver.t - t_old
            g_new = _values(events, t_new, y_new, p)
            sol = None if hasattr(solver, "f") else solver.dense_output()
            y_back = y_new - SLOPE_STEP * h * solver.f if sol is None else sol(t_new - SLOPE_STEP * h)
            d_new = slopes(g_new, _values(events, t_new - SLOPE_STEP * h, y_back, p))
            if to_search(g_old, g_new, direction, armed, d_old, d_new).any():
                sol = solver.dense_output() if sol is None else sol
                col = (g_old[:, None], g_new[:, None], direction, armed[:, None],
                       resolution(np.array([t_old]), np.array([h])), d_old[:, None],
                       d_new[:, None])  # fmt: skip
                x, k = first_event(_dense_values(events, sol, t_old, h, p), *col)
                if k[0] >= 0:
                    t_ev = t_old + float(x[0]) * h
                    y_ev = sol(t_ev)
                    if history:
                        ts.append(t_ev)
                        ys.append(y_ev)
                    return t_ev, y_ev, int(k[0]), solver.nfev, step, _h(ts, ys), ""
            if history:
                ts.append(t_new)
                ys.append(y_new.copy())
            if solver.status == "finished":
                return t_new, y_new.copy(), T_BOUND, solver.nfev, step, _h(ts, ys), ""
            t_old, y_old, g_old, d_old = t_new, y_new.copy(), g_new, d_new
            armed |= armed_side(g_new, direction)
        return t_old, y_old, STEP_LIMIT, solver.nfev, max_steps, _h(ts, ys), "step limit"


def _values(events, t, y, p) -> np.ndarray:
    """Every event's value at one point ``(t, y)``, shape ``(n_events,)``."""
    return np.array([float(np.asarray(ev(t, y, p)).reshape(-1)[0]) for ev in events])


def _h(ts, ys):
    if ts is None:
        return None
    return np.asarray(ts), np.stack(ys, axis=1)


#: Method name -> backend. :func:`register_backend` adds the fast batch integrator here.
BACKENDS: dict[str, Backend] = {
    name: ScipyBackend(name) for name in ("RK45", "DOP853", "Radau", "BDF", "LSODA")
}


#: Backends living in other modules, imported (and so registered) on first use by name.
_PLUGINS: dict[str, str] = {"batch": "impact.batch"}


def register_backend(name: str, backend: Backend) -> None:
    """Add (or replace) a backend under ``name``; it must honour the module's contract."""
    BACKENDS[name] = backend


def method_names() -> tuple[str, ...]:
    """Every method name :func:`get_backend` knows: the registered backends and the plug-ins not yet
    imported (the choices of the CLI's ``--method``)."""
    return tuple(dict.fromkeys([*BACKENDS, *_PLUGINS]))


def get_backend(method: str | Backend) -> Backend:
    """The backend called ``method`` (or ``method`` itself when it is already a backend)."""
    if not isinstance(method, str):
        return method
    if method not in BACKENDS and method in _PLUGINS:
        import importlib

        importlib.import_module(_PLUGINS[method])  # registers itself
    try:
        return BACKENDS[method]
    except KeyError:
        from afmpipe.core.errors import AfmpipeError

        raise AfmpipeError(
            f"unknown method {method!r}", hint=f"use one of {', '.join(method_names())}"
        ) from None
