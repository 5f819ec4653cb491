"""Kelvin physics of the humidity law: the Kelvin radius, the critical RH and the saturation force.

Conventions
-----------
* RH is in percent (0-100) at this module's interface, as in the store.
* The Kelvin radius is that of a *spherical* meniscus (the paper's Eq. 5, factor 2):
  ``r_K = 2 gamma V_m / (R T ln(RH/100))``, negative (concave) below saturation. Without the factor 2
  (a cylindrical meniscus) the same 2.98 nm roughness would give 83.4 % instead of 69.6 % (83.5 % with
  the rounded V_m = 18 cm^3/mol).
* The Kelvin-predicted critical RH is where ``r_K = -R_q``: ``RH_c = 100 exp(-2 gamma V_m / (R T R_q))``.
* The saturation force is ``k pi gamma d cos(theta)`` with the geometry's ``k`` from
  :mod:`afmpipe.core.capillary` (``"equal-sphere"``, the paper's ``pi gamma d``; ``"sphere-plate"``,
  twice that). The choice is explicit.

References
----------
See ``docs/references.md``: [paper] Eq. 5 and section 4; [Butt & Kappl 2009]; [Willett 2000];
[Israelachvili 2011].
"""

from __future__ import annotations

import numpy as np

from ..core.capillary import DEFAULT_GEOMETRY, geometry_factor
from ..core.constants import GAS_CONSTANT
from ..core.units import as_si

__all__ = [
    "TINY",
    "kelvin_radius",
    "kelvin_critical_rh",
    "roughness_for_critical_rh",
    "saturation_force",
]

#: Guard against a division by zero and ``log(0)`` (lmfit's ``tiny`` habit), for the whole package.
TINY = 1e-300


def _liquid_args(rh, surface_tension, molar_volume, temperature):
    """RH [percent], gamma [N/m], V_m [m^3/mol] and T [K] in SI (:func:`~afmpipe.core.units.as_si`)."""
    return (as_si(rh, "percent", "rh"), as_si(surface_tension, "N/m", "surface_tension"),
            as_si(molar_volume, "m^3/mol", "molar_volume"), as_si(temperature, "K", "temperature"))


def kelvin_radius(rh, surface_tension: float, molar_volume: float, temperature: float):
    """Kelvin radius of a spherical meniscus.

    ``r_K = 2 gamma V_m / (R T ln(RH))`` with RH as a fraction ([paper] Eq. 5, factor 2).

    Every quantity accepts a number in SI, a string with units or a pint Quantity
    (:func:`afmpipe.core.units.as_si`; RH: percent).

    Parameters
    ----------
    rh
        Relative humidity [percent], scalar or array; clipped to > 0.
    surface_tension, molar_volume, temperature
        gamma [N/m], V_m [m^3/mol] and T [K] of the condensing liquid.

    Returns
    -------
    ndarray or float
        r_K [m], negative below saturation, -inf at RH = 100 %, -0 at RH -> 0.

    References
    ----------
    [paper] Eq. 5; [Butt & Kappl 2009]; [Israelachvili 2011] (see ``docs/references.md``).

    Examples
    --------
    At the critical RH of a 2.98 nm roughness the radius is minus that roughness:

    >>> from afmpipe.core import materials
    >>> w = materials.liquid("water")
    >>> rh_c = kelvin_critical_rh(2.98e-9, w.surface_tension, w.molar_volume, w.temperature)
    >>> round(kelvin_radius(rh_c, w.surface_tension, w.molar_volume, w.temperature) * 1e9, 6)
    -2.98
    """
    rh, surface_tension, molar_volume, temperature = _liquid_args(
        rh, surface_tension, molar_volume, temperature)
    x = np.clip(np.asarray(rh, dtype=float) / 100.0, TINY, None)
    with np.errstate(divide="ignore"):
        ln = np.log(x)
        r = np.where(
            ln == 0.0,
            -np.inf,
            2.0
            * surface_tension
            * molar_volume
            / (GAS_CONSTANT * temperature * np.where(ln == 0.0, -1.0, ln)),
        )
    return r if r.ndim else float(r)


def kelvin_critical_rh(
    roughness: float, surface_tension: float, molar_volume: float, temperature: float
) -> float:
    """RH [percent] at which the Kelvin radius equals minus the roughness.

    ``RH_c = 100 exp(-2 gamma V_m / (R T R_q))`` ([paper] Eq. 5 with ``r_K = -R_q``, section 4).

    Every quantity accepts a number in SI, a string with units or a pint Quantity
    (:func:`afmpipe.core.units.as_si`; RH: percent).

    Parameters
    ----------
    roughness
        R_q [m], > 0.
    surface_tension, molar_volume, temperature
        gamma [N/m], V_m [m^3/mol] and T [K] of the condensing liquid.

    Returns
    -------
    float
        RH_c [percent], in (0, 100).

    References
    ----------
    [paper] Eq. 5 and section 4; [Butt & Kappl 2009] (see ``docs/references.md``).

    Examples
    --------
    The paper's case, water at 20 degC on a 2.98 nm roughness (83.4 % without the factor 2, i.e. with
    twice the roughness):

    >>> from afmpipe.core import materials
    >>> w = materials.liquid("water")
    >>> round(w.temperature - 273.15, 2)
    20.0
    >>> round(kelvin_critical_rh(2.98e-9, w.surface_tension, w.molar_volume, w.temperature), 1)
    69.6
    >>> round(kelvin_critical_rh(2 * 2.98e-9, w.surface_tension, w.molar_volume, w.temperature), 1)
    83.4
    """
    roughness = as_si(roughness, "m", "roughness")
    _, surface_tension, molar_volume, temperature = _liquid_args(
        None, surface_tension, molar_volume, temperature)
    return 100.0 * float(
        np.exp(-2.0 * surface_tension * molar_volume / (GAS_CONSTANT * temperature * roughness))
    )


def roughness_for_critical_rh(rh_c, surface_tension: float, molar_volume: float, temperature: float):
    """Inverse of :func:`kelvin_critical_rh`: the roughness [m] whose Kelvin critical RH is ``rh_c``.

    ``R_q = -2 gamma V_m / (R T ln(RH_c / 100))`` ([paper] Eq. 5 with ``r_K = -R_q``).

    Every quantity accepts a number in SI, a string with units or a pint Quantity
    (:func:`afmpipe.core.units.as_si`; RH: percent).

    Parameters
    ----------
    rh_c
        Critical RH [percent], in (0, 100); scalar or array.
    surface_tension, molar_volume, temperature
        gamma [N/m], V_m [m^3/mol] and T [K] of the condensing liquid.

    Returns
    -------
    ndarray or float
        R_q [m], positive.

    References
    ----------
    [paper] Eq. 5 (see ``docs/references.md``).

    Examples
    --------
    >>> from afmpipe.core import materials
    >>> w = materials.liquid("water")
    >>> gamma, vm, t = w.surface_tension, w.molar_volume, w.temperature
    >>> rh_c = kelvin_critical_rh(2.98e-9, gamma, vm, t)
    >>> round(float(roughness_for_critical_rh(rh_c, gamma, vm, t)) * 1e9, 6)
    2.98
    """
    rh_c, surface_tension, molar_volume, temperature = _liquid_args(
        rh_c, surface_tension, molar_volume, temperature)
    return (
        -2.0
        * surface_tension
        * molar_volume
        / (GAS_CONSTANT * temperature * np.log(np.asarray(rh_c) / 100.0))
    )


def saturation_force(
    diameter: float,
    surface_tension: float,
    geometry: str = DEFAULT_GEOMETRY,
    contact_angle: float = 0.0,
) -> float:
    """Capillary force when the gap is flooded: ``F_sat = k pi gamma d cos(theta)``.

    ``k`` is the geometry's factor of :data:`afmpipe.core.capillary.GEOMETRIES`: 1 for
    ``"equal-sphere"`` (the paper's ``pi gamma d``, section 4, after [Willett 2000]), 2 for
    ``"sphere-plate"`` (``4 pi gamma R cos(theta)``, [Butt & Kappl 2009]).

    Every quantity accepts a number in SI, a string with units or a pint Quantity
    (:func:`afmpipe.core.units.as_si`; RH: percent).

    Parameters
    ----------
    diameter
        Particle diameter d [m].
    surface_tension
        gamma [N/m].
    geometry
        A name of :data:`afmpipe.core.capillary.GEOMETRIES`.
    contact_angle
        theta [rad] (0: complete wetting, the paper's case).

    Returns
    -------
    float
        F_sat [N].

    Raises
    ------
    ValueError
        For an unknown geometry.

    References
    ----------
    [paper] section 4; [Willett 2000]; [Butt & Kappl 2009] (see ``docs/references.md``).

    Examples
    --------
    The paper's grain, d = 15.52 um, in water (73 mN/m):

    >>> round(saturation_force(15.52e-6, 73e-3) * 1e6, 2)
    3.56
    >>> round(saturation_force(15.52e-6, 73e-3, "sphere-plate") * 1e6, 2)
    7.12
    """
    diameter = as_si(diameter, "m", "diameter")
    surface_tension = as_si(surface_tension, "N/m", "surface_tension")
    contact_angle = as_si(contact_angle, "rad", "contact_angle")
    return float(geometry_factor(geometry) * np.pi * surface_tension * diameter * np.cos(contact_angle))
