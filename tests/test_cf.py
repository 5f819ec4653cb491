"""The store is CF-1.10 clean: checked with independent readers (cf_xarray, pint-xarray) on a real
``afmpipe run`` store of a generated session, and on an impact sweep written beside it."""

from __future__ import annotations

import re
import shutil

import numpy as np
import pytest
import xarray as xr

cf_xarray = pytest.importorskip("cf_xarray")
pint_xarray = pytest.importorskip("pint_xarray")

from afmpipe.core import cf  # noqa: E402
from afmpipe.core.store import session_groups, software_version, write_group  # noqa: E402


@pytest.fixture(scope="module")
def store(fit_store, tmp_path_factory):
    """A copy of the run store (the fixture is shared read-only) with a small impact sweep added."""
    from impact.sweep import sweep, write_sweep

    path = tmp_path_factory.mktemp("cf") / "store.nc"
    shutil.copy(fit_store, path)
    write_sweep(path, "tiny", sweep(v0=[0.5, 1.0], delta=[2e-4], liquid=["M5"], chunk=10))
    return path


@pytest.fixture(scope="module")
def tree(store):
    with xr.open_datatree(store) as t:
        return t.load()


@pytest.fixture(scope="module")
def raw(store):
    """The tree as on disk (nothing decoded): units of times are there, as CF wants them."""
    with xr.open_datatree(store, decode_cf=False) as t:
        return t.load()


def _g(tree, part: str) -> str:
    """The group path of ``part`` of the store's one session (the run wrote one)."""
    (name,) = [n for n, node in tree["quasi_static"].children.items() if "curves" in node.children]
    return session_groups(name)[part]


def _groups(tree):
    return [n.path for n in tree.subtree if n.path != "/" and n.to_dataset(inherit=False).variables]


# ------------------------------------------------------------------------------------------- the root
def test_root_conventions_and_one_history_line_per_write(tree, store):
    assert tree.attrs["Conventions"] == "CF-1.10"
    lines = tree.attrs["history"].splitlines()
    assert len(lines) == 2  # the run's one write, then the sweep's
    stamp = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ"
    assert re.fullmatch(rf"{stamp} afmpipe {re.escape(software_version())}: Python API: wrote .*", lines[0])
    assert _g(tree, "curves") in lines[0] and _g(tree, "rh_law") in lines[0]
    assert lines[1].endswith("wrote /impact/tiny")


def test_history_names_the_command_line(monkeypatch):
    monkeypatch.setattr("sys.argv", ["/x/.venv/bin/afmpipe", "fit", "--store", "s.nc"])
    assert cf.history_line(["/quasi_static/rh_law"]).endswith(
        f"afmpipe {software_version()}: afmpipe fit --store s.nc: wrote /quasi_static/rh_law")


def test_history_appends_and_keeps_other_groups(store, tmp_path):
    path = tmp_path / "s.nc"
    shutil.copy(store, path)
    before = xr.open_datatree(path, decode_cf=False).load()
    write_group(path, _g(before, "warnings"), xr.Dataset({"message": ("warning", ["w"])}))
    after = xr.open_datatree(path, decode_cf=False).load()
    assert after.attrs["history"].startswith(before.attrs["history"] + "\n")
    assert len(after.attrs["history"].splitlines()) == 3
    curves = _g(before, "curves")
    xr.testing.assert_identical(after[curves].to_dataset(), before[curves].to_dataset())


# ------------------------------------------------------------------------------------ every variable
def test_every_variable_has_long_name_and_units(raw):
    missing = []
    for g in _groups(raw):
        for name, var in raw[g].to_dataset(inherit=False).variables.items():
            if "long_name" not in var.attrs or "units" not in var.attrs:
                missing.append(f"{g}:{name}")
    assert missing == []


def test_every_stored_variable_is_in_the_table(raw):
    """The table is complete, so the documentation's store schema (generated from it) is too."""
    absent = []
    for g in _groups(raw):
        table = cf.VARIABLES[cf.group_kind(g)]
        for name in raw[g].to_dataset(inherit=False).variables:
            if cf._table_entry(table, name) is None:
                absent.append(f"{g}:{name}")
    assert absent == []


def test_strings_and_flags_have_unit_one_and_times_their_encoding(raw, tree):
    c = raw[_g(raw, "curves")]
    assert c["file"].attrs["units"] == "1" and c["excluded_reason"].attrs["units"] == "1"
    assert c["quality"].attrs["units"] == "1" and "flag_masks" in c["quality"].attrs
    assert c["time"].attrs["units"].startswith("nanoseconds since 1970-01-01")
    assert tree[_g(tree, "curves")]["time"].dtype.kind == "M"  # decoded as times


# --------------------------------------------------------------------------------- cf_xarray finds it
@pytest.mark.parametrize("group", ["curves", "rh_log"])
def test_standard_names_found_by_cf_xarray(tree, group):
    ds = tree[_g(tree, group)].to_dataset()
    assert ds.cf["relative_humidity"].name == "rh"
    assert ds.cf["air_temperature"].name == "temperature"
    assert ds.cf["time"].name == "time"
    assert ds.cf["time"].dtype.kind == "M"


def test_bit_flags_decoded_by_cf_xarray(tree):
    from afmpipe.curves import QUALITY_FLAGS

    q = tree[_g(tree, "curves")].to_dataset()["quality"]
    decoded = q.cf.flags
    assert set(decoded.data_vars) == set(QUALITY_FLAGS)
    bits = q.values.astype(np.int64)
    for name, mask in zip(q.attrs["flag_meanings"].split(), q.attrs["flag_masks"], strict=True):
        np.testing.assert_array_equal(decoded[name].values, (bits & int(mask)) != 0)
    assert decoded["rh_transition"].values.any()  # the session has transition curves: not vacuous


@pytest.mark.parametrize(("group", "name", "true", "false"), [
    ("curves", "usable", "usable", "excluded"),
    ("rh_log", "valid", "valid", "invalid"),
    ("rh_law", "used", "used", "unused"),
])
def test_boolean_flags_decoded_by_cf_xarray(tree, group, name, true, false):
    var = tree[_g(tree, group)].to_dataset()[name]
    values = var.values.astype(bool)
    np.testing.assert_array_equal((var.cf == true).values, values)
    np.testing.assert_array_equal((var.cf == false).values, ~values)


def test_impact_outcome_flags_decoded(tree):
    from impact.chain import OUTCOMES

    out = tree["impact/tiny"].to_dataset()["outcome"]
    assert (out.cf == "rebound").values.sum() == (out.values == OUTCOMES.index("rebound")).sum() > 0


# ------------------------------------------------------------------------------------ the curve label
def test_curve_coordinate_selects_a_file_and_index(tree):
    ds = tree[_g(tree, "curves")].to_dataset()
    assert {"curve", "file", "index_in_file"} <= set(ds.coords)
    i = 7
    label = f"{ds.file.values[i]}:{int(ds.index_in_file.values[i])}"
    assert ds.curve.values[i] == label
    one = ds.sel(curve=label)
    assert float(one.f_crit) == float(ds.f_crit[i]) or np.isnan(float(ds.f_crit[i]))
    by_file = ds.where(ds.file == ds.file.values[i], drop=True)
    assert by_file.sizes["curve"] == 1 and by_file.curve.values[0] == label
    indexed = ds.set_xindex("file").sel(file=str(ds.file.values[i]))
    np.testing.assert_array_equal(np.atleast_1d(indexed.curve.values), [label])
    assert len(set(ds.curve.values)) == ds.sizes["curve"]  # labels are unique


def test_labels_follow_the_raw_curves(tree):
    """The raw curves keep a plain dimension (ingest recombines them), in the same order as the labels."""
    c, fc = (tree[_g(tree, g)].to_dataset() for g in ("curves", "force_curves"))
    assert "curve" not in fc.coords
    labels = [f"{f}:{int(i)}" for f, i in zip(fc.file.values, fc.index_in_file.values, strict=True)]
    np.testing.assert_array_equal(c.curve.values, labels)


def test_no_duplicated_time(tree):
    c, fc = (tree[_g(tree, g)].to_dataset() for g in ("curves", "force_curves"))
    assert "acquired" not in c.variables and "time" in c.variables
    np.testing.assert_array_equal(c.time.values, fc.acquired.values)  # the raw curves keep theirs


def test_conform_keeps_acquired_when_it_differs():
    t = np.array(["2026-01-01T00:00:00", "2026-01-01T00:00:01"], "M8[ns]")
    ds = xr.Dataset({"time": ("curve", t), "acquired": ("curve", t[::-1])})
    assert "acquired" in cf.conform(ds, "/quasi_static/curves")


# -------------------------------------------------------------------------------------- pint-xarray
@pytest.mark.parametrize("group", ["curves", "rh_log", "rh_law", "force_curves", "impact"])
def test_pint_xarray_round_trip(tree, group):
    ds = tree["impact/tiny" if group == "impact" else _g(tree, group)].to_dataset()
    q = ds.pint.quantify()
    ureg = pint_xarray.unit_registry
    if group == "curves":
        f = q["f_crit"].pint.to("uN")
        np.testing.assert_allclose(f.pint.magnitude, ds["f_crit"].values * 1e6)
        assert q["temperature"].pint.units == ureg.kelvin
        assert q["rh"].pint.units == ureg.percent
    if group == "impact":
        assert q["de_wet"].pint.units == ureg.joule
    back = q.pint.dequantify()
    for name, var in ds.variables.items():
        np.testing.assert_array_equal(back[name].values, var.values)
        if "units" in var.attrs:  # written back in pint's spelling: the same unit
            assert ureg.Unit(back[name].attrs["units"]) == ureg.Unit(var.attrs["units"]), name
