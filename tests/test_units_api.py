"""Units at the Python API: every public function that takes a physical quantity accepts a number in SI,
a string with units or a pint Quantity (:func:`afmpipe.core.units.as_si`, the manifest's parser), and
rejects a wrong dimension with the command line's message (parameter, value, expected unit)."""

from __future__ import annotations

import json
import math

import numpy as np
import pint
import pytest

from afmpipe.core import materials
from afmpipe.core.errors import AfmpipeError, MetadataError
from afmpipe.core.units import as_si, registry
from afmpipe.humidity import (
    fit_rh_law,
    kelvin_critical_rh,
    kelvin_radius,
    roughness_for_critical_rh,
    saturation_force,
)

#: A registry that is not afmpipe's: a notebook's own (pint refuses to mix registries by itself).
OTHER = pint.UnitRegistry()
OURS = registry()


def three(si: float, text: str, unit: str, magnitude: float):
    """The three forms of one quantity: SI float, string, Quantity of our and of another registry."""
    return [si, text, OURS.Quantity(magnitude, unit), OTHER.Quantity(magnitude, unit)]


# ----------------------------------------------------------------------------------------- the helper
@pytest.mark.parametrize(
    ("value", "unit", "expected"),
    [
        ("2.98 nm", "length", 2.98e-9),
        ("15.52 µm", "m", 15.52e-6),
        ("20 degC", "K", 293.15),
        ("68 degF", "temperature", 293.15),  # (68 - 32) * 5/9 + 273.15, by hand
        ("73 mN/m", "surface_tension", 0.073),
        ("120 deg", "angle", 2 * math.pi / 3),
        ("48 mPa*s", "viscosity", 0.048),
        ("18 cm^3/mol", "molar_volume", 18e-6),
        (OTHER.Quantity(3.0, "mm"), "m", 3e-3),
        (OURS.Quantity(25.0, "degC"), "K", 298.15),
        (7, "m", 7.0),
        (np.float64(2.5), "m", 2.5),
    ],
)
def test_as_si_converts_to_si(value, unit, expected):
    assert as_si(value, unit, "x") == pytest.approx(expected, rel=1e-12)


def test_as_si_passes_arrays_and_none_and_converts_array_quantities():
    a = np.array([1.0, 2.0])
    assert as_si(a, "m", "x") is a
    assert as_si(None, "m", "x") is None
    np.testing.assert_allclose(as_si(OTHER.Quantity(a, "nm"), "m", "x"), a * 1e-9)


@pytest.mark.parametrize("bad", ["3 s", OTHER.Quantity(3.0, "s"), OURS.Quantity(3.0, "N")])
def test_wrong_dimension_names_parameter_value_and_unit(bad):
    with pytest.raises(MetadataError) as info:
        as_si(bad, "m", "roughness")
    text = str(info.value)
    assert text.startswith("roughness: ")
    assert "3" in text and "is not convertible to m" in text


def test_the_python_api_error_is_the_command_lines():
    """The same words as ``--roughness "3 s"`` on the command line, only the name differs."""
    from afmpipe.cli._options import quantity

    with pytest.raises(MetadataError) as cli:
        quantity("3 s", "m", "--roughness")
    with pytest.raises(MetadataError) as api:
        as_si("3 s", "m", "roughness")
    assert type(cli.value) is type(api.value)
    assert str(cli.value).removeprefix("--roughness: ") == str(api.value).removeprefix("roughness: ")


@pytest.mark.parametrize("bad", [[1.0], {"a": 1}, True, "not a number"])
def test_not_a_quantity_is_refused_with_the_name(bad):
    with pytest.raises(MetadataError, match="^rh_step: "):
        as_si(bad, "percent", "rh_step")


# ------------------------------------------------------------------------------------ the Kelvin helpers
WATER = materials.liquid("water")
GAMMA = three(WATER.surface_tension, f"{WATER.surface_tension * 1e3!r} mN/m", "mN/m",
              WATER.surface_tension * 1e3)
VM = three(WATER.molar_volume, f"{WATER.molar_volume * 1e6!r} cm^3/mol", "cm^3/mol", WATER.molar_volume * 1e6)
TEMP = three(293.15, "20 degC", "degC", 20.0)
ROUGH = three(2.98e-9, "2.98 nm", "nm", 2.98)


@pytest.mark.parametrize("form", range(4))
def test_kelvin_critical_rh_in_every_form(form):
    got = kelvin_critical_rh(ROUGH[form], GAMMA[form], VM[form], TEMP[form])
    assert got == pytest.approx(kelvin_critical_rh(2.98e-9, WATER.surface_tension, WATER.molar_volume,
                                                   293.15), rel=1e-12)
    assert round(got, 1) == 69.6  # SPEC section 9


@pytest.mark.parametrize("form", range(4))
def test_kelvin_radius_and_its_inverse_in_every_form(form):
    rh_forms = [60.0, "60 percent", OURS.Quantity(0.6, ""), OTHER.Quantity(60.0, "percent")]
    r = kelvin_radius(rh_forms[form], GAMMA[form], VM[form], TEMP[form])
    # independent: 2 gamma V_m / (R T ln 0.6), written out here
    expected = 2 * WATER.surface_tension * WATER.molar_volume / (8.314462618 * 293.15 * math.log(0.6))
    assert r == pytest.approx(expected, rel=1e-9)
    back = roughness_for_critical_rh(rh_forms[form], GAMMA[form], VM[form], TEMP[form])
    assert float(back) == pytest.approx(-expected, rel=1e-9)


@pytest.mark.parametrize("form", range(4))
def test_saturation_force_in_every_form(form):
    d = three(15.52e-6, "15.52 um", "um", 15.52)[form]
    g = three(0.073, "73 mN/m", "mN/m", 73.0)[form]
    angle = three(0.0, "0 deg", "deg", 0.0)[form]
    assert saturation_force(d, g, contact_angle=angle) == pytest.approx(math.pi * 0.073 * 15.52e-6, rel=1e-12)


def test_kelvin_helper_refuses_a_wrong_dimension():
    with pytest.raises(MetadataError, match=r"^roughness: '2.98 s' is not convertible to m"):
        kelvin_critical_rh("2.98 s", WATER.surface_tension, WATER.molar_volume, 293.15)
    with pytest.raises(MetadataError, match="^diameter: "):
        saturation_force("15 N", 0.073)


# ---------------------------------------------------------------------------------------- fit_rh_law
def _curves():
    """Plateaus of a two-regime law with scatter (enough for the physical model)."""
    rng = np.random.default_rng(3)
    levels = np.array([5.0, 15, 25, 35, 45, 55, 65, 72, 78, 85])
    rh = np.repeat(levels, 12) + rng.normal(0, 0.2, levels.size * 12)
    f = 2e-7 + 1e-9 * rh + np.where(rh > 70, 3e-6 * (rh - 70) / 15, 0.0)
    f = f * np.exp(rng.normal(0, 0.03, rh.size))
    plateau = np.repeat(np.arange(levels.size), 12)
    return dict(rh=rh, f_crit=f, f_crit_err=np.full(rh.size, 1e-8), plateau=plateau)


@pytest.mark.parametrize("form", range(1, 4))
def test_fit_rh_law_same_result_in_every_form(form):
    data = _curves()
    kw = dict(n_boot=20, seed=1, model="physical")
    ref = fit_rh_law(**data, temperature=293.15, roughness=2.98e-9, diameter=15.52e-6, f_sat=3.5e-6,
                     contact_angle=0.0, **kw)
    got = fit_rh_law(
        **data, temperature=TEMP[form], roughness=ROUGH[form],
        diameter=three(15.52e-6, "15.52 um", "um", 15.52)[form],
        f_sat=three(3.5e-6, "3.5 uN", "uN", 3.5)[form],
        contact_angle=three(0.0, "0 rad", "rad", 0.0)[form], **kw,
    )
    a, b = ref.to_dataset(), got.to_dataset()
    for name in ("rh_c_kelvin", "f_sat_pi_gamma_d", "rh_c_fit", "f_sat"):
        assert float(b[name]) == pytest.approx(float(a[name]), rel=1e-9), name
    at = a.attrs  # the Kelvin RH from the fit's own liquid, through the SI-only formula
    gamma_vm = at["surface_tension_N_per_m"] * at["molar_volume_m3_per_mol"]
    expected = 100 * math.exp(-2 * gamma_vm / (8.314462618 * 293.15 * 2.98e-9))
    assert float(b["rh_c_kelvin"]) == pytest.approx(expected)
    assert float(b["f_sat"]) == pytest.approx(3.5e-6, rel=1e-12)  # held fixed at the given force


def test_fit_rh_law_roughness_string_from_the_issue():
    """The issue's line: ``fit_rh_law(curves, roughness="2.98 nm")`` used to fail with a TypeError."""
    got = fit_rh_law(_curves(), roughness="2.98 nm", n_boot=10)
    assert float(got.to_dataset()["rh_c_kelvin"]) == pytest.approx(69.6, abs=0.3)  # at the curves' T


def test_fit_rh_law_refuses_a_wrong_dimension_before_fitting():
    with pytest.raises(MetadataError, match="^roughness: '2.98 N' is not convertible to m"):
        fit_rh_law(_curves(), roughness="2.98 N")
    with pytest.raises(MetadataError, match="^f_sat: "):
        fit_rh_law(_curves(), f_sat="3 m")


# ------------------------------------------------------------------------------------------ materials
@pytest.mark.parametrize("t", ["20 degC", OURS.Quantity(20, "degC"), OTHER.Quantity(293.15, "K"), "68 degF"])
def test_water_at_every_form(t):
    got, ref = materials.water_at(t), materials.water_at(293.15)
    for name in ("density", "surface_tension", "viscosity", "molar_volume", "temperature"):
        assert getattr(got, name) == pytest.approx(getattr(ref, name), rel=1e-12), name
    assert materials.water_viscosity(t, "998.16 kg/m^3") == pytest.approx(materials.water_viscosity(293.15,
                                                                                                    998.16))


def test_liquid_with_values_converts_and_refuses():
    w = materials.liquid("water")
    assert w.with_values(surface_tension="72 mN/m").surface_tension == pytest.approx(0.072)
    assert w.with_values(surface_tension=OTHER.Quantity(72, "mN/m")).surface_tension == pytest.approx(0.072)
    with pytest.raises(MetadataError, match="^surface_tension: "):
        w.with_values(surface_tension="72 mN")
    with pytest.raises(MetadataError, match="^temperature: "):
        materials.water_at("20 m")


# ---------------------------------------------------------------------------------------------- synth
def test_session_spec_every_form():
    from afmpipe.synth import SessionSpec

    ref = SessionSpec(roughness=2.98e-9, diameter=15.52e-6, temperature=293.15, spring_constant=40.0)
    for r, d, t, k in zip(ROUGH[1:], three(15.52e-6, "15.52 um", "um", 15.52)[1:], TEMP[1:],
                          three(40.0, "40 N/m", "N/m", 40.0)[1:], strict=True):
        assert SessionSpec(roughness=r, diameter=d, temperature=t, spring_constant=k) == ref
    with pytest.raises(MetadataError, match="^diameter: "):
        SessionSpec(diameter="15 s")


def test_generate_session_with_units_writes_the_same_files(tmp_path):
    from afmpipe.synth import generate_session

    small = dict(n_curves=20, setpoints=(10.0, 80.0), n_samples=60)
    generate_session(tmp_path / "si", roughness=2.98e-9, ramp_time=0.5, **small)
    generate_session(tmp_path / "units", roughness="2.98 nm", ramp_time=OTHER.Quantity(500, "ms"), **small)
    truth = [json.loads((tmp_path / s / "truth.json").read_text()) for s in ("si", "units")]
    assert truth[0] == truth[1]
    files = sorted(p.name for p in (tmp_path / "si" / "curves").iterdir())
    def same(f):
        return (tmp_path / "si/curves" / f).read_bytes() == (tmp_path / "units/curves" / f).read_bytes()

    assert files and all(same(f) for f in files)


# --------------------------------------------------------------------------------------------- impact
def test_scene_every_form():
    from impact import Scene

    ref = Scene.make("M5", d=5.5e-3, delta=0.5e-3, v0=1.0, beta1=math.radians(120), h_r=5e-6, gamma=0.0192)
    forms = [
        dict(d="5.5 mm", delta="500 um", v0="1 m/s", beta1="120 deg", h_r="5 um", gamma="19.2 mN/m"),
        dict(d=OURS.Quantity(5.5, "mm"), delta=OURS.Quantity(0.5, "mm"), v0=OURS.Quantity(100, "cm/s"),
             beta1=OURS.Quantity(120, "deg"), h_r=OURS.Quantity(5, "um"), gamma=OURS.Quantity(19.2, "mN/m")),
        dict(d=OTHER.Quantity(5.5, "mm"), delta=OTHER.Quantity(0.5, "mm"), v0=OTHER.Quantity(3.6, "km/h"),
             beta1=OTHER.Quantity(120, "deg"), h_r=OTHER.Quantity(5, "um"),
             gamma=OTHER.Quantity(19.2, "mN/m")),
    ]
    for kw in forms:
        s = Scene.make("M5", **kw)
        for name in ("d", "delta", "v0", "beta1", "h_r"):
            assert getattr(s, name) == pytest.approx(getattr(ref, name), rel=1e-12), name
        assert s.liquid.surface_tension == pytest.approx(ref.liquid.surface_tension, rel=1e-12)
    assert Scene(d="5.5 mm").d == pytest.approx(5.5e-3)


def test_solve_of_a_scene_with_units_is_the_si_one():
    from impact import Scene, solve

    a = solve(Scene.make("M50", delta=0.5e-3, v0=1.0), tol=1e-2)
    b = solve(Scene.make("M50", delta="0.5 mm", v0=OTHER.Quantity(1.0, "m/s")), tol=1e-2)
    assert b.v3 == a.v3 and b.de_wet == a.de_wet


def test_scene_refuses_a_wrong_dimension_with_the_name():
    from impact import Scene

    with pytest.raises(AfmpipeError, match=r"^v0: '1 m' is not convertible to m/s"):
        Scene.make("M5", v0="1 m")
    with pytest.raises(AfmpipeError, match="^gamma: "):
        Scene.make("M5", gamma="19 mPa*s")


def test_physical_law_every_form():
    from afmpipe.humidity import physical_law

    w = WATER
    rh = np.array([10.0, 60.0, 75.0, 90.0])
    ref = physical_law(rh, 2e-7, 1e-9, 3.5e-6, 2.98e-9, w.surface_tension, w.molar_volume, 293.15)
    got = physical_law(rh, "200 nN", "1 nN/percent", OTHER.Quantity(3.5, "uN"), "2.98 nm", GAMMA[1], VM[2],
                       "20 degC")
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    assert ref[-1] > ref[0]  # above the critical RH the capillary term is on: not vacuous


# ------------------------------------------------------------------------------------ the docstrings
def _public_functions():
    from afmpipe.humidity import physical_law
    from afmpipe.synth import SessionSpec, generate_session
    from impact import Scene

    return [kelvin_radius, kelvin_critical_rh, roughness_for_critical_rh, saturation_force, fit_rh_law,
            physical_law, materials.water_at, materials.water_surface_tension, materials.water_density,
            materials.water_viscosity, materials.Liquid.with_values, SessionSpec, generate_session, Scene,
            Scene.make]


@pytest.mark.parametrize("func", _public_functions(), ids=lambda f: f.__qualname__)
def test_each_docstring_says_what_it_accepts(func):
    text = " ".join((func.__doc__ or "").split())
    assert "a number in SI, a string with units or a pint Quantity" in text
