"""The fit of the humidity law to per-curve pull-off forces: a short orchestrator over named steps.

:func:`fit_rh_law` reads the curves (:func:`_curve_arrays`), sets the physical conditions
(:func:`_conditions`), selects the curves (:func:`_select_curves`), weights them (:func:`_weights`),
fits each model (:func:`_fit_models`, :func:`_fit_one`), chooses one (:func:`_choose`), bootstraps
its critical RH (:func:`afmpipe.humidity.bootstrap.bootstrap_law`) and assembles the
:class:`~afmpipe.humidity.result.RHLawResult`. It works on Datasets and arrays only; the store is
read and written elsewhere.

References
----------
See ``docs/references.md``: [paper] Eq. 5 and Fig. 3; [Butt & Kappl 2009].
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import xarray as xr

from ..core import materials
from ..core.capillary import DEFAULT_GEOMETRY, geometry_factor
from ..core.errors import DataError, MetadataError
from ..core.units import as_si
from ..quality import DEFAULT_EXCLUDE_FLAGS, Exclusion, QualityPolicy, verdict
from .bootstrap import bootstrap_law, rh_c_interval
from .diagnostics import correlation_matrix, liquid_at, plateau_table
from .kelvin import TINY, kelvin_critical_rh, roughness_for_critical_rh, saturation_force
from .models import MODELS, RHModel
from .profile import ScaledCurves, _profile, _rho
from .result import ModelFit, RHLawResult

__all__ = [
    "EXCLUDE_FLAGS",
    "MIN_LEVELS_TWO_REGIME",
    "MIN_LEVELS_PER_SIDE",
    "DELTA_BIC_TWO_REGIME",
    "fit_rh_law",
    "fit_kwargs_from_parameters",
    "fit_kwargs_from_session",
]

#: Curves with any of these quality bits are left out of the fit: the quality policy's default
#: (:data:`afmpipe.quality.DEFAULT_EXCLUDE_FLAGS`: every bit but ``multiple_events``).
EXCLUDE_FLAGS = DEFAULT_EXCLUDE_FLAGS
#: Fewest RH levels (plateaus) a two-regime law is fitted to, and fewest on either side of rh_c.
MIN_LEVELS_TWO_REGIME = 5
MIN_LEVELS_PER_SIDE = 2
#: A two-regime model must beat the null by this much BIC (Kass & Raftery: "positive" evidence).
DELTA_BIC_TWO_REGIME = 2.0
#: The order in which ``model="auto"`` tries the models (the order of the stored ``model_tried``).
_AUTO_ORDER = ("physical", "piecewise", "null")


def fit_rh_law(
    data: xr.Dataset | Mapping[str, Any] | None = None,
    *,
    rh=None,
    f_crit=None,
    f_crit_err=None,
    plateau=None,
    quality=None,
    temperature: float | None = None,
    roughness: float | None = None,
    diameter: float | None = None,
    liquid: str | materials.Liquid = "water",
    liquid_properties: str = "iapws",
    geometry: str = DEFAULT_GEOMETRY,
    contact_angle: float = 0.0,
    model: str = "auto",
    loss: str = "linear",
    f_scale: float = 1.5,
    f_sat: str | float = "fit",
    n_boot: int = 400,
    seed: int | None = 0,
    ci: float = 0.95,
    include_transitions: bool = False,
    exclude_flags: tuple[str, ...] = EXCLUDE_FLAGS,
    exclude: tuple[Exclusion, ...] = (),
    rh_step: float = 0.1,
) -> RHLawResult:
    """Fit the two-regime humidity law to per-curve pull-off forces.

    Every quantity (``temperature``, ``roughness``, ``diameter``, ``contact_angle``, a force
    ``f_sat``, ``rh_step``) accepts a number in SI, a string with units or a pint Quantity
    (:func:`afmpipe.core.units.as_si`: ``roughness="2.98 nm"``).

    Parameters
    ----------
    data
        The ``/quasi_static/curves`` Dataset (or a mapping of arrays) with ``f_crit`` [N],
        ``f_crit_err`` [N], ``rh`` [percent], and optionally ``plateau`` (-1 = transition),
        ``quality`` (bits of :data:`afmpipe.curves.QUALITY_FLAGS`), ``temperature`` [K]. The keyword
        arrays of the same names override or replace it.
    temperature
        T [K] for the Kelvin prediction; default the median curve temperature, else the liquid's.
    roughness
        RMS roughness R_q [m] (manifest ``sample.roughness_rms``) for the Kelvin critical RH.
    diameter
        Particle diameter [m] for pi gamma d (needed by ``f_sat="fixed"``).
    liquid
        Name or :class:`~afmpipe.core.materials.Liquid` (gamma, V_m).
    liquid_properties
        Water's gamma and V_m: ``"iapws"`` at the fit's temperature, or ``"paper"`` (the paper's
        20 degC values at any temperature); see :data:`afmpipe.core.materials.WATER_PROPERTIES`.
        Values the session set itself are kept; other liquids keep their table's. Recorded in the
        stored group (``liquid_properties``).
    geometry, contact_angle
        Saturation geometry, a name of :data:`afmpipe.core.capillary.GEOMETRIES` (``"equal-sphere"``
        pi gamma d, ``"sphere-plate"`` 2 pi gamma d cos theta; see
        :func:`~afmpipe.humidity.kelvin.saturation_force`), used when ``f_sat="fixed"`` and reported
        beside the fit.
    model
        ``"auto"`` (fit all, pick by BIC among those the data support), ``"physical"``,
        ``"piecewise"`` or ``"null"``. A two-regime model the data cannot support falls back to
        the null with the reason recorded.
    loss, f_scale
        ``"linear"`` (least squares) or a robust loss of :func:`scipy.optimize.least_squares`
        (``"soft_l1"``, ``"huber"``, ``"cauchy"``) with its scale in units of the weighting
        uncertainty.
    f_sat
        ``"fit"``, ``"fixed"`` (to the geometry's saturation force) or a value [N] to fix it to.
    n_boot, seed, ci
        Bootstrap replicates (curves resampled with replacement within each plateau; transition
        curves, when included, among themselves), their seed, and the interval's level.
    include_transitions
        Use curves taken while RH was moving (plateau -1 / ``rh_transition``).
    exclude_flags
        Quality bits that leave a curve out.
    exclude
        Curves removed by hand (:class:`afmpipe.quality.Exclusion`: file, index in file, reason);
        ``data`` must then carry ``file`` and ``index_in_file``. With ``exclude_flags`` and
        ``include_transitions`` this is the quality policy (:mod:`afmpipe.quality`), whose verdict
        is the curves' ``usable``.
    rh_step
        Breakpoint grid step [percent] of the profile search (refined parabolically).

    Returns
    -------
    RHLawResult

    Notes
    -----
    *Weights.* The per-curve ``f_crit_err`` (baseline noise) misses the curve-to-curve scatter of
    pull-off forces, which dominates real data. Each curve is weighted by
    ``sigma_i = sqrt(err_i^2 + tau_p^2)`` where ``tau_p^2 = max(0, s_p^2 - median(err^2))`` and
    ``s_p = 1.4826 MAD`` of the forces on the curve's plateau (robust to outliers); plateaus of
    fewer than 3 curves and transition curves take the tau of the nearest plateau in RH; without
    any plateau, tau comes from the MAD of successive differences of RH-sorted neighbours. Zero,
    negative or NaN errors are replaced by the median valid error (and floored at 1e-9 of the
    largest force). Parameter covariances are rescaled by the residual scatter (lmfit's
    ``scale_covar``), or for a robust loss by Huber's sandwich
    ``[sum psi^2/(n-p)] / [mean psi']^2 (J^T J)^-1``, which equals lmfit's for the linear loss.

    *Fitting.* For a fixed breakpoint every model is linear in its other parameters, so the
    breakpoint is first found on a grid (global, no local minimum trap; iteratively reweighted for a
    robust loss), then lmfit (``least_squares`` with the loss) refines all parameters together.
    The bootstrap reuses the grid profile, vectorised over replicates, with the robust weights of
    the full fit held fixed.

    *Model choice.* Two-regime models need at least 5 RH levels and 2 on each side of the fitted
    breakpoint, a breakpoint inside the data, ``f_sat > 0`` (physical) or ``slope_high > slope_low``
    (piecewise); among the supported models the lowest BIC wins, a two-regime model must beat
    the null by 2 in BIC, and the empirical piecewise law must beat the physical one by 2 to be
    chosen over it (they have as many parameters).

    References
    ----------
    [paper] Eq. 5 and Fig. 3; [Butt & Kappl 2009] (see ``docs/references.md``).
    """
    temperature, roughness, diameter, contact_angle, rh_step, f_sat = _si_arguments(
        temperature, roughness, diameter, contact_angle, rh_step, f_sat)
    curves = _curve_arrays(data, rh, f_crit, f_crit_err, plateau, quality)
    _check_choices(model, loss, geometry)
    cond = _conditions(data, liquid, liquid_properties, temperature, roughness, diameter, geometry,
                       contact_angle)
    sel = _select_curves(curves, QualityPolicy(exclude_flags, include_transitions, tuple(exclude)), data)
    sigma, weighting = _weights(curves.f[sel.idx], curves.r[sel.idx], curves.e[sel.idx], sel.groups)
    fixed_fsat, f_sat_mode = _fixed_f_sat(f_sat, cond.f_geo)
    scaled = ScaledCurves.of(curves.r[sel.idx], curves.f[sel.idx], sigma, sel.groups, sel.levels, rh_step)
    fits = _fit_models(model, scaled, fixed_fsat, loss, f_scale)
    chosen, reason = _choose(model, fits)
    if chosen == "null" and np.isfinite(cond.rh_c_kelvin) and curves.r[sel.used].max() < cond.rh_c_kelvin:
        reason += f"; no curve above the Kelvin critical RH {cond.rh_c_kelvin:.1f} %"
    spec, fit = MODELS[chosen], fits[chosen]
    boot = bootstrap_law(spec, fit, scaled, _fixed_for(chosen, fixed_fsat, scaled.ys), n_boot, seed, ci)
    return _assemble(
        curves, sel, sigma, weighting, cond, fits, chosen, reason, boot,
        loss=loss, f_scale=f_scale, ci=ci, roughness=roughness, diameter=diameter, geometry=geometry,
        f_sat_mode=f_sat_mode, n_boot=n_boot, seed=seed, include_transitions=include_transitions,
    )  # fmt: skip


# ------------------------------------------------------------------------------------- the inputs
def _si_arguments(temperature, roughness, diameter, contact_angle, rh_step, f_sat):
    """The quantity arguments of :func:`fit_rh_law` in SI (:func:`afmpipe.core.units.as_si`)."""
    if not (isinstance(f_sat, str) and f_sat in ("fit", "fixed")):
        f_sat = as_si(f_sat, "N", "f_sat")
    return (as_si(temperature, "K", "temperature"), as_si(roughness, "m", "roughness"),
            as_si(diameter, "m", "diameter"), as_si(contact_angle, "rad", "contact_angle"),
            as_si(rh_step, "percent", "rh_step"), f_sat)



@dataclass(frozen=True)
class _Curves:
    """Every input curve: F_crit [N], RH [percent], F_crit error [N], plateau id, quality bits."""

    f: np.ndarray
    r: np.ndarray
    e: np.ndarray
    pl: np.ndarray
    q: np.ndarray


def _get(data, name):
    if data is None:
        return None
    if isinstance(data, xr.Dataset):
        return data[name].values if name in data else None
    if isinstance(data, Mapping):
        v = data.get(name)
        return None if v is None else np.asarray(v)
    raise TypeError(f"data must be an xarray.Dataset or a mapping of arrays, not {type(data).__name__}")


def _curve_arrays(data, rh, f_crit, f_crit_err, plateau, quality) -> _Curves:
    """The per-curve arrays, the keyword ones overriding ``data``'s; missing optional ones filled."""
    f = _get(data, "f_crit") if f_crit is None else np.asarray(f_crit)
    r = _get(data, "rh") if rh is None else np.asarray(rh)
    if f is None or r is None:
        raise DataError("the humidity fit needs f_crit and rh per curve", key="f_crit")
    f = np.asarray(f, dtype=float).ravel()
    r = np.asarray(r, dtype=float).ravel()
    n_all = f.size
    e = _get(data, "f_crit_err") if f_crit_err is None else np.asarray(f_crit_err)
    e = np.full(n_all, np.nan) if e is None else np.asarray(e, dtype=float).ravel()
    pl = _get(data, "plateau") if plateau is None else np.asarray(plateau)
    pl = np.zeros(n_all, dtype=int) - 1 if pl is None else np.asarray(pl).astype(int).ravel()
    q = _get(data, "quality") if quality is None else np.asarray(quality)
    q = np.zeros(n_all, dtype=np.int64) if q is None else np.asarray(q).astype(np.int64).ravel()
    if not (r.size == e.size == pl.size == q.size == n_all):
        raise DataError("f_crit, f_crit_err, rh, plateau and quality differ in length")
    return _Curves(f, r, e, pl, q)


def _check_choices(model: str, loss: str, geometry: str) -> None:
    if model != "auto" and model not in MODELS:
        raise ValueError(f"unknown model {model!r}; use 'auto' or one of {', '.join(MODELS)}")
    _rho(loss, np.zeros(1))  # validates the loss
    geometry_factor(geometry)  # validates the geometry


@dataclass(frozen=True)
class _Conditions:
    """The liquid, the temperature and what follows from them and the session's geometry."""

    liquid: materials.Liquid
    liquid_properties: str
    temperature: float
    temperature_source: str
    rh_c_kelvin: float
    f_pgd: float
    f_geo: float

    def roughness_for(self, rh_c: float) -> float:
        """The roughness whose Kelvin critical RH is ``rh_c`` [m] (NaN without one or without V_m)."""
        liq = self.liquid
        if not np.isfinite(rh_c) or liq.molar_volume is None:
            return np.nan
        return float(roughness_for_critical_rh(rh_c, liq.surface_tension, liq.molar_volume, self.temperature))


def _conditions(data, liquid, properties, temperature, roughness, diameter, geometry,
                contact_angle) -> _Conditions:
    """The temperature (given, else the curves' median, else the liquid's), the liquid at it
    (:func:`~afmpipe.humidity.diagnostics.liquid_at`) and the Kelvin critical RH and saturation
    forces they give."""
    liq = materials.liquid(liquid) if isinstance(liquid, str) else liquid
    if temperature is None:
        t_data = _get(data, "temperature")
        if t_data is not None and np.isfinite(np.asarray(t_data, float)).any():
            temperature, t_src = float(np.nanmedian(np.asarray(t_data, float))), "median of the curves"
        else:
            temperature, t_src = liq.temperature, f"the liquid's reference ({liq.name})"
    else:
        temperature, t_src = float(temperature), "given"
    liq, properties_text = liquid_at(liq, temperature, properties)
    gamma, vm = liq.surface_tension, liq.molar_volume
    rh_c_kelvin = (
        kelvin_critical_rh(roughness, gamma, vm, temperature) if roughness and vm is not None else np.nan
    )
    f_pgd = saturation_force(diameter, gamma) if diameter else np.nan
    f_geo = saturation_force(diameter, gamma, geometry, contact_angle) if diameter else np.nan
    return _Conditions(liq, properties_text, temperature, t_src, rh_c_kelvin, f_pgd, f_geo)


# ---------------------------------------------------------------------------------- the selection


@dataclass(frozen=True)
class _Selection:
    """The curves the fit uses: a mask over all curves, their indices, their resampling groups
    (the plateau; -1 for the transition curves), the distinct RH levels and what was left out."""

    used: np.ndarray
    idx: np.ndarray
    groups: np.ndarray
    levels: np.ndarray
    excluded: dict[str, int]
    reason: np.ndarray


def _select_curves(c: _Curves, policy: QualityPolicy, data) -> _Selection:
    """The curves the quality policy admits (:func:`afmpipe.quality.verdict`: missing values,
    flagged curves, RH transitions unless included, curves excluded by hand), saying why the others
    are out."""
    v = verdict(policy, f_crit=c.f, rh=c.r, quality=c.q, plateau=c.pl, file=_get(data, "file"),
                index_in_file=_get(data, "index_in_file"))
    used, excluded, reason = v.usable, v.counts, v.reason
    idx = np.flatnonzero(used)
    ry, py = c.r[idx], c.pl[idx]
    n = idx.size
    # transition curves: each its own RH level; resampled among themselves
    groups = np.where(py >= 0, py, -1)
    level_id = np.where(py >= 0, py, -1 - np.arange(n))
    levels = np.sort([ry[level_id == g].mean() for g in np.unique(level_id)]) if n else np.array([])
    if n < 3:
        raise DataError(f"only {n} usable curves for the humidity fit (excluded: {excluded or 'none'})")
    return _Selection(used, idx, groups, levels, excluded, reason)


# ------------------------------------------------------------------------------------ the weights


def _combined_sigma(f, err, groups):
    """Per-curve weighting uncertainty: sqrt(f_crit_err^2 + tau_p^2) (see :func:`fit_rh_law`)."""
    err = np.asarray(err, dtype=float)
    good = np.isfinite(err) & (err > 0)
    fill = np.median(err[good]) if good.any() else 0.0
    err = np.where(good, err, fill)
    scale = np.nanmax(np.abs(f)) if f.size else 1.0
    err = np.maximum(err, 1e-9 * max(scale, TINY))  # not_zero guard
    tau = np.full(f.size, np.nan)
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        if g < 0 or idx.size < 3:
            continue
        vals = f[idx]
        s = 1.4826 * np.median(np.abs(vals - np.median(vals)))
        t2 = max(0.0, s**2 - np.median(err[idx] ** 2))
        tau[idx] = np.sqrt(t2)
    return err, tau


def _local_scatter(rh, f, err, k: int = 15):
    """Per-curve extra scatter without plateaus: successive differences in RH order.

    ``s_i = 1.4826 median(|f_(j+1) - f_j|) / sqrt(2)`` over the ``k`` neighbours around curve i
    (differences cancel the smooth trend), then ``tau_i^2 = max(0, s_i^2 - err_i^2)``.
    """
    order = np.argsort(rh, kind="stable")
    d = np.abs(np.diff(f[order])) / np.sqrt(2.0)
    n = f.size
    s_sorted = np.empty(n)
    half = max(1, k // 2)
    for i in range(n):
        lo, hi = max(0, i - half), min(d.size, i + half)
        s_sorted[i] = 1.4826 * np.median(d[lo:hi]) if hi > lo else 0.0
    s = np.empty(n)
    s[order] = s_sorted
    return np.sqrt(np.maximum(0.0, s**2 - err**2))


def _weights(fy, ry, ey, groups) -> tuple[np.ndarray, str]:
    """The combined uncertainty of each used curve [N] and how it was made (see :func:`fit_rh_law`)."""
    err, tau = _combined_sigma(fy, ey, groups)
    if np.isfinite(tau).any():
        have = np.isfinite(tau)
        lv_rh = np.array([ry[groups == g].mean() for g in np.unique(groups[have])])
        lv_tau = np.array([tau[groups == g][0] for g in np.unique(groups[have])])
        nearest = np.abs(ry[~have, None] - lv_rh[None, :]).argmin(axis=1)
        tau[~have] = lv_tau[nearest]
        weighting = "sqrt(f_crit_err^2 + tau_plateau^2), tau from the plateau MAD"
    elif fy.size >= 8:
        tau = _local_scatter(ry, fy, err)
        weighting = (
            "sqrt(f_crit_err^2 + tau^2), tau from the MAD of successive differences of RH-sorted "
            "neighbours (no plateau of 3 or more curves)"
        )
    else:
        tau[:] = 0.0
        weighting = (
            "f_crit_err only (too few curves for a scatter estimate); covariance scaled by the scatter"
        )
    return np.sqrt(err**2 + tau**2), weighting


def _fixed_f_sat(f_sat: str | float, f_geo: float) -> tuple[float | None, str]:
    """The saturation force [N] to hold fixed (None: fitted) and the mode, ``"fit"`` or ``"fixed"``."""
    if not isinstance(f_sat, str):
        return float(f_sat), "fixed"
    if f_sat == "fit":
        return None, "fit"
    if f_sat != "fixed":
        raise ValueError("f_sat must be 'fit', 'fixed' or a force in N")
    if not np.isfinite(f_geo):
        raise MetadataError(
            "f_sat='fixed' needs the particle diameter",
            key="probe.diameter",
            hint="pass diameter= (or --diameter / a session with [probe] diameter)",
        )
    return f_geo, "fixed"


def _fixed_for(name: str, fixed_fsat: float | None, ys: float) -> dict[str, float]:
    """The parameters held fixed in model ``name``, in the solver's scaled units."""
    return {"f_sat": fixed_fsat / ys} if (name == "physical" and fixed_fsat is not None) else {}


# ------------------------------------------------------------------------------------- the models


def _fit_models(model: str, data: ScaledCurves, fixed_fsat, loss: str, f_scale: float) -> dict[str, ModelFit]:
    """Fit the requested model (every model for ``"auto"``) and the null beside it."""
    names = list(_AUTO_ORDER) if model == "auto" else [model] + (["null"] if model != "null" else [])
    fits: dict[str, ModelFit] = {}
    for name in names:
        spec = MODELS[name]
        fixed = _fixed_for(name, fixed_fsat, data.ys)
        n_levels = data.levels.size
        if spec.breakpoint and (n_levels < MIN_LEVELS_TWO_REGIME or data.grid is None or data.grid.size < 2):
            fits[name] = ModelFit.unsupported(
                spec,
                fixed,
                data.y.size,
                f"too few RH levels ({n_levels} < {MIN_LEVELS_TWO_REGIME}) for a two-regime law",
            )
            continue
        fits[name] = _fit_one(spec, data, fixed, loss, f_scale)
    return fits


def _fit_one(
    spec: RHModel, data: ScaledCurves, fixed: Mapping[str, float], loss: str, f_scale: float
) -> ModelFit:
    """Fit one model in scaled units (forces / ``data.ys``); return it in SI with its support checked."""
    start = _profile_start(spec, data, fixed, loss, f_scale)
    res = _lmfit_refine(spec, data, start, fixed, loss, f_scale)
    vals = {p: float(res.params[p].value) for p in spec.params}
    varied = [p for p in spec.params if p not in fixed]
    chisqr, stderr, weight, correlation = _robust_statistics(spec, data, vals, varied, loss, f_scale)
    n, k = data.y.size, len(varied)
    to_si = {p: (1.0 if p == "rh_c" else data.ys) for p in spec.params}
    fit = ModelFit(
        spec.name,
        {p: vals[p] * to_si[p] for p in spec.params},
        {p: stderr[p] * to_si[p] for p in spec.params},
        {p: p not in fixed for p in spec.params},
        chisqr,
        float(n * np.log(chisqr / n) + 2 * k),
        float(n * np.log(chisqr / n) + np.log(n) * k),
        k,
        n,
        robust_weight=weight,
        lmfit_result=res,
        correlation=correlation,
    )
    fit.eligible, fit.reason = _support(spec, fit.values, data.levels)
    return fit


def _profile_start(spec: RHModel, data: ScaledCurves, fixed, loss: str, f_scale: float) -> dict[str, float]:
    """Starting values from the grid profile, iteratively reweighted (8 rounds) for a robust loss."""
    n = data.y.size
    ones = np.ones((1, n))
    w = 1.0 / data.s**2
    wr = np.ones(n)
    free_lin = [p for p in spec.linear if p not in fixed]
    grid = data.grid if spec.breakpoint else None
    for _ in range(1 if loss == "linear" else 8):
        c, beta = _profile(spec, data.rh, data.y, w * wr, ones, grid, fixed)
        start = dict(zip(free_lin, beta[0], strict=True))
        start.update(fixed)
        if spec.breakpoint:
            start["rh_c"] = float(c[0])
        z = (data.y - spec.func(data.rh, **start)) / data.s
        wr = _rho(loss, (z / f_scale) ** 2)[1]
    return start


def _lmfit_refine(spec: RHModel, data: ScaledCurves, start, fixed, loss: str, f_scale: float):
    """lmfit (``least_squares`` with the loss) from the profile's start; the breakpoint in the grid."""
    lm = spec.lmfit_model()
    params = lm.make_params()
    for p in spec.params:
        params[p].set(value=start[p], vary=p not in fixed)
    if spec.breakpoint:
        params["rh_c"].set(min=float(data.grid[0]), max=float(data.grid[-1]))
    return lm.fit(
        data.y,
        params,
        rh=data.rh,
        weights=1.0 / data.s,
        method="least_squares",
        fit_kws={"loss": loss, "f_scale": f_scale},
    )


def _robust_statistics(spec: RHModel, data: ScaledCurves, vals, varied, loss: str, f_scale: float):
    """chi-square of the loss, standard errors (Huber's sandwich) and the robust weights rho'(u).

    Returns ``(chisqr, stderr, weight, correlation)`` in scaled units; ``stderr`` NaN for the fixed
    parameters, ``correlation`` over ``spec.params`` (NaN for the fixed ones; scale-free).
    """
    n, k = data.y.size, len(varied)
    z = (data.y - spec.func(data.rh, **vals)) / data.s
    u = (z / f_scale) ** 2
    rho, d1, d2 = _rho(loss, u)
    chisqr = float(np.sum(f_scale**2 * rho)) if loss != "linear" else float(np.sum(z**2))
    chisqr = max(chisqr, 1e-250 * n)
    J = spec.jac(data.rh, **vals) / data.s[:, None]
    J = J[:, [spec.params.index(p) for p in varied]]
    psi = z * d1
    dpsi = d1 + 2.0 * u * d2
    stderr = {p: np.nan for p in spec.params}
    cov = None
    try:
        cov = np.linalg.inv(J.T @ J) * (np.sum(psi**2) / max(1, n - k)) / max(np.mean(dpsi), TINY) ** 2
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
        stderr.update(dict(zip(varied, se, strict=True)))
    except np.linalg.LinAlgError:
        pass
    return chisqr, stderr, d1, correlation_matrix(cov, varied, spec.params)


def _support(spec: RHModel, values: Mapping[str, float], levels: np.ndarray) -> tuple[bool, str]:
    """Whether the data support a fitted model, and why not: RH levels on both sides of the
    breakpoint, a positive capillary term (physical), faster growth above it (piecewise)."""
    if not spec.breakpoint:
        return True, ""
    c = values["rh_c"]
    above = int(np.sum(levels > c + 1e-9))
    below = int(np.sum(levels < c - 1e-9))
    if above < MIN_LEVELS_PER_SIDE:
        return False, f"no support above the breakpoint: {above} RH level(s) above rh_c = {c:.1f} %"
    if below < MIN_LEVELS_PER_SIDE:
        return False, f"no support below the breakpoint: {below} RH level(s) below rh_c = {c:.1f} %"
    if spec.name == "physical" and not values["f_sat"] > 0:
        return False, "the capillary term came out non-positive (f_sat <= 0)"
    if spec.name == "piecewise" and not values["slope_high"] > values["slope_low"]:
        return False, "no faster growth above the breakpoint"
    return True, ""


# ------------------------------------------------------------------------------------- the choice


def _choose(model: str, fits: Mapping[str, ModelFit]) -> tuple[str, str]:
    """The model to report and why: the requested one if supported, else the null; or by BIC."""
    if model == "auto":
        return _choose_auto(fits)
    if model == "null":
        return "null", "requested"
    if fits[model].eligible:
        return model, "requested"
    return "null", f"fell back from {model}: {fits[model].reason}"


def _choose_auto(fits: Mapping[str, ModelFit]) -> tuple[str, str]:
    """Lowest BIC among the supported models; a two-regime law must beat the null by
    :data:`DELTA_BIC_TWO_REGIME`, and the empirical piecewise law the physical one by as much."""
    null = fits["null"]
    ok = [m for m in ("physical", "piecewise") if fits[m].eligible]
    if not ok:
        why = "; ".join(f"{m}: {fits[m].reason}" for m in ("physical", "piecewise"))
        return "null", f"one regime: no two-regime model is supported ({why})"
    best = min(ok, key=lambda m: fits[m].bic)
    gain = null.bic - fits[best].bic
    if gain < DELTA_BIC_TWO_REGIME:
        return "null", (
            f"one regime: the best two-regime model ({best}) does not beat the null by "
            f"{DELTA_BIC_TWO_REGIME:g} in BIC (BIC gain {gain:.1f})"
        )
    if (
        best == "piecewise"
        and "physical" in ok
        and fits["physical"].bic - fits["piecewise"].bic < DELTA_BIC_TWO_REGIME
    ):
        return "physical", (
            f"physical law preferred: the piecewise law's BIC is lower by only "
            f"{fits['physical'].bic - fits['piecewise'].bic:.1f} < {DELTA_BIC_TWO_REGIME:g} "
            f"(null beaten by {null.bic - fits['physical'].bic:.1f})"
        )
    other = [m for m in ok if m != best]
    return best, f"lowest BIC (null by {gain:.1f}" + (
        f", {other[0]} by {fits[other[0]].bic - fits[best].bic:.1f})" if other else ")"
    )


# ----------------------------------------------------------------------------------- the result


def _assemble(curves, sel, sigma, weighting, cond, fits, chosen, reason, boot, **settings) -> RHLawResult:
    """The result: the chosen fit, its intervals, the conditions, the curves used and the settings
    (``loss``, ``f_scale``, ``ci``, ``roughness``, ``diameter``, ``geometry``, ``f_sat_mode``,
    ``n_boot``, ``seed``, ``include_transitions``)."""
    fit = fits[chosen]
    roughness, diameter = settings.pop("roughness"), settings.pop("diameter")
    sigma_all = np.full(curves.f.size, np.nan)
    sigma_all[sel.idx] = sigma
    residual = np.full(curves.f.size, np.nan)
    residual[sel.idx] = curves.f[sel.idx] - MODELS[chosen].func(curves.r[sel.idx], **fit.values)
    liq = cond.liquid
    return RHLawResult(
        model=chosen,
        reason=reason,
        fits=fits,
        rh_c_fit=float(fit.values.get("rh_c", np.nan)),
        rh_c_stderr=float(fit.stderr.get("rh_c", np.nan)),
        rh_c_ci=rh_c_interval(fit, boot.rh_c_ci, settings["ci"]),
        rh_c_ci_boot=boot.rh_c_ci,
        rh_c_kelvin=float(cond.rh_c_kelvin),
        roughness=float(roughness) if roughness else np.nan,
        roughness_effective=cond.roughness_for(fit.values.get("rh_c", np.nan)),
        f_sat=float(fit.values.get("f_sat", np.nan)),
        f_sat_stderr=float(fit.stderr.get("f_sat", np.nan)),
        f_sat_pi_gamma_d=float(cond.f_pgd),
        f_sat_geometry=float(cond.f_geo),
        temperature=cond.temperature,
        temperature_source=cond.temperature_source,
        liquid=liq.name,
        liquid_properties=cond.liquid_properties,
        surface_tension=liq.surface_tension,
        molar_volume=np.nan if liq.molar_volume is None else liq.molar_volume,
        diameter=float(diameter) if diameter else np.nan,
        n_curves=curves.f.size,
        n_used=sel.idx.size,
        n_levels=sel.levels.size,
        excluded=sel.excluded,
        used=sel.used,
        sigma=sigma_all,
        residual=residual,
        exclusion=sel.reason,
        plateaus=plateau_table(curves.r, curves.f, curves.pl, sel.used),
        rh_grid=boot.rh_grid,
        f_fit=boot.f_fit,
        f_fit_ci=boot.band,
        weighting=weighting,
        rh_c_boot=boot.rh_c,
        **settings,
    )


# --------------------------------------------------------------------------- the session's values


def fit_kwargs_from_parameters(parameters: Mapping[str, Any] | str | None) -> dict[str, Any]:
    """Keyword arguments of :func:`fit_rh_law` from session parameters.

    Parameters
    ----------
    parameters
        :meth:`afmpipe.manifest.Session.parameters` (or its JSON, as stored in the ``parameters``
        provenance attribute of ``/quasi_static/curves``). Missing keys are left out.

    Returns
    -------
    dict
        ``temperature``, ``roughness``, ``diameter``, ``liquid`` where known.
    """
    if parameters is None:
        return {}
    if isinstance(parameters, str):
        try:
            parameters = json.loads(parameters)
        except json.JSONDecodeError:
            return {}
    if not isinstance(parameters, Mapping):
        return {}
    out: dict[str, Any] = {}
    for key, arg in (
        ("temperature_K", "temperature"),
        ("roughness_rms_m", "roughness"),
        ("probe_diameter_m", "diameter"),
    ):
        v = parameters.get(key)
        if isinstance(v, (int, float)) and np.isfinite(v) and v > 0:
            out[arg] = float(v)
    name = parameters.get("liquid")
    if isinstance(name, str):
        try:
            liq = materials.liquid(name)
        except Exception:  # noqa: BLE001 -- an unknown liquid name: keep the default
            liq = None
        if liq is not None:
            st = parameters.get("surface_tension_N_per_m")
            if isinstance(st, (int, float)) and st > 0 and st != liq.surface_tension:
                liq = liq.with_values(source="store parameters", surface_tension=float(st))
            out["liquid"] = liq
    return out


def fit_kwargs_from_session(session) -> dict[str, Any]:
    """Keyword arguments of :func:`fit_rh_law` from a :class:`~afmpipe.manifest.Session`."""
    return {
        "temperature": session.temperature,
        "roughness": session.sample.roughness_rms,
        "diameter": session.probe.diameter,
        "liquid": session.liquid,
        "contact_angle": session.probe.material.water_contact_angle or 0.0,
    }
