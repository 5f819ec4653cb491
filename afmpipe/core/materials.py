"""Liquids and solids: the one place their numbers live.

Every value carries its source and the temperature it holds at. Other modules look materials up by
name (:func:`liquid`, :func:`solid`) and never type a material constant themselves.

Water's tabulated surface tension is the paper's rounded 73 mN/m at 20 degC: it is the value behind
both numbers the paper quotes (Kelvin critical RH 69.6 % for 2.98 nm at 20 degC; pi*gamma*d =
3.56 uN for d = 15.52 um). :func:`water_at` gives water at any temperature from the IAPWS
formulations instead (72.74 mN/m at 20 degC, which shifts those to 69.7 % and 3.55 uN), or the
paper's 20 degC values on request (:data:`WATER_PROPERTIES`); a session can still override gamma in
its manifest (``[liquid] surface_tension``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType

from .errors import ManifestError
from .units import as_si

__all__ = [
    "Liquid",
    "Solid",
    "liquid",
    "solid",
    "LIQUIDS",
    "SOLIDS",
    "WATER_PROPERTIES",
    "water_at",
    "water_surface_tension",
    "water_density",
    "water_viscosity",
]


#: The SI unit of each quantity of :class:`Liquid` (:func:`afmpipe.core.units.as_si`).
LIQUID_UNITS = {"density": "kg/m^3", "surface_tension": "N/m", "viscosity": "Pa*s",
                "molar_volume": "m^3/mol", "temperature": "K"}


@dataclass(frozen=True)
class Liquid:
    """A wetting liquid.

    Attributes
    ----------
    name
        Canonical name.
    density
        rho_f [kg m^-3].
    surface_tension
        gamma [N m^-1].
    viscosity
        Dynamic viscosity mu [Pa s].
    molar_volume
        V_m [m^3 mol^-1] (for the Kelvin equation), None where not meaningful.
    temperature
        Temperature [K] at which the values hold.
    sources
        Source of each value, keyed by attribute name.
    """

    name: str
    density: float
    surface_tension: float
    viscosity: float
    molar_volume: float | None
    temperature: float
    sources: Mapping[str, str] = field(default_factory=dict, compare=False)

    def with_values(self, source: str = "manifest", **values: float) -> Liquid:
        """A copy with some values replaced, each recorded as coming from ``source``; each value accepts
        a number in SI, a string with units or a pint Quantity (``surface_tension="72 mN/m"``)."""
        values = {k: as_si(v, LIQUID_UNITS.get(k, ""), k) for k, v in values.items()}
        sources = dict(self.sources)
        sources.update({k: source for k in values})
        return replace(self, sources=MappingProxyType(sources), **values)


@dataclass(frozen=True)
class Solid:
    """A particle or wall material.

    Attributes
    ----------
    name
        Canonical name.
    density
        rho_s [kg m^-3].
    water_contact_angle
        Static contact angle of water [rad], None where unknown.
    sources
        Source of each value, keyed by attribute name.
    """

    name: str
    density: float
    water_contact_angle: float | None
    sources: Mapping[str, str] = field(default_factory=dict, compare=False)


_T20 = 293.15
_WATER_MOLAR_MASS = 18.015268e-3  # kg/mol, IAPWS-95
_WATER_DENSITY_20C = 998.207  # kg/m^3, IAPWS-95 at 20 degC, 0.1 MPa

_PAPER = "[paper] (docs/references.md)"
_PAPER_TABLE1 = "paper Table 1, after its ref. [10]"

LIQUIDS: Mapping[str, Liquid] = MappingProxyType(
    {
        "water": Liquid(
            name="water",
            density=_WATER_DENSITY_20C,
            surface_tension=73.0e-3,
            viscosity=1.0016e-3,
            molar_volume=_WATER_MOLAR_MASS / _WATER_DENSITY_20C,
            temperature=_T20,
            sources=MappingProxyType(
                {
                    "density": "IAPWS-95, 20 degC, 0.1 MPa",
                    "surface_tension": f"{_PAPER} section 4 (73 mN/m); IAPWS 2014 gives 72.74 mN/m",
                    "viscosity": "IAPWS 2008 viscosity formulation, 20 degC",
                    "molar_volume": "M/rho with M = 18.015268 g/mol (IAPWS-95)",
                }
            ),
        ),
        "M5": Liquid(
            name="M5",
            density=925.0,
            surface_tension=19.2e-3,
            viscosity=4.6e-3,
            molar_volume=None,
            temperature=_T20,
            sources=MappingProxyType({k: _PAPER_TABLE1 for k in ("density", "surface_tension", "viscosity")}),
        ),
        "M50": Liquid(
            name="M50",
            density=965.0,
            surface_tension=20.8e-3,
            viscosity=48.0e-3,
            molar_volume=None,
            temperature=_T20,
            sources=MappingProxyType({k: _PAPER_TABLE1 for k in ("density", "surface_tension", "viscosity")}),
        ),
    }
)

SOLIDS: Mapping[str, Solid] = MappingProxyType(
    {
        "SiO2": Solid(
            name="SiO2",
            density=2200.0,
            water_contact_angle=0.0,
            sources=MappingProxyType(
                {
                    "density": "amorphous (fused) silica, 2.20 g/cm^3 (CRC Handbook)",
                    "water_contact_angle": "clean hydrophilic silica wets completely "
                    "(the pi*gamma*d limit assumes it); aged surfaces reach 20-40 deg",
                }
            ),
        ),
        "soda-lime glass": Solid(
            name="soda-lime glass",
            density=2500.0,
            water_contact_angle=0.0,
            sources=MappingProxyType(
                {
                    "density": "soda-lime-silica glass, 2.50 g/cm^3 (CRC Handbook)",
                    "water_contact_angle": "clean glass wets completely; aged 20-40 deg",
                }
            ),
        ),
        "glass bead": Solid(
            name="glass bead",
            density=2580.0,
            water_contact_angle=None,
            sources=MappingProxyType({"density": f"{_PAPER} section 4, after its ref. [10]"}),
        ),
    }
)

_ALIASES = {
    "h2o": "water",
    "m5": "M5",
    "m50": "M50",
    "sio2": "SiO2",
    "silica": "SiO2",
    "glass": "soda-lime glass",
    "soda-lime glass": "soda-lime glass",
    "soda lime glass": "soda-lime glass",
    "glass bead": "glass bead",
    "glass beads": "glass bead",
}


def _lookup(table: Mapping, name: str, what: str, key: str | None):
    canonical = name if name in table else _ALIASES.get(name.strip().lower())
    if canonical is None or canonical not in table:
        raise ManifestError(
            f"unknown {what} {name!r}",
            key=key,
            hint=f"use one of {', '.join(sorted(table))}",
        )
    return table[canonical]


def liquid(name: str, *, key: str | None = None) -> Liquid:
    """The liquid called ``name`` (case-insensitive, aliases such as ``h2o`` allowed).

    Parameters
    ----------
    name
        A key of :data:`LIQUIDS` or an alias.
    key
        Manifest key to name in the error, if the name came from a manifest.

    Returns
    -------
    Liquid

    Raises
    ------
    ManifestError
        If no liquid has that name (the hint lists those known).
    """
    return _lookup(LIQUIDS, name, "liquid", key)


def solid(name: str, *, key: str | None = None) -> Solid:
    """The solid called ``name`` (case-insensitive, aliases such as ``silica`` allowed).

    Parameters
    ----------
    name
        A key of :data:`SOLIDS` or an alias.
    key
        Manifest key to name in the error, if the name came from a manifest.

    Returns
    -------
    Solid

    Raises
    ------
    ManifestError
        If no solid has that name (the hint lists those known).
    """
    return _lookup(SOLIDS, name, "material", key)


# ------------------------------------------------------------------------- water at a temperature

#: How :func:`water_at` takes water's values: name -> what it means.
WATER_PROPERTIES = MappingProxyType(
    {
        "iapws": "IAPWS at the session temperature: gamma R1-76(2014), saturated-liquid density "
        "SR1-86(1992) for V_m = M/rho, viscosity R12-08",
        "paper": "the paper's values at 20 degC (gamma 73 mN/m, rho 998.207 kg/m^3) at any temperature",
    }
)
_T_CRIT = 647.096  # K, IAPWS-95 critical temperature
_RHO_CRIT = 322.0  # kg/m^3, IAPWS-95 critical density
#: IAPWS R1-76(2014): gamma = B tau^mu (1 + b tau), tau = 1 - T/T_c
_SIGMA_B, _SIGMA_b, _SIGMA_MU = 235.8e-3, -0.625, 1.256
#: IAPWS SR1-86(1992) saturated-liquid density: exponent -> coefficient of tau^exponent
_RHO_SAT = ((1 / 3, 1.99274064), (2 / 3, 1.09965342), (5 / 3, -0.510839303), (16 / 3, -1.75493479),
            (43 / 3, -45.5170352), (110 / 3, -6.74694450e5))  # fmt: skip
#: IAPWS R12-08 viscosity: dilute-gas H_i, and the residual H_ij (i: (1/T - 1)^i, j: (rho - 1)^j)
_MU0_H = (1.67752, 2.20462, 0.6366564, -0.241605)
_MU1_H = (
    [5.20094e-1, 2.22531e-1, -2.81378e-1, 1.61913e-1, -3.25372e-2, 0.0, 0.0],
    [8.50895e-2, 9.99115e-1, -9.06851e-1, 2.57399e-1, 0.0, 0.0, 0.0],
    [-1.08374, 1.88797, -7.72479e-1, 0.0, 0.0, 0.0, 0.0],
    [-2.89555e-1, 1.26613, -4.89837e-1, 0.0, 6.98452e-2, 0.0, -4.35673e-3],
    [0.0, 0.0, -2.57040e-1, 0.0, 0.0, 8.72102e-3, 0.0],
    [0.0, 1.20573e-1, 0.0, 0.0, 0.0, 0.0, -5.93264e-4],
)  # fmt: skip
#: The range over which :func:`water_at` is used here (liquid water at about 0.1 MPa) [K].
_WATER_RANGE = (273.15, 373.15)


def water_surface_tension(temperature: float) -> float:
    """Surface tension of water against its vapour [N/m], IAPWS R1-76(2014).

    ``temperature`` accepts a number in SI, a string with units or a pint Quantity.

    ``gamma = B tau^1.256 (1 - 0.625 tau)``, ``tau = 1 - T/647.096 K``, ``B = 235.8 mN/m``.

    Examples
    --------
    >>> round(water_surface_tension(293.15) * 1e3, 2)
    72.74

    References
    ----------
    [IAPWS 2014] (docs/references.md).
    """
    temperature = as_si(temperature, "K", "temperature")
    tau = 1.0 - float(temperature) / _T_CRIT
    return _SIGMA_B * tau**_SIGMA_MU * (1.0 + _SIGMA_b * tau)


def water_density(temperature: float) -> float:
    """Density of liquid water at saturation [kg/m^3], IAPWS SR1-86(1992).

    ``temperature`` accepts a number in SI, a string with units or a pint Quantity.

    ``rho'/rho_c = 1 + sum_i b_i tau^(e_i)`` (Wagner & Pruss's auxiliary equation, consistent with
    IAPWS-95 to 0.01 %); at 0.1 MPa instead of the saturation pressure the density is larger by
    about 0.005 % below 50 degC (compressibility 4.6e-10 / Pa), which is negligible here.

    Examples
    --------
    >>> round(water_density(293.15), 2)
    998.16

    References
    ----------
    [IAPWS SR1-86], [IAPWS-95] (docs/references.md).
    """
    temperature = as_si(temperature, "K", "temperature")
    tau = 1.0 - float(temperature) / _T_CRIT
    return _RHO_CRIT * (1.0 + sum(b * tau**e for e, b in _RHO_SAT))


def water_viscosity(temperature: float, density: float | None = None) -> float:
    """Dynamic viscosity of water [Pa s], IAPWS R12-08 without the critical enhancement.

    ``temperature`` and ``density`` accept a number in SI, a string with units or a pint Quantity.

    ``mu = mu_0(T) mu_1(T, rho)`` with ``mu_0 = 100 sqrt(T') / sum_i H_i / T'^i`` [uPa s] and
    ``mu_1 = exp(rho' sum_ij H_ij (1/T' - 1)^i (rho' - 1)^j)``, ``T' = T/647.096 K``,
    ``rho' = rho/322 kg/m^3``; the critical enhancement is 1 within 1e-4 away from the critical point.

    Parameters
    ----------
    temperature
        T [K].
    density
        rho [kg/m^3]; default the saturated-liquid density :func:`water_density`.

    Examples
    --------
    >>> round(water_viscosity(298.15, 998.0) * 1e6, 4)  # the release's check value 889.735100
    889.7351

    References
    ----------
    [IAPWS 2008] (docs/references.md).
    """
    temperature = as_si(temperature, "K", "temperature")
    density = as_si(density, "kg/m^3", "density")
    t = float(temperature) / _T_CRIT
    rho = (water_density(temperature) if density is None else float(density)) / _RHO_CRIT
    mu0 = 100.0 * math.sqrt(t) / sum(h / t**i for i, h in enumerate(_MU0_H))
    x, y = 1.0 / t - 1.0, rho - 1.0
    s = sum(h * x**i * y**j for i, row in enumerate(_MU1_H) for j, h in enumerate(row))
    return mu0 * math.exp(rho * s) * 1e-6


def water_at(temperature: float | None, properties: str = "iapws") -> Liquid:
    """Water at ``temperature``: its gamma, rho, V_m and mu, with the source of each recorded.

    ``temperature`` accepts a number in SI, a string with units or a pint Quantity (``"25 degC"``).

    Parameters
    ----------
    temperature
        T [K] (None: the table's 20 degC).
    properties
        A key of :data:`WATER_PROPERTIES`: ``"iapws"`` (the IAPWS formulations at T) or
        ``"paper"`` (the table's 20 degC values, the paper's 73 mN/m, at any T).

    Returns
    -------
    Liquid
        With ``temperature`` the temperature its values hold at.

    Raises
    ------
    ValueError
        For an unknown ``properties``, or a temperature outside 0-100 degC with ``"iapws"``.

    Examples
    --------
    >>> w = water_at(298.15)
    >>> round(w.surface_tension * 1e3, 2), round(w.molar_volume * 1e6, 4), round(w.viscosity * 1e6)
    (71.97, 18.0695, 890)
    >>> water_at(298.15, "paper").surface_tension
    0.073

    References
    ----------
    [IAPWS 2014], [IAPWS SR1-86], [IAPWS 2008], [paper] (docs/references.md).
    """
    if properties not in WATER_PROPERTIES:
        raise ValueError(f"unknown water properties {properties!r}; use one of {', '.join(WATER_PROPERTIES)}")
    temperature = as_si(temperature, "K", "temperature")
    table = LIQUIDS["water"]
    if properties == "paper" or temperature is None:
        return table
    t = float(temperature)
    if not _WATER_RANGE[0] <= t <= _WATER_RANGE[1]:
        raise ValueError(f"temperature {t:g} K is outside liquid water's 273.15-373.15 K")
    rho = water_density(t)
    at = f"at {t:.2f} K"
    return Liquid(
        name="water",
        density=rho,
        surface_tension=water_surface_tension(t),
        viscosity=water_viscosity(t, rho),
        molar_volume=_WATER_MOLAR_MASS / rho,
        temperature=t,
        sources=MappingProxyType(
            {
                "density": f"IAPWS SR1-86(1992) saturated liquid, {at}",
                "surface_tension": f"IAPWS R1-76(2014), {at}",
                "viscosity": f"IAPWS R12-08, {at}",
                "molar_volume": f"M/rho with M = 18.015268 g/mol (IAPWS-95), {at}",
            }
        ),
    )
