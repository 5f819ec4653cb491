"""The stage chain of an impact: stage I, the dry bounce (stage II), stage III, and the outcome.

Stage I runs from first touch of the film (``h = delta``) to the wall, through its regime switches
(:mod:`impact.model`); a stall there ends the impact. Stage II is the dry bounce ``v2 = -e_dry v1``
(``v2 <= 0`` is a capture). Stage III runs out through the film on a liquid bridge until it ruptures
(a rebound) or holds the sphere (a capture). ``delta = 0`` is a dry wall: no stage I or III.

One driver runs that chain, :func:`simulate_batch`: stage I for every wet impact, regime switches
restarted only for the impacts that hit one, the dry bounce, stage III, with any backend (the compiled
integrator ``"batch"``, or scipy's methods per impact: the reference path). It returns a
:class:`BatchResult` of arrays whose outcomes are codes into :data:`OUTCOMES`. :func:`simulate` is a
batch of one, returned as its row (:meth:`BatchResult.row`, an :class:`ImpactResult`); the energies
are functions of either (:func:`de_wet`, :func:`de_wet_paper`, :func:`de_dissipated`, :func:`e_wet`).

Both speak one outcome vocabulary, :data:`OUTCOMES`: ``"rebound"``, ``"captured"``, ``"stalled"``
(the physical outcomes), ``"step_limit"`` (a bound of the solve: accepted steps, right-hand-side
evaluations, regime switches or the wall clock), ``"t_bound"`` (a stage still running at its time
bound) and ``"failed"`` (parameters out of their physical range, :func:`impact.ranges.check_impacts`;
a non-finite right-hand side; a step size underflow). Every impact that is not physical carries its
reason (``message``), and a batch goes on with the others. The bounds are
:data:`impact.model.MAX_STEPS`, :data:`~impact.model.MAX_NFEV`, :data:`~impact.model.MAX_SWITCHES`,
:data:`~impact.model.STAGE_TIME_LIMIT` and :data:`~impact.model.TIME_LIMIT`.

References
----------
See ``docs/references.md``: [paper] section 3 (the three stages) and section 4 (the energies).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import forces as fl
from .forces import FORCES, TINY, WORK_TERMS
from .model import (
    BUOYANCY,
    IMPACT_KEYS,
    MAX_NFEV,
    MAX_STEPS,
    MAX_SWITCHES,
    STAGE_EVENTS,
    STAGE_TIME_LIMIT,
    TIME_LIMIT,
    choose_regime,
    initial_state,
    next_regime,
    rhs,
    stage_params,
    state_scales,
)
from .ranges import check_impacts
from .solvers import FAILED, STEP_LIMIT, T_BOUND, get_backend, take_columns

__all__ = [
    "OUTCOMES", "PHYSICAL", "ImpactResult", "simulate", "BatchResult", "simulate_batch", "with_defaults",
]  # fmt: skip

#: Outcome names; :class:`BatchResult` (and a sweep's ``outcome`` variable) store indices into it.
OUTCOMES: tuple[str, ...] = ("rebound", "captured", "stalled", "step_limit", "t_bound", "failed")
#: The outcomes the physics decides (the others are bounds of the solve or failures).
PHYSICAL: tuple[str, ...] = OUTCOMES[:3]
_OUT = {name: k for k, name in enumerate(OUTCOMES)}
#: A backend's status that is not an event -> the outcome it gives.
_STATUS_OUTCOME = {STEP_LIMIT: "step_limit", T_BOUND: "t_bound", FAILED: "failed"}
#: Options of the impact parameters and the paper's value of each, for callers that leave them out.
_OPTION_DEFAULTS = {"buoyancy": BUOYANCY["paper"], "ca_max": math.inf}


def with_defaults(impact: Mapping[str, Any]) -> dict[str, Any]:
    """The impact parameters with the model options the caller left out set to the paper's."""
    return {**_OPTION_DEFAULTS, **impact}


def de_wet(res) -> Any:
    """Wet loss = total loss minus dry loss = ``m/2 (v0^2 - v3^2 - v1^2 + v2^2)`` (the corrected formula,
    ``docs/impact_model.md``) of a result (one impact or a batch: any object with ``mass, v0..v3``)."""
    return 0.5 * res.mass * ((res.v0**2 - res.v1**2) + (res.v2**2 - res.v3**2))


def de_wet_paper(res) -> Any:
    """The paper's printed formula ``m/2 (v0^2 - v3^2 - v2^2 + v1^2)`` (a misprint, kept by name)."""
    return 0.5 * res.mass * ((res.v0**2 - res.v3**2) - (res.v2**2 - res.v1**2))


def de_dissipated(res) -> Any:
    """Energy taken by the non-conservative terms (all but gravity and buoyancy), ``-sum W``."""
    w = res.works
    return -sum(w[k] for k in WORK_TERMS if not (k in FORCES and FORCES[k].conservative))


def e_wet(res) -> Any:
    """Wet coefficient of restitution ``|v3| / |v0|``."""
    return np.abs(res.v3) / np.maximum(np.abs(res.v0), TINY)


@dataclass
class ImpactResult:
    """One impact, all stages (velocities signed, up positive; energies in J).

    ``works`` holds the work of each term summed over stages I and III, ``works_stage1`` and
    ``works_stage3`` per stage. ``closure`` is ``sum over stages |m/2 (v_end^2 - v_start^2) - sum W|``.
    ``regimes`` lists every regime entered: ``(stage, t, h, code)``. ``h3`` is the gap at the end of
    stage III (where the bridge ruptured, or the apex of a capture), ``ca3`` the capillary number
    ``mu v2 / gamma`` the bridge starts with (the largest of stage III), both NaN without a stage III.
    ``message`` is the reason of an outcome that is not physical. ``params`` are the impact parameters
    it ran with (the model options among them).

    References
    ----------
    See ``docs/references.md``: [paper] section 4 (``de_wet``, with its printed misprint kept as
    ``de_wet_paper``).
    """

    v0: float
    v1: float
    v2: float
    v3: float
    outcome: str
    mass: float
    works_stage1: dict[str, float]
    works_stage3: dict[str, float]
    closure: float
    nfev: int
    nsteps: int
    switches: int
    duration_stage1: float
    duration_stage3: float
    message: str = ""
    regimes: list[tuple[int, float, float, float]] = field(default_factory=list)
    history: dict[int, tuple[np.ndarray, np.ndarray]] | None = field(default=None, repr=False)
    h3: float = math.nan
    ca3: float = math.nan
    params: dict[str, float] = field(default_factory=dict, repr=False)

    @property
    def e0(self) -> float:
        """Initial kinetic energy ``m v0^2 / 2``."""
        return 0.5 * self.mass * self.v0**2

    @property
    def works(self) -> dict[str, float]:
        """Work of each term over the whole impact."""
        return {k: self.works_stage1.get(k, 0.0) + self.works_stage3.get(k, 0.0) for k in WORK_TERMS}

    de_wet = property(lambda self: float(de_wet(self)), doc=de_wet.__doc__)
    de_wet_paper = property(lambda self: float(de_wet_paper(self)), doc=de_wet_paper.__doc__)
    de_dissipated = property(lambda self: float(de_dissipated(self)), doc=de_dissipated.__doc__)
    e_wet = property(lambda self: float(e_wet(self)), doc=e_wet.__doc__)


def _limits(max_steps, max_nfev, max_switches, t_bound, time_limit) -> dict[str, Any]:
    """The bounds of one call of a driver; the wall clock as a deadline from now."""
    return {"max_steps": int(max_steps), "max_nfev": int(max_nfev), "max_switches": int(max_switches),
            "t_bound": float(t_bound), "deadline": time.monotonic() + float(time_limit)}  # fmt: skip


def _default_message(status: int, stage: int, t: float) -> str:
    """The reason of a stop that is not an event, where the backend gave none."""
    if status == T_BOUND:
        return f"stage {stage} still running at t = {t:g} s"
    return "step limit" if status == STEP_LIMIT else "solver failed"


def simulate(
    impact: Mapping[str, Any],
    *,
    method: str = "RK45",
    rtol: float = 1e-8,
    atol: float | None = None,
    max_steps: int = MAX_STEPS,
    max_nfev: int = MAX_NFEV,
    max_switches: int = MAX_SWITCHES,
    terms: Iterable[str] | None = None,
    t_bound: float = STAGE_TIME_LIMIT,
    time_limit: float = TIME_LIMIT,
    history: bool = False,
) -> ImpactResult:
    """Chain stages I, II, III for one impact (scalar impact parameters, :data:`IMPACT_KEYS`).

    Parameters
    ----------
    impact
        Impact parameters (:meth:`impact.scene.Scene.params`; the model options, if left out, are
        the paper's).
    method
        A backend name of :data:`impact.solvers.BACKENDS` (or a backend object).
    rtol, atol
        Tolerances; ``atol`` defaults to ``1e-3 * rtol`` times :func:`impact.model.state_scales`.
    max_steps, max_nfev
        Bounds on accepted steps and on right-hand-side evaluations (hence attempted steps) over the
        whole impact (all stages and restarts).
    max_switches
        Bound on regime switches per stage.
    terms
        Active force terms (default: all of :data:`impact.forces.WORK_TERMS`).
    t_bound
        Stage-local time limit [s].
    time_limit
        Wall-clock limit of the call [s].
    history
        Keep every accepted step, per stage (``{1: (t, y), 3: (t, y)}``).

    Notes
    -----
    ``delta = 0`` is a dry wall: no stage I or III, ``v3 = v2 = -e_dry v0``. A stall in stage I ends
    the impact with ``v1 = v2 = v3 = 0``; a capture in stage III with ``v3 = 0``. Parameters out of
    their range end it as ``"failed"`` with the reason, before any integration.

    References
    ----------
    See ``docs/references.md``: [paper] sections 3-4.
    """
    one = {k: np.asarray(v, dtype=float).reshape(1) for k, v in with_defaults(impact).items()
           if k in IMPACT_KEYS}  # fmt: skip
    missing = [k for k in IMPACT_KEYS if k not in one]
    if missing:
        raise KeyError(f"impact parameters missing: {', '.join(missing)}")
    res = simulate_batch(one, method=method, rtol=rtol, atol=atol, max_steps=max_steps, max_nfev=max_nfev,
                         max_switches=max_switches, terms=terms, t_bound=t_bound, time_limit=time_limit,
                         history=history, detail=True)  # fmt: skip
    return res.row(0)


@dataclass
class BatchResult:
    """Many impacts, all stages (arrays of shape ``(N,)``; same meanings as :class:`ImpactResult`,
    whose formulas for the derived energies it reuses). ``message`` (``str`` per impact) is the reason
    of every outcome that is not physical, ``""`` for the others."""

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
    h3: np.ndarray
    ca3: np.ndarray
    message: np.ndarray
    method: str = "batch"
    rtol: float = float("nan")
    params: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    extra: dict[str, Any] = field(default_factory=dict)

    #: The per-impact arrays (every field but the dicts and the settings), in order.
    ARRAYS = ("v0", "v1", "v2", "v3", "outcome_code", "mass", "closure", "nfev", "nsteps", "switches",
              "duration_stage1", "duration_stage3", "h3", "ca3", "message")  # fmt: skip

    def __len__(self) -> int:
        return int(np.size(self.v0))

    @property
    def outcome(self) -> np.ndarray:
        """Outcome names (``numpy`` array of str)."""
        return np.asarray(OUTCOMES, dtype=object)[self.outcome_code]

    e0 = property(lambda self: 0.5 * self.mass * self.v0**2, doc="Initial kinetic energy [J].")
    works = ImpactResult.works
    de_wet = property(de_wet, doc=de_wet.__doc__)
    de_wet_paper = property(de_wet_paper, doc=de_wet_paper.__doc__)
    de_dissipated = property(de_dissipated, doc=de_dissipated.__doc__)
    e_wet = property(e_wet, doc=e_wet.__doc__)

    def row(self, j: int = 0) -> ImpactResult:
        """Impact ``j`` as an :class:`ImpactResult` (what :func:`simulate`, a batch of one, returns)."""
        f = lambda name: float(getattr(self, name)[j])  # noqa: E731
        ex = self.extra
        return ImpactResult(
            f("v0"), f("v1"), f("v2"), f("v3"), OUTCOMES[int(self.outcome_code[j])], f("mass"),
            {k: float(v[j]) for k, v in self.works_stage1.items()},
            {k: float(v[j]) for k, v in self.works_stage3.items()}, f("closure"), int(self.nfev[j]),
            int(self.nsteps[j]), int(self.switches[j]), f("duration_stage1"), f("duration_stage3"),
            str(self.message[j]), list(ex["regimes"][j]) if "regimes" in ex else [],
            ex["history"][j] if "history" in ex else None, f("h3"), f("ca3"),
            {k: float(np.broadcast_to(v, (len(self),))[j]) for k, v in self.params.items()},
        )  # fmt: skip

    @classmethod
    def concatenate(cls, parts: list[BatchResult]) -> BatchResult:
        """The parts (blocks of one sweep, say) end to end."""
        arrays = {f: np.concatenate([getattr(p, f) for p in parts]) for f in cls.ARRAYS}
        works = {f: {k: np.concatenate([getattr(p, f)[k] for p in parts]) for k in WORK_TERMS}
                 for f in ("works_stage1", "works_stage3")}  # fmt: skip
        params = {k: np.concatenate([np.broadcast_to(p.params[k], (len(p),)) for p in parts])
                  for k in parts[0].params}  # fmt: skip
        return cls(**arrays, **works, method=parts[0].method, rtol=parts[0].rtol, params=params)


class _BatchRun:
    """A batch's solve with the batch integrator: parameters, settings and the per-impact outputs,
    filled in stage by stage."""

    def __init__(self, imp, n, shared, *, rtol, atol, limits, terms, method="batch", history=False,
                 detail=False) -> None:  # fmt: skip
        self.imp, self.shared, self.terms, self.lim = imp, shared, terms, limits
        self.rtol = rtol
        self.backend = get_backend(method)
        self.method = str(getattr(method, "name", method))
        self.history = bool(history)
        # per impact: the regimes entered (stage, t, h, code) and each stage's accepted steps
        self.regimes = [[] for _ in range(n)] if detail or history else None
        self.hist = [{} for _ in range(n)] if history else None
        self.v0 = -np.abs(imp["v0"])
        self.m = fl.particle_mass(imp["r"], imp["rho_s"])
        with np.errstate(invalid="ignore", over="ignore"):
            self.atol = (1e-3 * rtol if atol is None else atol) * state_scales(imp)
        self.nfev = np.zeros(n, dtype=np.int64)
        self.nsteps = np.zeros(n, dtype=np.int64)
        self.switches = np.zeros(n, dtype=np.int64)
        self.w1 = {k: np.zeros(n) for k in WORK_TERMS}
        self.w3 = {k: np.zeros(n) for k in WORK_TERMS}
        self.v1, self.v2, self.v3 = self.v0.copy(), np.full(n, np.nan), np.full(n, np.nan)
        self.h3, self.ca3 = np.full(n, np.nan), np.full(n, np.nan)
        self.outcome = np.full(n, _OUT["failed"], dtype=np.int8)
        self.message = np.full(n, "", dtype=object)
        self.closure = np.zeros(n)
        self.d1, self.d3 = np.zeros(n), np.zeros(n)

    def invalid(self, reasons: np.ndarray) -> np.ndarray:
        """Impacts whose parameters are out of range fail with the reason; returns the valid ones."""
        bad = reasons != ""
        self.message[bad] = ["invalid scene: " + r for r in reasons[bad]]
        self.v1[bad] = self.closure[bad] = np.nan
        return ~bad

    def dry_wall(self, dry) -> None:
        """``delta = 0``: the dry bounce only."""
        v0, v2 = self.v0, self.v2
        v2[dry] = -self.imp["e_dry"][dry] * v0[dry]
        self.v3[dry] = v2[dry]
        self.outcome[dry] = np.where(v2[dry] > 0, _OUT["rebound"], _OUT["captured"])

    def run_stage(self, stage: int, cols: np.ndarray, y0: np.ndarray):
        """Stage ``stage`` for impacts ``cols`` through their regime switches; returns ``(y_end, status,
        t_end)`` (status: index of the event of :data:`impact.model.STAGE_EVENTS` or a backend code);
        the reasons of the stops that are not events go to ``message``."""
        sub = {k: (float(v[0]) if k in self.shared else v[cols]) for k, v in self.imp.items()}
        p = stage_params(sub, stage, self.terms)
        k = cols.size
        p["regime"] = np.broadcast_to(choose_regime(y0, p), (k,)).astype(float).copy()
        self._note_regimes(stage, cols, np.zeros(k), y0, p["regime"])
        events = STAGE_EVENTS[stage]
        exit_k = [e.__name__ for e in events].index("ev_regime_exit")
        lim = self.lim
        t, y = np.zeros(k), y0.copy()
        stat = np.full(k, STEP_LIMIT)
        pend = np.arange(k)
        for _ in range(lim["max_switches"] + 1):
            budget = lim["max_steps"] - self.nsteps[cols[pend]]
            out = budget <= 0
            stat[pend[out]] = STEP_LIMIT
            self.message[cols[pend[out]]] = "step limit"
            pend = pend[~out]
            if not pend.size:
                break
            sol = self.backend.solve(
                rhs, t[pend], y[:, pend], take_columns(p, pend, k), events, t_bound=lim["t_bound"],
                rtol=self.rtol, atol=self.atol[:, cols[pend]], max_steps=budget[~out],
                max_nfev=np.maximum(lim["max_nfev"] - self.nfev[cols[pend]], 1), deadline=lim["deadline"],
                history=self.history,
            )  # fmt: skip
            self._note_history(stage, cols[pend], sol.history)
            self.nfev[cols[pend]] += sol.nfev
            self.nsteps[cols[pend]] += sol.nsteps
            t[pend], y[:, pend], stat[pend] = sol.t, sol.y, sol.status
            for i in np.nonzero(sol.status < 0)[0]:
                st = int(sol.status[i])
                self.message[cols[pend[i]]] = sol.message[i] or _default_message(st, stage, float(sol.t[i]))
            sw = sol.status == exit_k
            if not sw.any():
                pend = pend[:0]
                break
            pend = pend[sw]
            self.switches[cols[pend]] += 1
            p["regime"][pend] = next_regime(y[:, pend], take_columns(p, pend, k))
            self._note_regimes(stage, cols[pend], t[pend], y[:, pend], p["regime"][pend], sub=False)
        stat[pend] = STEP_LIMIT  # still switching after max_switches
        self.message[cols[pend]] = f"more than {lim['max_switches']} regime switches"
        return y, stat, t

    def _note_regimes(self, stage, cols, t, y, codes, sub=True) -> None:
        """Record the regimes entered by impacts ``cols`` (with ``detail``)."""
        if self.regimes is None:
            return
        for i, c in enumerate(cols if not sub else cols):
            self.regimes[c].append((stage, float(t[i]), float(y[0, i]), float(codes[i])))

    def _note_history(self, stage, cols, hist) -> None:
        """Append a solve's accepted steps to each impact's history of ``stage``."""
        if self.hist is None or hist is None:
            return
        for c, (ts, ys) in zip(cols, hist, strict=True):
            old = self.hist[c].get(stage)
            self.hist[c][stage] = (ts, ys) if old is None else (np.concatenate([old[0], ts]),
                                                               np.concatenate([old[1], ys], axis=1))

    def _works_into(self, dst, cols, y) -> None:
        for j, name in enumerate(WORK_TERMS):
            dst[name][cols] = y[2 + j]

    def _not_events(self, cols, status) -> None:
        """The outcomes of the impacts ``cols`` whose stage stopped without an event (``status < 0``)."""
        for st, name in _STATUS_OUTCOME.items():
            self.outcome[cols[status == st]] = _OUT[name]

    def stage1(self, wet: np.ndarray) -> np.ndarray:
        """Stage I and the dry bounce for impacts ``wet``; returns those that go on to stage III."""
        v0, v1, v2, v3, outcome = self.v0, self.v1, self.v2, self.v3, self.outcome
        y1, s1, t1 = self.run_stage(1, wet, initial_state(self.imp["delta"][wet], v0[wet]))
        self._works_into(self.w1, wet, y1)
        v1[wet] = y1[1]
        self.d1[wet] = t1
        self.closure[wet] = np.abs(0.5 * self.m[wet] * (y1[1] ** 2 - v0[wet] ** 2) - y1[2:].sum(axis=0))
        names1 = [e.__name__ for e in STAGE_EVENTS[1]]
        stalled = s1 == names1.index("ev_stall")
        wall = s1 == names1.index("ev_wall")
        cs = wet[stalled]
        v1[cs] = v2[cs] = v3[cs] = 0.0
        outcome[cs] = _OUT["stalled"]
        self._not_events(wet[~stalled & ~wall], s1[~stalled & ~wall])
        cw = wet[wall]
        v2[cw] = -self.imp["e_dry"][cw] * v1[cw]
        capt = cw[v2[cw] <= 0.0]
        v3[capt] = 0.0
        outcome[capt] = _OUT["captured"]
        return cw[v2[cw] > 0.0]

    def stage3(self, c3: np.ndarray) -> None:
        """Stage III for impacts ``c3`` (after a bounce with ``v2 > 0``)."""
        y3, s3, t3 = self.run_stage(3, c3, initial_state(np.zeros(c3.size), self.v2[c3]))
        self._works_into(self.w3, c3, y3)
        self.v3[c3], self.h3[c3] = y3[1], y3[0]
        self.ca3[c3] = fl.capillary_number(self.v2[c3], self.imp["mu"][c3], self.imp["gamma"][c3])
        self.d3[c3] = t3
        self.closure[c3] += np.abs(0.5 * self.m[c3] * (y3[1] ** 2 - self.v2[c3] ** 2) - y3[2:].sum(axis=0))
        names3 = [e.__name__ for e in STAGE_EVENTS[3]]
        rup = s3 == names3.index("ev_rupture")
        cap = s3 == names3.index("ev_captured")
        self.outcome[c3[rup]] = _OUT["rebound"]
        self.outcome[c3[cap]] = _OUT["captured"]
        self.v3[c3[cap]] = 0.0
        self._not_events(c3[~rup & ~cap], s3[~rup & ~cap])

    def result(self) -> BatchResult:
        return BatchResult(
            self.v0, self.v1, self.v2, self.v3, self.outcome, self.m, self.w1, self.w3, self.closure,
            self.nfev, self.nsteps, self.switches, self.d1, self.d3, self.h3, self.ca3, self.message,
            method=self.method, rtol=self.rtol, params=self.imp,
            extra={**({"regimes": self.regimes} if self.regimes is not None else {}),
                   **({"history": self.hist} if self.hist is not None else {})},
        )  # fmt: skip


def _impact_arrays(impact: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], int]:
    impact = with_defaults(impact)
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
    max_nfev: int = MAX_NFEV,
    max_switches: int = MAX_SWITCHES,
    terms: Iterable[str] | None = None,
    t_bound: float = STAGE_TIME_LIMIT,
    time_limit: float = TIME_LIMIT,
    history: bool = False,
    detail: bool = False,
) -> BatchResult:
    """Chain stages I, II, III for a batch of impacts (impact parameters of :data:`impact.model.IMPACT_KEYS`,
    each a float or an array; they broadcast to ``N`` impacts).

    The one stage chain: every method runs it (``"batch"``, the compiled integrator of
    :class:`impact.batch.BatchBackend`, all impacts at once; a scipy method, :mod:`impact.solvers`,
    impact by impact, the reference path), and :func:`simulate` is a batch of one. Arguments as
    :func:`simulate`; ``time_limit`` bounds the whole call; ``history`` keeps every accepted step per
    impact and stage, ``detail`` the regimes entered (both in ``extra``). An impact whose parameters
    are out of range fails with the reason; the others are solved.
    """
    imp, n = _impact_arrays(impact)
    settings = {"rtol": rtol, "atol": atol, "terms": terms, "method": method, "history": history,
                "detail": detail}  # fmt: skip
    bounds = (max_steps, max_nfev, max_switches, t_bound, time_limit)
    # parameters shared by the whole batch stay scalars in the stage parameters (computed once)
    shared = {k for k in IMPACT_KEYS if np.ndim(impact.get(k, 0.0)) == 0 or np.all(imp[k] == imp[k][0])}
    run = _BatchRun(imp, n, shared, limits=_limits(*bounds), **settings)
    valid = run.invalid(check_impacts(imp))
    if not valid.all():
        shared = set()  # an invalid impact's values must not stand for the batch's
        run.shared = shared
    dry = valid & (imp["delta"] <= 0.0)
    run.dry_wall(dry)
    wet = np.nonzero(valid & ~dry)[0]
    if wet.size:
        c3 = run.stage1(wet)
        if c3.size:
            run.stage3(c3)
    return run.result()
