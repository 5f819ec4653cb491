"""The models of F_crit(RH): pure NumPy laws, their design matrices and Jacobians, and the registry.

The lmfit habit: each law is a pure function broadcasting over every argument; :class:`RHModel` is the
thin wrapper that names its parameters, says which of them enter linearly once the breakpoint is
fixed (the profile search of :mod:`afmpipe.humidity.profile` relies on it) and carries the analytic
Jacobian used for the covariance. :data:`MODELS` lists them; a test runs every registered model at
its edges.

References
----------
See ``docs/references.md``: [paper] Eq. 5; [Butt & Kappl 2009].
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

from ..core.units import as_si
from .kelvin import TINY, kelvin_radius

if TYPE_CHECKING:  # lmfit is imported when a fit runs (it costs seconds at start-up)
    import lmfit

__all__ = [
    "physical_law",
    "capillary_fraction",
    "physical_model",
    "piecewise_model",
    "null_model",
    "RHModel",
    "MODELS",
    "LOSSES",
]

#: The losses of :func:`scipy.optimize.least_squares` the fit accepts (``"linear"``: least squares).
LOSSES = ("linear", "soft_l1", "huber", "cauchy")

#: Largest fraction a critical RH is clipped to (ln of it stays non-zero).
_RH_C_MAX = 1.0 - 1e-12


def physical_law(rh, f0, slope, f_sat, roughness, surface_tension, molar_volume, temperature):
    """Two-regime physical law of F_crit(RH), written with the roughness.

    ``F = f0 + slope * RH + f_sat * max(0, 1 - R_q / |r_K(RH)|)``

    Below the critical RH (|r_K| < R_q) condensate only fills the roughness and the force grows
    slowly (``f0 + slope*RH``); above it the meniscus bridges the gap and the capillary term rises
    toward ``f_sat`` (sphere-plane with a gap of the roughness). The law is continuous at
    ``RH_c = kelvin_critical_rh(R_q)``.

    Every quantity accepts a number in SI, a string with units or a pint Quantity
    (:func:`afmpipe.core.units.as_si`).

    Parameters
    ----------
    rh
        RH [percent].
    f0
        Force at RH = 0 [N].
    slope
        Low-RH growth [N per percent RH].
    f_sat
        Saturation force of the capillary term [N].
    roughness
        Effective roughness R_q [m] (sets the critical RH).
    surface_tension, molar_volume, temperature
        gamma [N/m], V_m [m^3/mol], T [K] of the condensing liquid.

    Returns
    -------
    ndarray
        F_crit [N].

    References
    ----------
    [paper] Eq. 5 (the Kelvin radius); [Butt & Kappl 2009] (the capillary term); see
    ``docs/references.md``.
    """
    rh = np.asarray(as_si(rh, "percent", "rh"), dtype=float)
    f0, slope, f_sat = as_si(f0, "N", "f0"), as_si(slope, "N/percent", "slope"), as_si(f_sat, "N", "f_sat")
    roughness = as_si(roughness, "m", "roughness")
    r_k = np.abs(kelvin_radius(rh, surface_tension, molar_volume, temperature))
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.where(r_k > roughness, 1.0 - roughness / np.maximum(r_k, TINY), 0.0)
    return f0 + slope * rh + f_sat * cap


def capillary_fraction(rh, rh_c):
    """Fraction of the saturation force carried by the bridging meniscus.

    ``1 - R_q/|r_K(RH)|`` where the meniscus bridges the gap (|r_K| > R_q), else 0. With
    ``R_q = |r_K(RH_c)|`` the Kelvin equation turns this into ``1 - ln(RH)/ln(RH_c)``, which holds
    for any temperature and liquid: the law written with ``rh_c`` needs no material constant.

    Parameters
    ----------
    rh, rh_c
        RH and critical RH [percent]; RH is clipped to (0, 100], ``rh_c`` to (0, 100).

    Returns
    -------
    ndarray
        The fraction, in [0, 1].

    References
    ----------
    [paper] Eq. 5; [Butt & Kappl 2009] (see ``docs/references.md``).

    Examples
    --------
    >>> float(capillary_fraction(50.0, 69.6)), float(capillary_fraction(100.0, 69.6))
    (0.0, 1.0)
    """
    x = np.clip(np.asarray(rh, dtype=float) / 100.0, TINY, 1.0)
    xc = np.clip(np.asarray(rh_c, dtype=float) / 100.0, TINY, _RH_C_MAX)
    return np.maximum(0.0, 1.0 - np.log(x) / np.log(xc))


def physical_model(rh, f0, slope, f_sat, rh_c):
    """The physical two-regime law with the critical RH as its parameter.

    ``F = f0 + slope*RH + f_sat * max(0, 1 - ln(RH)/ln(RH_c))``, identical to :func:`physical_law`
    with ``roughness = roughness_for_critical_rh(rh_c, ...)``.

    Parameters
    ----------
    rh
        RH [percent].
    f0
        Force at RH = 0 [N].
    slope
        Low-RH growth [N per percent RH].
    f_sat
        Saturation force of the capillary term [N].
    rh_c
        Critical RH [percent] at which the meniscus bridges the gap.

    Returns
    -------
    ndarray
        F_crit [N], broadcast over the arguments.

    References
    ----------
    [paper] Eq. 5; [Butt & Kappl 2009] (see ``docs/references.md``).
    """
    rh = np.asarray(rh, dtype=float)
    return f0 + slope * rh + f_sat * capillary_fraction(rh, rh_c)


def piecewise_model(rh, f0, slope_low, slope_high, rh_c):
    """Empirical continuous piecewise-linear law with a free breakpoint.

    ``F = f0 + slope_low*min(RH, RH_c) + slope_high*max(RH - RH_c, 0)``.

    Parameters
    ----------
    rh
        RH [percent].
    f0
        Force at RH = 0 [N].
    slope_low, slope_high
        Slopes below and above the breakpoint [N per percent RH].
    rh_c
        Breakpoint RH [percent].

    Returns
    -------
    ndarray
        F_crit [N], broadcast over the arguments.

    References
    ----------
    The shape of [paper] Fig. 3 (slow growth, then fast beyond a critical RH) without the physics
    (see ``docs/references.md``).
    """
    rh = np.asarray(rh, dtype=float)
    return f0 + slope_low * np.minimum(rh, rh_c) + slope_high * np.maximum(rh - rh_c, 0.0)


def null_model(rh, f0, slope):
    """One-regime null model: ``F = f0 + slope*RH``.

    Parameters
    ----------
    rh
        RH [percent].
    f0
        Force at RH = 0 [N].
    slope
        Growth [N per percent RH].

    Returns
    -------
    ndarray
        F_crit [N], broadcast over the arguments.

    References
    ----------
    The slow low-RH growth of [paper] Fig. 3, taken for the whole range: the model a two-regime
    law must beat (see ``docs/references.md``).
    """
    return f0 + slope * np.asarray(rh, dtype=float)


# ---------------------------------------------------------------------------- design matrices, Jacobians


def _physical_design(rh, rh_c):
    rh = np.asarray(rh, dtype=float)
    cap = capillary_fraction(rh, rh_c)
    one = np.ones_like(cap)
    return np.stack([one, np.broadcast_to(rh, cap.shape), cap], axis=-1)


def _piecewise_design(rh, rh_c):
    rh = np.asarray(rh, dtype=float)
    lo = np.minimum(rh, rh_c)
    hi = np.maximum(rh - rh_c, 0.0)
    return np.stack([np.ones_like(lo), lo, hi], axis=-1)


def _null_design(rh, rh_c=None):
    rh = np.asarray(rh, dtype=float)
    return np.stack([np.ones_like(rh), rh], axis=-1)


def _physical_jac(rh, f0, slope, f_sat, rh_c):
    # d/d(f0, slope, f_sat) are the design columns; d/d(rh_c) of f_sat*(1 - ln x/ln x_c)
    rh = np.asarray(rh, dtype=float)
    cols = _physical_design(rh, rh_c)
    x = np.clip(rh / 100.0, TINY, 1.0)
    lnc = np.log(np.clip(rh_c / 100.0, TINY, _RH_C_MAX))
    d_c = np.where(cols[..., 2] > 0, f_sat * np.log(x) / (rh_c * lnc**2), 0.0)
    return np.concatenate([cols, d_c[..., None]], axis=-1)


def _piecewise_jac(rh, f0, slope_low, slope_high, rh_c):
    rh = np.asarray(rh, dtype=float)
    d_c = np.where(rh > rh_c, slope_low - slope_high, 0.0)
    return np.concatenate([_piecewise_design(rh, rh_c), d_c[..., None]], axis=-1)


def _null_jac(rh, f0, slope):
    return _null_design(rh)


# ----------------------------------------------------------------------------------------- the registry


@dataclass(frozen=True)
class RHModel:
    """A registered model of F_crit(RH) (the lmfit line-shape habit: pure function + thin wrapper).

    Attributes
    ----------
    name
        Registry key.
    func
        The pure function ``func(rh, **params)``.
    params
        Parameter names, in the function's order.
    linear
        The parameters that enter linearly once the breakpoint is fixed (all but ``rh_c``).
    breakpoint
        ``"rh_c"`` for the two-regime models, None for the null.
    design
        ``design(rh, rh_c) -> (..., n, len(linear))``: the columns multiplying ``linear``.
    jac
        ``jac(rh, **params) -> (n, len(params))``: analytic derivatives (for the covariance).
    units
        Unit of each parameter (force parameters in N, rh_c in percent).
    description
        One line for reports.
    """

    name: str
    func: Callable
    params: tuple[str, ...]
    linear: tuple[str, ...]
    breakpoint: str | None
    design: Callable
    jac: Callable
    units: Mapping[str, str]
    description: str

    def lmfit_model(self) -> lmfit.Model:
        """The lmfit wrapper (``rh`` is the independent variable)."""
        import lmfit

        return lmfit.Model(self.func, independent_vars=["rh"], name=self.name)


MODELS: Mapping[str, RHModel] = MappingProxyType(
    {
        "physical": RHModel(
            name="physical",
            func=physical_model,
            params=("f0", "slope", "f_sat", "rh_c"),
            linear=("f0", "slope", "f_sat"),
            breakpoint="rh_c",
            design=_physical_design,
            jac=_physical_jac,
            units=MappingProxyType({"f0": "N", "slope": "N/percent", "f_sat": "N", "rh_c": "percent"}),
            description="f0 + slope*RH + f_sat*max(0, 1 - R_q/|r_K(RH)|), R_q = |r_K(rh_c)|",
        ),
        "piecewise": RHModel(
            name="piecewise",
            func=piecewise_model,
            params=("f0", "slope_low", "slope_high", "rh_c"),
            linear=("f0", "slope_low", "slope_high"),
            breakpoint="rh_c",
            design=_piecewise_design,
            jac=_piecewise_jac,
            units=MappingProxyType(
                {"f0": "N", "slope_low": "N/percent", "slope_high": "N/percent", "rh_c": "percent"}
            ),
            description="continuous piecewise linear with a free breakpoint rh_c",
        ),
        "null": RHModel(
            name="null",
            func=null_model,
            params=("f0", "slope"),
            linear=("f0", "slope"),
            breakpoint=None,
            design=_null_design,
            jac=_null_jac,
            units=MappingProxyType({"f0": "N", "slope": "N/percent"}),
            description="one regime: f0 + slope*RH",
        ),
    }
)
