"""The Kelvin test across sessions on a synthetic study with known truth: several roughnesses,
temperatures and probe diameters, one session with no data above its critical RH. The critical RH is
recovered within its interval for every session that has one; the Kelvin predictions are checked
against a closed form written here (not the package's function); the factor 2 is told from its absence;
the study report and the store group are written and the rest of the store is left as it was."""

from __future__ import annotations

import math

import numpy as np
import pytest

import afmpipe
from afmpipe.cli import main
from afmpipe.core.store import STUDY_GROUP, group_paths, read_group, session_groups
from afmpipe.pipeline import run
from afmpipe.synth import STUDY_SESSIONS, generate_study

#: The molar gas constant, CODATA 2018 (exact since the 2019 SI), typed here for the closed form.
R_GAS = 8.314462618
SMALL = {"n_curves": 60, "n_samples": 150}


@pytest.fixture(scope="module")
def study_store(tmp_path_factory):
    """The synthetic study of :data:`afmpipe.synth.STUDY_SESSIONS`, each session run into one store
    (the fits take the generator's water: the paper's constant 73 mN/m at every T)."""
    base = tmp_path_factory.mktemp("study")
    truths = generate_study(base / "raw", **SMALL)
    store = base / "study.nc"
    for name in truths:
        run(base / "raw" / name, store, report=False, progress=False,
            fit_options={"liquid_properties": "paper", "n_boot": 100})
    return store, truths


@pytest.fixture(scope="module")
def result(study_store, tmp_path_factory):
    store, _ = study_store
    return afmpipe.study(store, tmp_path_factory.mktemp("study_report"))


def _row(ds, name):
    i = ds["session"].values.astype(str).tolist().index(name)
    return {k: ds[k].values[i] for k in ds.data_vars}


def _closed_form(rq, t, gamma, vm, k):
    return 100.0 * math.exp(-k * gamma * vm / (R_GAS * t * rq))


def test_the_study_holds_every_session(result, study_store):
    _, truths = study_store
    assert sorted(result.table["session"].values.astype(str)) == sorted(truths)


def test_rh_c_recovered_within_its_interval_for_every_session(result, study_store):
    _, truths = study_store
    for name, truth in truths.items():
        r = _row(result.table, name)
        if max(STUDY_SESSIONS[name].get("setpoints", [85.0])) < truth.rh_c_kelvin:
            continue  # the session without data above its critical RH: below
        assert np.isfinite(r["rh_c_fit"]), name
        assert r["rh_c_ci_low"] <= truth.rh_c_kelvin <= r["rh_c_ci_high"], (name, truth.rh_c_kelvin, r)
        assert r["verdict_factor2"] == "consistent", (name, r["verdict_factor2"])
        # the data tell the spherical meniscus from the cylindrical one
        assert r["verdict_no_factor2"] != "consistent", name


def test_a_session_with_no_data_above_its_critical_rh(result, study_store):
    _, truths = study_store
    r = _row(result.table, "glass-3nm-dry")
    assert not np.isfinite(r["rh_c_fit"])
    assert r["rh_max_used"] <= 60.5 < truths["glass-3nm-dry"].rh_c_kelvin
    assert str(r["verdict_factor2"]).startswith("no critical RH in the data")
    assert "consistent with a prediction above it" in str(r["verdict_factor2"])


def test_kelvin_predictions_against_a_closed_form(result, study_store):
    store, truths = study_store
    err = float(result.table.attrs["roughness_rel_err"])
    for name, truth in truths.items():
        r = _row(result.table, name)
        law = read_group(store, session_groups(name)["rh_law"])
        gamma, vm = law.attrs["surface_tension_N_per_m"], law.attrs["molar_volume_m3_per_mol"]
        rq, t = truth.parameters["roughness"], truth.parameters["temperature"]
        assert r["roughness_rms"] == pytest.approx(rq, rel=1e-12)
        assert r["temperature"] == pytest.approx(t, abs=1e-9)
        for menisc, k in (("factor2", 2.0), ("no_factor2", 1.0)):
            assert r[f"rh_c_kelvin_{menisc}"] == pytest.approx(_closed_form(rq, t, gamma, vm, k), abs=1e-9)
            lo = _closed_form(rq * (1 - err), float(r["temperature_low"]), gamma, vm, k)
            hi = _closed_form(rq * (1 + err), float(r["temperature_high"]), gamma, vm, k)
            assert r[f"rh_c_kelvin_{menisc}_low"] == pytest.approx(lo, abs=1e-9)
            assert r[f"rh_c_kelvin_{menisc}_high"] == pytest.approx(hi, abs=1e-9)
            assert lo < r[f"rh_c_kelvin_{menisc}"] < hi
        # the generator's truth is the same closed form at its own values
        assert _closed_form(rq, t, gamma, vm, 2.0) == pytest.approx(truth.rh_c_kelvin, abs=1e-6)
    # the temperature band is the measured one: the 30 degC session's lies around 303 K
    hot = _row(result.table, "glass-3nm-30C")
    assert 300.0 < hot["temperature_low"] <= 303.15 <= hot["temperature_high"] < 306.0


def test_saturation_force_per_diameter(result, study_store):
    _, truths = study_store
    rows = {name: _row(result.table, name) for name in truths}
    for name, r in rows.items():
        d = truths[name].parameters["diameter"]
        gamma = float(r["surface_tension"])
        assert r["probe_diameter"] == pytest.approx(d, rel=1e-12)
        assert r["f_sat_pi_gamma_d"] == pytest.approx(math.pi * gamma * d, rel=1e-12)
        assert r["f_sat_4_pi_gamma_r"] == pytest.approx(2 * math.pi * gamma * d, rel=1e-12)
    # the fitted saturation force grows with the probe (10, 15.52, 20 um), near pi gamma d
    fitted = sorted((float(r["probe_diameter"]), float(r["f_sat"])) for r in rows.values()
                    if np.isfinite(r["f_sat"]))
    pairs = zip(fitted, fitted[1:], strict=False)
    assert len(fitted) >= 3 and all(a[1] < b[1] for a, b in pairs if a[0] < b[0])
    for name, r in rows.items():
        if np.isfinite(r["f_sat"]):
            assert 0.7 < r["f_sat"] / r["f_sat_pi_gamma_d"] < 1.3, name


def test_the_group_the_report_and_the_rest_of_the_store(result, study_store):
    store, truths = study_store
    assert STUDY_GROUP in group_paths(store)
    stored = read_group(store, STUDY_GROUP)
    np.testing.assert_array_equal(stored["rh_c_fit"].values, result.table["rh_c_fit"].values)
    assert stored["rh_c_kelvin_factor2"].attrs["units"] == "percent"
    assert result.html.is_file() and "The Kelvin test" in result.html.read_text()
    for png in result.figures:
        assert png.stat().st_size > 10_000
    for name in truths:
        assert name in result.html.read_text()
    # the study sees the sessions as run; it refits nothing and leaves their groups alone
    for name in truths:
        law = read_group(store, session_groups(name)["rh_law"])
        assert float(law["rh_c_fit"]) == pytest.approx(float(_row(stored, name)["rh_c_fit"]), nan_ok=True)


def test_cli_study(study_store, tmp_path, capsys):
    store, _ = study_store
    assert main(["study", str(store), "--out", str(tmp_path / "s"), "--no-write"]) == 0
    out = capsys.readouterr().out
    assert "glass-2nm-20C" in out and "consistent" in out and "study report:" in out
    assert (tmp_path / "s" / "rhc_vs_roughness.png").is_file()
    assert main(["study", str(store), "--roughness-uncertainty", "2"]) == 2
    assert "--roughness-uncertainty" in capsys.readouterr().err


def test_a_store_without_sessions_is_a_clear_error(tmp_path):
    import xarray as xr

    from afmpipe.core.errors import StoreError
    from afmpipe.core.store import impact_group, write_group

    store = tmp_path / "s.nc"
    write_group(store, impact_group("a"), xr.Dataset({"x": ("i", np.arange(3.0))}))
    with pytest.raises(StoreError, match="no quasi-static session"):
        afmpipe.study(store, tmp_path / "r")
