"""A scene (particle, liquid, film, wall, v0, stage angles) and modelling only what it needs.

:class:`Scene` is built from :mod:`afmpipe.core.materials` (the one source of material numbers); the
paper's case ([paper] section 4, after [Gollwitzer 2012]) is the default: a 5.5 mm glass bead
(2580 kg/m^3) at 1 m/s on M5, ``e_dry = 0.985``, ``h_r = 5 um``, stage angles ``beta, theta`` = 120 deg,
111 deg in stage I and 80 deg, 10 deg in stage III, ``V_b = d^3/16``.

A scene is validated when it is made: every parameter in its physical range
(:mod:`impact.ranges`), every option one of its names; an error names the parameter.

Model options (the paper's choices are the defaults; each is recorded with every result, and its
effect on the paper's figures is in the "model choices" table of ``docs/impact_model.md``):
``buoyancy`` (``"paper"``: off with the drag where Re_f < 1; ``"always"``), ``ca_range`` (the rupture
correlation outside ``Ca <= ca_max``: ``"warn"``, used as printed and the result warns; ``"clip"``,
Ca clipped at ``ca_max``) and ``V_b_model`` (``"paper"``: ``d^3/16``; ``"film"``: the film volume the
sphere captures, :func:`impact.forces.bridge_volume`).

A caller asks for a tolerance, not a model: :func:`solve` with ``tol`` (the error of dE_wet, and of
``m v3^2 / 2``, as a fraction of E0) lets :func:`plan` decide

1. whether the closed-form energy budget (Eqs. 6-8, :mod:`impact.budget`) is within ``tol``: it is
   compared with a cheap constant-speed evaluation of the full model's work integrals
   (:func:`first_order`) plus a bound on that evaluation's own error; and, if not,
2. which force terms to keep: each term's work is bounded from above (:func:`work_bounds`, at the
   largest speed the sphere can reach over the longest path it can travel), and the smallest terms
   are dropped while the sum of their bounds stays below ``tol E0 / 2``.

The choice (model, kept and dropped terms, the bounds) is reported with the result; ``tol=None``
runs the full model.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from types import SimpleNamespace
from typing import Any

import numpy as np

from afmpipe.core.capillary import DEFAULT_GEOMETRY, GEOMETRIES, geometry_factor
from afmpipe.core.constants import STANDARD_GRAVITY
from afmpipe.core.errors import AfmpipeError
from afmpipe.core.materials import Liquid, Solid, liquid, solid
from afmpipe.core.units import as_si

from . import budget
from . import forces as fl
from .chain import ImpactResult, simulate
from .forces import BRIDGE_VOLUME_MODELS, WORK_TERMS
from .model import BUOYANCY, MAX_STEPS
from .ranges import first_problem

__all__ = [
    "Scene", "Plan", "Result", "work_bounds", "first_order", "plan", "solve", "random_scenes",
    "choice_error", "reference_solve", "UNITS", "LIQUID_OVERRIDES", "OPTIONS", "CA_RANGES", "CA_MAX",
    "ca_warnings",
]  # fmt: skip

#: Scene.make's liquid overrides -> the :class:`afmpipe.core.materials.Liquid` property each replaces.
LIQUID_OVERRIDES: dict[str, str] = {"rho_f": "density", "gamma": "surface_tension", "mu": "viscosity"}

#: The SI unit of every Scene parameter (fields and liquid overrides; ``""`` for names, angles in rad).
UNITS: dict[str, str] = {
    "v0": "m/s", "delta": "m", "d": "m", "h_r": "m", "e_dry": "1", "beta1": "rad", "theta1": "rad",
    "beta3": "rad", "theta3": "rad", "V_b": "m^3", "d_rup": "m", "rho_s": "kg/m^3", "g": "m/s^2",
    "rho_f": "kg/m^3", "gamma": "N/m", "mu": "Pa s", "liquid": "", "particle": "", "bridge_geometry": "",
    "buoyancy": "", "ca_range": "", "ca_max": "1", "V_b_model": "",
}  # fmt: skip

#: The rupture correlation's range policies: ``"warn"`` (the paper's: used as printed at any Ca, a
#: result beyond ``ca_max`` warns) and ``"clip"`` (Ca clipped at ``ca_max``).
CA_RANGES: tuple[str, ...] = ("warn", "clip")
#: The capillary number up to which the rupture correlation ``(1 + sqrt(Ca))`` is taken to hold: it
#: is a first-order correction, measured for Ca below order one ([Pitois 2000]); M50 leaves the wall at
#: 1 m/s with Ca = 2.
CA_MAX = 1.0
#: The options of a scene -> their allowed names (the defaults are the paper's).
OPTIONS: dict[str, tuple[str, ...]] = {
    "bridge_geometry": tuple(GEOMETRIES), "buoyancy": tuple(BUOYANCY), "ca_range": CA_RANGES,
    "V_b_model": BRIDGE_VOLUME_MODELS,
}  # fmt: skip

#: The SI unit of each quantity field of :class:`Scene` (:func:`afmpipe.core.units.as_si`).
SCENE_UNITS = {
    "d": "m", "delta": "m", "v0": "m/s", "e_dry": "", "h_r": "m", "beta1": "rad", "theta1": "rad",
    "beta3": "rad", "theta3": "rad", "V_b": "m^3", "d_rup": "m", "rho_s": "kg/m^3", "g": "m/s^2",
    "ca_max": "",
}  # fmt: skip

_PAPER_D = 5.5e-3  # [paper] section 4, after [Gollwitzer 2012]
_PAPER_H_R = 5e-6
_PAPER_E_DRY = 0.985


@dataclass(frozen=True)
class Scene:
    """One impact scene, SI units, angles in radians.

    Every quantity accepts a number in SI, a string with units or a pint Quantity
    (:func:`afmpipe.core.units.as_si`: ``Scene(d="5.5 mm", beta1="120 deg")``); it is stored in SI.

    Parameters
    ----------
    liquid
        A :class:`afmpipe.core.materials.Liquid` (``Scene.make(liquid="M50")`` looks it up by name).
    particle
        The particle's material (:class:`afmpipe.core.materials.Solid`); its density is ``rho_s`` unless
        ``rho_s`` is given.
    d
        Particle diameter [m].
    delta
        Film thickness [m]; 0 is a dry wall.
    v0
        Impact speed at first touch of the film [m/s] (the sign is ignored: the sphere falls).
    e_dry
        Dry coefficient of restitution of stage II.
    h_r
        Roughness [m] regularising lubrication and the bridge at contact.
    beta1, theta1, beta3, theta3
        Immersion and contact angles in stage I and stage III.
    V_b
        Bridge volume [m^3]; ``None``: from ``V_b_model``.
    bridge_geometry
        A name of :data:`afmpipe.core.capillary.GEOMETRIES`: ``"equal-sphere"`` (the paper's Eq. 3,
        the default) or ``"sphere-plate"``; its factor ``k`` goes to :func:`impact.forces.bridge`.
    d_rup
        The budget model's rupture distance; ``None`` is ``2 d`` (paper's text).
    rho_s
        Particle density override [kg/m^3].
    g
        Gravity [m/s^2].
    buoyancy
        ``"paper"`` (buoyancy off with the drag where Re_f < 1) or ``"always"``.
    ca_range, ca_max
        The rupture correlation's range policy (:data:`CA_RANGES`) and its upper capillary number.
    V_b_model
        ``"paper"`` (``V_b = d^3/16``) or ``"film"`` (:func:`impact.forces.bridge_volume`).

    Raises
    ------
    afmpipe.core.errors.AfmpipeError
        A parameter out of its physical range or an unknown option, naming it.
    """

    liquid: Liquid = field(default_factory=lambda: liquid("M5"))
    particle: Solid = field(default_factory=lambda: solid("glass bead"))
    d: float = _PAPER_D
    delta: float = 0.5e-3
    v0: float = 1.0
    e_dry: float = _PAPER_E_DRY
    h_r: float = _PAPER_H_R
    beta1: float = math.radians(120.0)
    theta1: float = math.radians(111.0)
    beta3: float = math.radians(80.0)
    theta3: float = math.radians(10.0)
    V_b: float | None = None
    bridge_geometry: str = DEFAULT_GEOMETRY
    d_rup: float | None = None
    rho_s: float | None = None
    g: float = STANDARD_GRAVITY
    buoyancy: str = "paper"
    ca_range: str = "warn"
    ca_max: float = CA_MAX
    V_b_model: str = "paper"

    def __post_init__(self) -> None:
        for name, unit in SCENE_UNITS.items():  # "5.5 mm", a pint Quantity or SI (as_si)
            object.__setattr__(self, name, as_si(getattr(self, name), unit, name, error=AfmpipeError))
        for name, choices in OPTIONS.items():
            if getattr(self, name) not in choices:
                raise AfmpipeError(f"unknown {name} {getattr(self, name)!r}", key=name,
                                   hint=f"use one of {', '.join(choices)}")  # fmt: skip
        if not self.ca_max > 0:
            raise AfmpipeError(f"{self.ca_max:g} must be > 0", key="ca_max",
                               hint="the largest capillary number of the rupture correlation's range")
        if self.d_rup is not None and not (math.isfinite(self.d_rup) and self.d_rup > 0):
            raise AfmpipeError(f"{self.d_rup:g} m must be > 0 and finite", key="d_rup",
                               hint="the energy budget's rupture distance; leave it out for 2 d")  # fmt: skip
        problem = first_problem(self.params())
        if problem is not None:
            raise AfmpipeError(problem[1], key=problem[0])

    @classmethod
    def make(
        cls,
        liquid: str | Liquid = "M5",
        particle: str | Solid = "glass bead",
        *,
        rho_f: float | None = None,
        gamma: float | None = None,
        mu: float | None = None,
        **kwargs: Any,
    ) -> Scene:
        """A scene from material names, with optional overrides of the liquid's values.

        ``rho_f``, ``gamma``, ``mu`` and every quantity of ``kwargs`` (the fields of :class:`Scene`)
        accept a number in SI, a string with units or a pint Quantity (``d="5.5 mm"``).
        """
        rho_f = as_si(rho_f, "kg/m^3", "rho_f", error=AfmpipeError)
        gamma = as_si(gamma, "N/m", "gamma", error=AfmpipeError)
        mu = as_si(mu, "Pa*s", "mu", error=AfmpipeError)
        liq = globals()["liquid"](liquid) if isinstance(liquid, str) else liquid
        given = {"rho_f": rho_f, "gamma": gamma, "mu": mu}
        over = {LIQUID_OVERRIDES[k]: v for k, v in given.items() if v is not None}
        if over:
            liq = liq.with_values(source="scene", **over)
        part = solid(particle) if isinstance(particle, str) else particle
        return cls(liquid=liq, particle=part, **kwargs)

    def replace(self, **changes: Any) -> Scene:
        """A copy with some fields changed."""
        return replace(self, **changes)

    @property
    def density(self) -> float:
        """Particle density rho_s [kg/m^3]."""
        return float(self.particle.density if self.rho_s is None else self.rho_s)

    @property
    def r(self) -> float:
        """Particle radius [m]."""
        return 0.5 * self.d

    @property
    def mass(self) -> float:
        """Particle mass [kg]."""
        return float(fl.particle_mass(self.r, self.density))

    @property
    def e0(self) -> float:
        """Initial kinetic energy ``m v0^2 / 2`` [J]."""
        return 0.5 * self.mass * self.v0**2

    @property
    def bridge_volume(self) -> float:
        """V_b [m^3]: ``V_b`` where given, else from ``V_b_model`` (:func:`impact.forces.bridge_volume`)."""
        if self.V_b is not None:
            return float(self.V_b)
        return float(fl.bridge_volume(self.d, self.delta, self.V_b_model))

    @property
    def options(self) -> dict[str, Any]:
        """The model options and the bridge volume they give (recorded with every result)."""
        return {"buoyancy": self.buoyancy, "ca_range": self.ca_range, "ca_max": float(self.ca_max),
                "V_b_model": self.V_b_model if self.V_b is None else "given",
                "V_b": self.bridge_volume}  # fmt: skip

    @property
    def stokes(self) -> float:
        """``St = rho_s d |v0| / (9 mu)``."""
        return float(fl.stokes_number(self.d, self.density, self.v0, self.liquid.viscosity))

    def params(self) -> dict[str, float]:
        """The impact parameters of :mod:`impact.model` (:data:`impact.model.IMPACT_KEYS`)."""
        liq = self.liquid
        return {
            "r": self.r,
            "rho_s": self.density,
            "g": float(self.g),
            "rho_f": float(liq.density),
            "gamma": float(liq.surface_tension),
            "mu": float(liq.viscosity),
            "h_r": float(self.h_r),
            "V_b": self.bridge_volume,
            "geometry": geometry_factor(self.bridge_geometry),
            "beta1": float(self.beta1),
            "theta1": float(self.theta1),
            "beta3": float(self.beta3),
            "theta3": float(self.theta3),
            "delta": float(self.delta),
            "v0": -abs(float(self.v0)),
            "e_dry": float(self.e_dry),
            "buoyancy": BUOYANCY[self.buoyancy],
            "ca_max": float(self.ca_max) if self.ca_range == "clip" else math.inf,
        }

    def budget(self) -> float:
        """The energy-budget loss, Eqs. 6-8 [J] (``d_rup = 2 d`` unless set)."""
        liq = self.liquid
        return float(
            budget.budget_loss(
                liq.viscosity, liq.density, self.density, self.d, self.v0, self.delta, self.h_r, self.d_rup
            )
        )


def _bridge_work(p, stage_angle_theta, height):
    """``|integral_0^height F_c dh|`` in closed form (``1 - x/sqrt(1+x^2)`` integrates to
    ``x - sqrt(1+x^2)``)."""
    k = p["geometry"]
    length = math.sqrt(2.0 * max(p["V_b"], 0.0) / (k * math.pi * p["r"]))
    if length <= 0.0:
        return 0.0

    def prim(s):
        x = s / length
        return 1.0 / (x + math.sqrt(1.0 + x * x))

    amp = k * 2.0 * math.pi * p["gamma"] * p["r"] * abs(math.cos(stage_angle_theta))
    h0 = max(p["h_r"], fl.GAP_FLOOR)
    return amp * length * (prim(h0) - prim(height + h0))


def _drag_force(p, u, beta):
    return abs(float(fl.drag(0.0, u, p["r"], p["rho_f"], p["mu"], beta)))


def _meniscus_force(p):
    """Stage I's meniscus force F_s while falling [N] (:func:`impact.forces.surface_tension`; > 0 holds
    the sphere up when ``sin(beta1) sin(beta1 + theta1 - pi) > 0``)."""
    return float(fl.surface_tension(0.0, -1.0, p["r"], p["gamma"], p["beta1"], p["theta1"], -1.0))


def _buoyancy_force(p, beta):
    """Buoyancy of the cap immersed at ``beta`` [N] (:func:`impact.forces.buoyancy`)."""
    return float(fl.buoyancy(0.0, 0.0, p["r"], p["rho_f"], beta, p["g"]))


def _weight(p):
    """The particle's weight ``|F_g|`` [N] (:func:`impact.forces.gravity`)."""
    return -float(fl.gravity(0.0, 0.0, p["r"], p["rho_s"], p["g"]))


def work_bounds(scene: Scene) -> dict[str, float]:
    """An upper bound of ``|W|`` of every term over the whole impact [J].

    Every speed is bounded by ``u = sqrt(v0^2 + 2 g delta)`` (stage III only decelerates), stage III's
    path by ``h_rup(u)``; drag and lubrication are bounded as if each acted over its whole path; the
    added mass takes the fraction ``m_a/(m + m_a)`` of everything else.

    References
    ----------
    [paper] Eqs. 1-4 (the forces bounded here).
    """
    p = scene.params()
    m = scene.mass
    u = math.sqrt(scene.v0**2 + 2.0 * p["g"] * p["delta"])
    h3 = float(fl.rupture_distance(u, p["mu"], p["gamma"], p["theta3"], p["V_b"], p["ca_max"]))
    dl, hr = p["delta"], p["h_r"]
    if dl <= 0:
        return dict.fromkeys(WORK_TERMS, 0.0)
    mu, rho_f, r = p["mu"], p["rho_f"], p["r"]
    # Re_f < 1 (lubrication) needs |v| < c / sqrt(h), c = 2 mu / (rho_f sqrt(r)); so lubrication acts at
    # speed <= u only below h* = (c/u)^2 and at speed <= c/sqrt(h) above it, and buoyancy and drag act
    # only above h*
    c = 2.0 * mu / (rho_f * math.sqrt(r)) if rho_f > 0 else math.inf
    h_star = (c / u) ** 2 if u > 0 else math.inf

    def lub(path):
        hs = min(h_star, path)
        w = u * math.log((hs + hr) / max(hr, fl.GAP_FLOOR))
        if path > hs and math.isfinite(c):  # integral of c h^-1/2 / (h + h_r), closed form
            a = max(hr, fl.GAP_FLOOR)
            w += 2.0 * c / math.sqrt(a) * (math.atan(math.sqrt(path / a)) - math.atan(math.sqrt(hs / a)))
        return 6 * math.pi * mu * r**2 * w

    def above(path):
        return max(path - h_star, 0.0)

    def buoyant(path):  # buoyancy acts with the drag (the paper's choice), or along the whole path
        return path if p["buoyancy"] == BUOYANCY["always"] else above(path)

    b = {
        "gravity": _weight(p) * (dl + h3),
        "buoyancy": _buoyancy_force(p, p["beta1"]) * buoyant(dl)
        + _buoyancy_force(p, p["beta3"]) * buoyant(h3),
        "surface_tension": abs(_meniscus_force(p)) * dl,
        "bridge": _bridge_work(p, p["theta3"], h3),
        "drag": _drag_force(p, u, p["beta1"]) * above(dl) + _drag_force(p, u, p["beta3"]) * above(h3),
        "lubrication": lub(dl) + lub(h3),
    }
    ratio = max(float(fl.added_mass(p["r"], p["rho_f"], be)) for be in (p["beta1"], p["beta3"]))
    b["added_mass"] = ratio / (m + ratio) * sum(b.values())
    return b


def first_order(scene: Scene) -> dict[str, float]:
    """The full model's work integrals evaluated at constant speed per stage, closed form.

    Stage I at ``|v0|`` over ``delta``, stage III at ``e_dry |v1|`` over ``h_rup``; Re_f < 1 below
    ``h* = (2 mu / (rho_f u))^2 / r`` (lubrication), buoyancy and drag above. Returns the estimated
    ``v1, v3, de_wet`` and ``remainder``, a bound on the estimate's own error (twice the speed-dependent
    work times the relative speed change, per stage, plus the added mass), and ``stalls`` (1.0 when the
    estimate says the sphere does not come out).

    References
    ----------
    [paper] Eqs. 1-4 and 9 (the work integrals at constant speed, as the budget of [Gollwitzer 2012]
    does for lubrication alone).
    """
    p = scene.params()
    m = scene.mass
    mu, rho_f, r, hr = p["mu"], p["rho_f"], p["r"], max(p["h_r"], fl.GAP_FLOOR)

    def stage(u, beta, path, capillary):
        h_star = (2.0 * mu / (rho_f * u)) ** 2 / r if rho_f * u > 0 else math.inf
        hl = min(path, h_star)
        w_lub = -6 * math.pi * mu * r**2 * u * math.log((hl + hr) / hr)
        w_drag = -_drag_force(p, u, beta) * (path - hl)
        w_buoy = -_buoyancy_force(p, beta) * (path if p["buoyancy"] == BUOYANCY["always"] else path - hl)
        ma = float(fl.added_mass(r, rho_f, beta))
        return w_lub, w_drag, w_buoy, capillary, ma

    u0 = abs(scene.v0)
    ws = -_meniscus_force(p) * p["delta"]  # F_s over the fall through the film, h: delta -> 0
    l1, d1, b1, c1, ma1 = stage(u0, p["beta1"], p["delta"], ws)
    sum1 = l1 + d1 + b1 + c1 + _weight(p) * p["delta"]
    v1sq = u0**2 + 2 * sum1 / (m + ma1)
    out = {"stalls": 0.0}
    if v1sq <= 0:
        return {"v1": 0.0, "v3": 0.0, "de_wet": scene.e0, "remainder": math.inf, "stalls": 1.0}
    v1 = math.sqrt(v1sq)
    u2 = p["e_dry"] * v1
    h3 = float(fl.rupture_distance(u2, mu, p["gamma"], p["theta3"], p["V_b"], p["ca_max"])) if u2 > 0 else 0.0
    wc = -_bridge_work(p, p["theta3"], h3)
    l3, d3, b3, c3, ma3 = stage(u2, p["beta3"], h3, wc)
    sum3 = l3 + d3 - b3 + c3 - _weight(p) * h3  # buoyancy helps on the way up
    v3sq = u2**2 + 2 * sum3 / (m + ma3)
    if v3sq <= 0:
        out["stalls"] = 1.0
    v3 = math.sqrt(max(v3sq, 0.0))
    rel1 = abs(1 - v1 / u0)
    rel3 = abs(1 - v3 / u2) if u2 > 0 else 0.0
    remainder = 2 * (abs(l1) + abs(d1)) * rel1 + 2 * (abs(l3) + abs(d3)) * rel3
    remainder += 0.5 * ma1 * abs(u0**2 - v1sq) + 0.5 * ma3 * abs(u2**2 - v3sq)
    de_wet = 0.5 * m * (u0**2 - v3**2 - v1**2 + u2**2)
    out.update(v1=-v1, v3=v3, de_wet=de_wet, remainder=remainder)
    return out


def _holds(scene: Scene, dropped) -> bool:
    """Whether the meniscus force F_s can hold the sphere in the film (stage I static balance)."""
    p = scene.params()
    weight = _weight(p) if "gravity" not in dropped else 0.0
    buoy = _buoyancy_force(p, p["beta1"]) if "buoyancy" not in dropped else 0.0
    fs = _meniscus_force(p) if "surface_tension" not in dropped else 0.0
    return fs >= weight - buoy


@dataclass(frozen=True)
class Plan:
    """Which model a scene needs for a tolerance.

    ``model`` is ``"budget"`` (Eqs. 6-8), ``"ode"`` (stages I-III with ``terms``) or ``"full"``.
    """

    model: str
    terms: tuple[str, ...]
    dropped: tuple[str, ...]
    tol: float | None
    bounds: dict[str, float]
    budget_error_estimate: float
    reason: str


def plan(scene: Scene, tol: float | None) -> Plan:
    """Decide the model and the force terms a scene needs for ``tol`` (fraction of E0)."""
    if tol is None or tol <= 0:
        return Plan("full", WORK_TERMS, (), tol, {}, math.nan, "no tolerance asked: the full model")
    e0 = scene.e0
    bounds = work_bounds(scene)
    fo = first_order(scene)
    de_b = scene.budget()
    est = abs(de_b - fo["de_wet"]) + fo["remainder"]
    if scene.delta > 0 and not fo["stalls"] and est <= tol * e0:
        return Plan(
            "budget", (), WORK_TERMS, tol, bounds, est / e0,
            f"energy budget within tolerance (estimated error {est / e0:.2g} E0 <= {tol:g} E0)",
        )  # fmt: skip
    dropped: list[str] = []
    total = 0.0
    for name in sorted(bounds, key=bounds.get):
        if total + bounds[name] <= 0.5 * tol * e0:
            total += bounds[name]
            dropped.append(name)
    # a small work can still decide whether the meniscus holds the sphere (stall against creep):
    # keep the static forces of stage I whenever dropping some of them flips that balance
    statics = ("gravity", "buoyancy", "surface_tension")
    if any(k in dropped for k in statics) and _holds(scene, ()) != _holds(scene, dropped):
        dropped = [k for k in dropped if k not in statics]
        total = sum(bounds[k] for k in dropped)
    kept = tuple(k for k in WORK_TERMS if k not in dropped)
    reason = f"budget error estimate {est / e0:.2g} E0 > {tol:g} E0; " + (
        f"dropped {', '.join(dropped)} (bounded work {total / e0:.2g} E0)" if dropped else "all terms kept"
    )
    return Plan("ode", kept, tuple(dropped), tol, bounds, est / e0, reason)


@dataclass
class Result:
    """What :func:`solve` returns (SI; velocities signed, up positive).

    Beside the velocities and energies: ``options`` (the scene's model options,
    :attr:`Scene.options`), ``warnings`` (e.g. a capillary number beyond the rupture correlation's
    range), ``message`` (the reason of an outcome that is not physical), ``h3`` and ``ca3`` (the gap at
    the end of stage III and the capillary number it starts with, :class:`impact.chain.ImpactResult`).
    """

    v0: float
    v1: float
    v2: float
    v3: float
    de_wet: float
    de_wet_paper: float
    de_dissipated: float
    de_budget: float
    e_wet: float
    stokes: float
    outcome: str
    terms: tuple[str, ...]
    nfev: int
    e0: float
    works: dict[str, float]
    closure: float
    model: str
    dropped: tuple[str, ...]
    reason: str
    method: str
    rtol: float
    seconds: float
    detail: ImpactResult | None = field(default=None, repr=False)
    h3: float = math.nan
    ca3: float = math.nan
    message: str = ""
    options: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the ``impact simulate --json`` keys first)."""
        d = asdict(self)
        d.pop("detail")
        d["terms"] = list(self.terms)
        d["dropped"] = list(self.dropped)
        d["closure_rel"] = self.closure / self.e0 if self.e0 > 0 else 0.0
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def ca_warnings(scene: Scene, ca3: float) -> list[str]:
    """The warning of a result whose stage III starts beyond the rupture correlation's range (with the
    policy ``ca_range = "warn"``; ``"clip"`` has clipped it and says so in the options)."""
    if scene.ca_range != "warn" or not ca3 > scene.ca_max:
        return []
    return [f"Ca = {ca3:.3g} at the start of stage III is beyond the rupture correlation's range "
            f"(Ca <= {scene.ca_max:g}): used as printed; ca_range='clip' clips it"]  # fmt: skip


def _default_rtol(tol: float | None) -> float:
    return 1e-8 if tol is None else float(min(1e-4, max(1e-12, 1e-2 * tol)))


#: The integrator :func:`solve` (and ``impact simulate``) use by default: LSODA switches to a stiff
#: method on viscous creeping impacts, where RK45 needs about 15 times more evaluations.
DEFAULT_METHOD = "LSODA"


def solve(
    scene: Scene,
    tol: float | None = None,
    *,
    method: str = DEFAULT_METHOD,
    rtol: float | None = None,
    max_steps: int = MAX_STEPS,
    history: bool = False,
) -> Result:
    """Simulate ``scene`` with the model :func:`plan` picks for ``tol`` (``None``: the full model).

    ``rtol`` of the integrator defaults to ``1e-2 tol`` (clipped to [1e-12, 1e-4]; 1e-8 without
    ``tol``): the integration error then stays two decades below ``tol`` (validated on random
    scenes, ``workflows/validate_scene_choice.py``).

    The default method is LSODA: it switches to a stiff method by itself, which the slow, viscous,
    creeping cases need (RK45 takes 15 times more evaluations there; it is the baseline of
    :mod:`impact.bench`, not the default).
    """
    t_start = time.perf_counter()
    pl = plan(scene, tol)
    rtol = _default_rtol(tol) if rtol is None else rtol
    de_budget = scene.budget()
    m, e0 = scene.mass, scene.e0
    v0 = -abs(scene.v0)
    p = scene.params()
    if pl.model == "budget":
        v2 = scene.e_dry * abs(v0)
        v3 = math.sqrt(max(v2**2 - 2 * de_budget / m, 0.0))
        ca3 = float(fl.capillary_number(v2, p["mu"], p["gamma"]))
        # the budget has no stage I speed change (v1 = v0); the energies by ImpactResult's formulas
        ends = SimpleNamespace(mass=m, v0=v0, v1=v0, v2=v2, v3=v3)
        de_wet, de_wet_paper = ImpactResult.de_wet.fget(ends), ImpactResult.de_wet_paper.fget(ends)
        return Result(
            v0, v0, v2, v3, de_wet, de_wet_paper, de_budget, de_budget,
            ImpactResult.e_wet.fget(ends), scene.stokes, "rebound" if v3 > 0 else "captured", (), 0, e0,
            dict.fromkeys(WORK_TERMS, math.nan), 0.0, "budget", pl.dropped, pl.reason, "closed form", 0.0,
            time.perf_counter() - t_start, None, math.nan, ca3, "", scene.options, ca_warnings(scene, ca3),
        )  # fmt: skip
    res = simulate(p, method=method, rtol=rtol, max_steps=max_steps, terms=pl.terms, history=history)
    return Result(
        res.v0, res.v1, res.v2, res.v3, res.de_wet, res.de_wet_paper, res.de_dissipated, de_budget, res.e_wet,
        scene.stokes, res.outcome, pl.terms, res.nfev, e0, res.works, res.closure, pl.model, pl.dropped,
        pl.reason, method, rtol, time.perf_counter() - t_start, res, res.h3, res.ca3, res.message,
        scene.options, ca_warnings(scene, res.ca3),
    )  # fmt: skip


def reference_solve(scene: Scene) -> Result:
    """The full model solved tightly, the reference :func:`plan`'s choices are validated against:
    DOP853 at rtol 1e-10 (at most 20 000 steps), Radau at rtol 1e-10 where DOP853 does not reach a
    physical outcome (a stiff, creeping impact)."""
    ref = solve(scene, method="DOP853", rtol=1e-10, max_steps=20_000)
    if ref.outcome not in ("rebound", "captured", "stalled"):
        ref = solve(scene, method="Radau", rtol=1e-10)
    return ref


def random_scenes(n: int, seed: int = 0) -> list[tuple[Scene, float]]:
    """``n`` random scenes with a random tolerance each, for validating :func:`plan` (and for
    benchmarks): liquid M5, M50 or water; glass bead of d in [0.5, 10] mm; delta in [10 um, 2 mm]
    (5 % dry); v0 in [0.05, 5] m/s; h_r in [0.1, 20] um (all log-uniform); e_dry in [0.5, 1];
    tol in {1e-3, 1e-2, 3e-2, 1e-1}."""
    rng = np.random.default_rng(seed)

    def logu(lo, hi):
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    out = []
    for _ in range(n):
        scene = Scene.make(
            str(rng.choice(["M5", "M50", "water"])),
            d=logu(0.5e-3, 10e-3),
            delta=0.0 if rng.uniform() < 0.05 else logu(10e-6, 2e-3),
            v0=logu(0.05, 5.0),
            h_r=logu(0.1e-6, 20e-6),
            e_dry=float(rng.uniform(0.5, 1.0)),
        )
        out.append((scene, float(rng.choice([1e-3, 1e-2, 3e-2, 1e-1]))))
    return out


def choice_error(chosen: Result, full: Result) -> float:
    """Error of a chosen model against the full one, as a fraction of E0: the larger of the errors of
    dE_wet and of the rebound energy ``m v3^2 / 2``."""
    m = 2 * full.e0 / max(full.v0**2, fl.TINY)
    de = abs(chosen.de_wet - full.de_wet)
    dk = 0.5 * m * abs(chosen.v3**2 - full.v3**2)
    return max(de, dk) / full.e0 if full.e0 > 0 else 0.0
