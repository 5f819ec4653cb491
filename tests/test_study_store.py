"""Sessions side by side in one store: each run writes only its own session, the study's index, a
second session of the same name from other inputs refused (exit 2) unless --replace, the old
one-session layout read (said once) and moved only by a write, and the reading helpers."""

from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest
import xarray as xr

import afmpipe
from afmpipe.cli import main
from afmpipe.core.errors import StoreError
from afmpipe.core.store import (
    GROUPS,
    SESSIONS_GROUP,
    check_session_name,
    group_paths,
    impact_group,
    open_store,
    read_group,
    session_groups,
    write_group,
    write_groups,
)
from afmpipe.pipeline import SessionExistsError, run
from afmpipe.synth import generate_session

SMALL = {"n_curves": 40, "n_samples": 120, "defects": {"multi": 0, "not_detached": 0, "saturated": 0,
                                                         "no_retract": 0}}


@pytest.fixture(scope="module")
def two_sessions(tmp_path_factory):
    """Two small generated sessions of different names, roughnesses and seeds."""
    base = tmp_path_factory.mktemp("two")
    a = base / "a"
    b = base / "b"
    ta = generate_session(a, seed=11, name="rough-a", roughness=2.5e-9, **SMALL)
    tb = generate_session(b, seed=12, name="rough-b", roughness=4.0e-9, **SMALL)
    return (a, ta), (b, tb)


def _state(store):
    """The store's bytes (a netCDF file) or every file's bytes and mtime (a zarr folder)."""
    if store.is_file():
        return store.read_bytes()
    files = sorted(f for f in store.rglob("*") if f.is_file())
    return {str(f.relative_to(store)): (f.read_bytes(), f.stat().st_mtime_ns) for f in files}


def _values(store, group):
    ds = read_group(store, group)
    return {k: v.values.copy() for k, v in ds.variables.items()}


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        x, y = a[k], b[k]
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"), k


@pytest.mark.parametrize("name", ["", "a/b", "curves", "study", "-x", "x" * 65, "ä", "a b"])
def test_a_session_name_that_cannot_be_a_group_is_a_clear_error(name):
    with pytest.raises(StoreError, match=r"\[session\] name"):
        check_session_name(name)


def test_bad_session_name_in_a_manifest_stops_the_run_untouched(two_sessions, tmp_path, capsys):
    (a, _), _ = two_sessions
    root = tmp_path / "s"
    shutil.copytree(a, root)
    toml = root / "session.toml"
    toml.write_text(toml.read_text().replace('name = "rough-a"', 'name = "rough/a"'))
    store = tmp_path / "s.nc"
    write_group(store, impact_group("keep"), xr.Dataset({"x": ("i", np.arange(3.0))}))
    before = store.read_bytes()
    assert main(["run", str(root), "--store", str(store), "--no-report"]) == 2
    assert "[session] name" in capsys.readouterr().err
    assert store.read_bytes() == before


@pytest.mark.parametrize("suffix", [".nc", ".zarr"])
def test_two_sessions_side_by_side_each_run_writes_only_its_own(two_sessions, tmp_path, suffix):
    (a, _), (b, _) = two_sessions
    store = tmp_path / f"study{suffix}"
    run(a, store, report=False, progress=False)
    first = {g: _values(store, g) for g in session_groups("rough-a").values()}
    run(b, store, report=False, progress=False)
    paths = group_paths(store)
    for name in ("rough-a", "rough-b"):
        assert set(session_groups(name).values()) <= set(paths)
    assert not set(GROUPS.values()) & set(paths)
    for g, vals in first.items():  # the first session is exactly as it was
        _same(vals, _values(store, g))
    index = read_group(store, SESSIONS_GROUP)
    assert index["session"].values.astype(str).tolist() == ["rough-a", "rough-b"]
    np.testing.assert_allclose(index["roughness_rms"].values, [2.5e-9, 4.0e-9])
    assert index["roughness_rms"].attrs["units"] == "m"
    for i, name in enumerate(("rough-a", "rough-b")):
        law = read_group(store, session_groups(name)["rh_law"])
        assert index["rh_c_fit"].values[i] == float(law["rh_c_fit"])
        assert index["n_curves"].values[i] == read_group(store, session_groups(name)["curves"]).sizes["curve"]
    # a session-less path needs a session name once there are two
    with pytest.raises(StoreError, match="2 sessions"):
        read_group(store, GROUPS["curves"])
    assert read_group(store, GROUPS["curves"], session="rough-b").sizes["curve"] > 0


@pytest.mark.parametrize("suffix", [".nc", ".zarr"])
def test_same_name_other_inputs_is_refused_unless_replace(two_sessions, tmp_path, capsys, suffix):
    (a, _), (b, _) = two_sessions
    store = tmp_path / f"study{suffix}"
    run(a, store, report=False, progress=False)
    run(b, store, report=False, progress=False)
    impostor = tmp_path / "impostor"
    generate_session(impostor, seed=99, name="rough-a", roughness=3.0e-9, **SMALL)
    before = _state(store)
    assert main(["run", str(impostor), "--store", str(store), "--no-report"]) == 2
    err = capsys.readouterr().err
    assert "'rough-a'" in err and "--replace" in err
    assert _state(store) == before
    with pytest.raises(SessionExistsError):
        afmpipe.ingest(impostor, store, progress=False)
    assert _state(store) == before
    other = {g: _values(store, g) for g in session_groups("rough-b").values()}
    assert main(["run", str(impostor), "--store", str(store), "--no-report", "--replace"]) == 0
    index = read_group(store, SESSIONS_GROUP)
    np.testing.assert_allclose(index["roughness_rms"].values, [3.0e-9, 4.0e-9], rtol=1e-12)
    fc = read_group(store, session_groups("rough-a")["force_curves"])
    from afmpipe.core.store import sha256_file

    assert sha256_file(impostor / "curves" / "curve_0001.txt") in fc.attrs["inputs_sha256"]
    for g, vals in other.items():
        _same(vals, _values(store, g))


def test_the_same_inputs_again_are_accepted(two_sessions, tmp_path):
    (a, _), _ = two_sessions
    store = tmp_path / "s.nc"
    run(a, store, report=False, progress=False)
    before = _values(store, session_groups("rough-a")["curves"])
    run(a, store, report=False, progress=False)
    _same(before, _values(store, session_groups("rough-a")["curves"]))


def _legacy_store(two_sessions, tmp_path):
    """A store of the old layout: one session's groups written at /quasi_static/<part>."""
    (a, _), _ = two_sessions
    new = tmp_path / "new.nc"
    run(a, new, report=False, progress=False)
    old = tmp_path / "old.nc"
    groups = {GROUPS[p]: read_group(new, path) for p, path in session_groups("rough-a").items()}
    write_groups(old, {**groups, impact_group("keep"): xr.Dataset({"x": ("i", np.arange(3.0))})})
    return old, groups


def test_the_old_layout_is_read_said_once_and_moved_only_by_a_write(two_sessions, tmp_path):
    old, groups = _legacy_store(two_sessions, tmp_path)
    before = old.read_bytes()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        study = afmpipe.open_study(old)
        afmpipe.open_study(old)
        all_curves = afmpipe.curves(old)
    said = [w for w in caught if "old one-session layout" in str(w.message)]
    assert len(said) == 1
    assert study.names == ["rough-a"]
    assert study.sessions["session"].values.tolist() == ["rough-a"]
    assert study["rough-a"]["curves"].sizes["curve"] == all_curves.sizes["curve"]
    assert old.read_bytes() == before  # read, never rewritten
    # a run of another session migrates the old one into its own group, values unchanged
    (_, _), (b, _) = two_sessions
    run(b, old, report=False, progress=False)
    paths = group_paths(old)
    assert not set(GROUPS.values()) & set(paths)
    for part, ds in groups.items():
        moved = read_group(old, session_groups("rough-a")[part.rsplit("/", 1)[-1]])
        for v in ds.data_vars:
            np.testing.assert_array_equal(moved[v].values, ds[v].values)
    index = read_group(old, SESSIONS_GROUP)
    assert index["session"].values.tolist() == ["rough-a", "rough-b"]
    assert np.isfinite(index["rh_c_fit"].values).all()
    np.testing.assert_array_equal(open_store(old)[impact_group("keep")]["x"].values, np.arange(3.0))


def test_curves_of_all_sessions_with_a_session_coordinate(two_sessions, tmp_path):
    (a, _), (b, _) = two_sessions
    store = tmp_path / "s.nc"
    run(a, store, report=False, progress=False)
    run(b, store, report=False, progress=False)
    cv = afmpipe.curves(store)
    na = read_group(store, session_groups("rough-a")["curves"]).sizes["curve"]
    nb = read_group(store, session_groups("rough-b")["curves"]).sizes["curve"]
    assert cv.sizes["curve"] == na + nb
    assert (cv["session"].values[:na] == "rough-a").all() and (cv["session"].values[na:] == "rough-b").all()
    np.testing.assert_array_equal(cv["f_crit"].values[na:],
                                  read_group(store, session_groups("rough-b")["curves"])["f_crit"].values)
    assert afmpipe.curves(store, ["rough-b"]).sizes["curve"] == nb
    st = afmpipe.open_study(store, parts=("curves", "rh_law"))
    assert st.names == ["rough-a", "rough-b"] and st["rough-b"]["rh_law"] is not None


def test_cli_session_options(two_sessions, tmp_path, capsys):
    (a, _), (b, _) = two_sessions
    store = tmp_path / "s.nc"
    run(a, store, report=False, progress=False)
    run(b, store, report=False, progress=False)
    capsys.readouterr()
    assert main(["info", str(store)]) == 0
    out = capsys.readouterr().out
    assert "session rough-a" in out and "session rough-b" in out and "R_q = 4.00 nm" in out
    assert main(["info", str(store), "--session", "rough-b"]) == 0
    out = capsys.readouterr().out
    assert "/quasi_static/rough-a/" not in out and "/quasi_static/rough-b/curves" in out
    assert main(["report", "--store", str(store), "--out", str(tmp_path / "r")]) == 2
    assert "--session" in capsys.readouterr().err
    assert main(["report", "--store", str(store), "--session", "rough-b", "--out", str(tmp_path / "r")]) == 0
    assert "rough-b" in (tmp_path / "r" / "report.html").read_text()
    assert main(["export", str(store), "--csv", str(tmp_path / "csv")]) == 0
    import pandas as pd

    table = pd.read_csv(tmp_path / "csv" / "curves.csv")
    assert sorted(set(table["session"])) == ["rough-a", "rough-b"]
    assert main(["report", "--store", str(store), "--session", "nope", "--out", str(tmp_path / "r")]) == 2
    assert "no session 'nope'" in capsys.readouterr().err
    # the step verbs on one session leave the other exactly as it was
    other = {g: _values(store, g) for g in session_groups("rough-a").values()}
    assert main(["extract", "--store", str(store), "--session", "rough-b", "--min-snr", "7"]) == 0
    assert main(["fit", "--store", str(store), "--name", "rough-b", "--n-boot", "20"]) == 0
    assert "session rough-b" in capsys.readouterr().out
    assert read_group(store, session_groups("rough-b")["curves"]).attrs["min_snr"] == 7.0
    for g, vals in other.items():
        _same(vals, _values(store, g))
    curves_b = read_group(store, session_groups("rough-b")["curves"])
    spec = f"{curves_b['file'].values[0]}:{int(curves_b['index_in_file'].values[0])}"
    png = tmp_path / "one.png"
    assert main(["show", str(store), spec, "--session", "rough-b", "--out", str(png)]) == 0
    assert png.stat().st_size > 5000


def test_an_impact_sweep_on_zarr_is_its_own_group(two_sessions, tmp_path):
    """On zarr a sweep is written as its own group: the sessions' files are not rewritten."""
    from impact.cli import main as impact_main

    (a, _), _ = two_sessions
    store = tmp_path / "study.zarr"
    run(a, store, report=False, progress=False)
    before = _state(store)
    assert impact_main(["sweep", "--store", str(store), "--name", "tiny", "--v0", "0.5,1",
                        "--delta", "200 um", "--liquid", "M5", "--no-progress"]) == 0
    after = _state(store)
    assert {k: v for k, v in after.items() if k in before and not k == "zarr.json"} == \
        {k: v for k, v in before.items() if k != "zarr.json"}
    assert read_group(store, "/impact/tiny")["v3"].size == 2
    assert afmpipe.open_study(store).names == ["rough-a"]


def test_on_zarr_dask_workers_write_the_force_curves_regions(two_sessions, tmp_path, monkeypatch):
    """run on Dask into a zarr store: the workers write the long force-curve arrays region by region (each
    region its own zarr chunks); the stored values are the serial run's."""
    distributed = pytest.importorskip("distributed")
    import zarr

    from afmpipe.core import store_zarr

    (a, _), _ = two_sessions
    monkeypatch.setattr(store_zarr, "REGION_SAMPLES", 1000)
    computed = []
    real = distributed.Client.compute

    def counting(self, *args, **kwargs):
        computed.append(1)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(distributed.Client, "compute", counting)
    serial, parallel = tmp_path / "s.zarr", tmp_path / "d.zarr"
    run(a, serial, report=False, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None, silence_logs=40) as cluster:
        with distributed.Client(cluster) as client:
            run(a, parallel, report=False, progress=False, scheduler=client)
    assert computed  # the staged group was computed (written) on the cluster
    g = session_groups("rough-a")["force_curves"]
    arr = zarr.open_array(str(parallel / g.strip("/") / "force"), mode="r")
    assert arr.shape[0] > 1000 and arr.chunks[0] == 1000  # regions of 1000 samples
    ds_s, ds_d = read_group(serial, g), read_group(parallel, g)
    for v in ds_s.data_vars:
        assert ds_s[v].equals(ds_d[v]), v


def test_the_cli_says_once_that_it_reads_the_old_layout(two_sessions, tmp_path, capsys):
    old, _ = _legacy_store(two_sessions, tmp_path)
    assert main(["info", str(old)]) == 0
    err = capsys.readouterr().err.splitlines()
    said = [line for line in err if "old one-session layout" in line]
    assert len(said) == 1 and said[0].startswith("afmpipe: warning: ") and "'rough-a'" in said[0]
