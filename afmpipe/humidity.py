"""The humidity law: Kelvin radius, critical RH, saturation force, and the models of F_crit(RH).

Conventions
-----------
* RH is in percent (0-100) at this module's interface, as in the store.
* The Kelvin radius is that of a *spherical* meniscus (paper Eq. 5, factor 2):
  ``r_K = 2 gamma V_m / (R T ln(RH/100))`` -- negative (concave) below saturation. Without the
  factor 2 (a cylindrical meniscus) the same 2.98 nm roughness would give 83.4 % instead of 69.6 %
  (83.5 % with the rounded V_m = 18 cm^3/mol).
* The Kelvin-predicted critical RH is where ``r_K = -R_q``: ``RH_c = 100 exp(-2 gamma V_m / (R T R_q))``.
* Saturation force: ``"equal-sphere"`` ``pi gamma d`` (the paper's value, its ref. [3]) or
  ``"sphere-plate"`` ``4 pi gamma R cos(theta)`` (twice that at theta = 0). The choice is explicit.
"""

from __future__ import annotations

import numpy as np

from .constants import GAS_CONSTANT

__all__ = [
    "kelvin_radius",
    "kelvin_critical_rh",
    "roughness_for_critical_rh",
    "saturation_force",
    "physical_law",
    "GEOMETRIES",
]

GEOMETRIES = ("equal-sphere", "sphere-plate")
_TINY = 1e-300


def kelvin_radius(rh, surface_tension: float, molar_volume: float, temperature: float):
    """Kelvin radius of a spherical meniscus, paper Eq. 5.

    ``r_K = 2 gamma V_m / (R T ln(RH))`` with RH as a fraction.

    Parameters
    ----------
    rh
        Relative humidity [percent], 0 < rh; 100 gives -inf... +inf boundary (returned as -inf).
    surface_tension
        gamma [N/m].
    molar_volume
        V_m [m^3/mol].
    temperature
        T [K].

    Returns
    -------
    ndarray or float
        r_K [m], negative below saturation, -inf at RH = 100 %, -0 at RH -> 0.
    """
    x = np.clip(np.asarray(rh, dtype=float) / 100.0, _TINY, None)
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
    """RH [percent] at which the Kelvin radius equals minus the roughness (paper section 4).

    ``RH_c = 100 exp(-2 gamma V_m / (R T R_q))``; 69.6 % for R_q = 2.98 nm, water, 20 degC.
    """
    return 100.0 * float(
        np.exp(-2.0 * surface_tension * molar_volume / (GAS_CONSTANT * temperature * roughness))
    )


def roughness_for_critical_rh(rh_c, surface_tension: float, molar_volume: float, temperature: float):
    """Inverse of :func:`kelvin_critical_rh`: the roughness [m] whose Kelvin critical RH is ``rh_c`` [%]."""
    return (
        -2.0
        * surface_tension
        * molar_volume
        / (GAS_CONSTANT * temperature * np.log(np.asarray(rh_c) / 100.0))
    )


def saturation_force(
    diameter: float,
    surface_tension: float,
    geometry: str = "equal-sphere",
    contact_angle: float = 0.0,
) -> float:
    """Capillary force when the gap is flooded.

    Parameters
    ----------
    diameter
        Particle diameter d [m].
    surface_tension
        gamma [N/m].
    geometry
        ``"equal-sphere"``: ``pi gamma d`` (paper section 4; 3.56 uN for 15.52 um, 73 mN/m).
        ``"sphere-plate"``: ``4 pi gamma R cos(theta) = 2 pi gamma d cos(theta)``.
    contact_angle
        theta [rad], used by ``"sphere-plate"`` only.
    """
    if geometry == "equal-sphere":
        return float(np.pi * surface_tension * diameter)
    if geometry == "sphere-plate":
        return float(2.0 * np.pi * surface_tension * diameter * np.cos(contact_angle))
    raise ValueError(f"unknown geometry {geometry!r}; use one of {GEOMETRIES}")


def physical_law(rh, f0, slope, f_sat, roughness, surface_tension, molar_volume, temperature):
    """Two-regime physical law of F_crit(RH).

    ``F = f0 + slope * RH + f_sat * max(0, 1 - R_q / |r_K(RH)|)``

    Below the critical RH (|r_K| < R_q) condensate only fills the roughness and the force grows
    slowly (``f0 + slope*RH``); above it the meniscus bridges the gap and the capillary term rises
    toward ``f_sat`` (sphere-plane with a gap of the roughness, after Butt & Kappl 2009). The law is
    continuous at ``RH_c = kelvin_critical_rh(R_q)``.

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
    """
    rh = np.asarray(rh, dtype=float)
    r_k = np.abs(kelvin_radius(rh, surface_tension, molar_volume, temperature))
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.where(r_k > roughness, 1.0 - roughness / np.maximum(r_k, _TINY), 0.0)
    return f0 + slope * rh + f_sat * cap
