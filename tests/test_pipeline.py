"""The store verbs: ``run`` writes all quasi-static groups in one atomic write, deterministic, Dask equals
serial; the separate steps write and record the same as ``run``."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from afmpipe.cli import main
from afmpipe.core.store import (
    GROUPS,
    SESSIONS_GROUP,
    impact_group,
    list_groups,
    open_store,
    session_groups,
    write_group,
)
from afmpipe.manifest import read_manifest
from afmpipe.pipeline import _file_chunks, extract_pulloff_chunked, run
from afmpipe.pulloff import extract_pulloff


@pytest.fixture(scope="module")
def session(fit_session):
    return fit_session.path, fit_session.truth


def _paths(root):
    """The session's group paths in the store (its name from the manifest)."""
    return session_groups(read_manifest(root).name)


def test_run_writes_every_group_and_recovers_truth(session, tmp_path):
    root, truth = session
    store = tmp_path / "s.nc"
    write_group(store, impact_group("keep"), xr.Dataset({"x": ("i", np.arange(4.0))}))
    # the generator's water is the paper's (73 mN/m at 20 degC): fit with the same
    res = run(root, store, tmp_path / "report", fit_options={"liquid_properties": "paper"})
    tree = open_store(store)
    paths = _paths(root)
    assert set(paths.values()) | {SESSIONS_GROUP} <= set(list_groups(tree))
    assert not set(GROUPS.values()) & set(list_groups(tree))  # nothing in the old one-session layout
    np.testing.assert_array_equal(tree[impact_group("keep")]["x"].values, np.arange(4.0))  # other side kept
    law = tree[paths["rh_law"]]
    # the Kelvin RH_c from the manifest's roughness is the generator's (same inputs, same formula)
    assert float(law["rh_c_kelvin"]) == pytest.approx(truth.rh_c_kelvin, abs=0.01)
    # the recovery proper: RH_c fitted from the curves alone lands on the generator's truth
    assert float(law["rh_c_fit"]) == pytest.approx(truth.rh_c_kelvin, abs=0.3)
    assert float(law["rh_c_ci_low"]) - 1.0 < truth.rh_c_kelvin < float(law["rh_c_ci_high"]) + 1.0
    assert res.report is not None and res.report.is_file()
    assert res.n_rejected == 0


def test_same_inputs_same_values(session, tmp_path):
    root, _ = session
    a, b = tmp_path / "a.nc", tmp_path / "b.nc"
    run(root, a, report=False)
    run(root, b, report=False)
    ta, tb = open_store(a), open_store(b)
    for g in _paths(root).values():
        da, db = ta[g].to_dataset(), tb[g].to_dataset()
        for v in da.data_vars:
            assert da[v].equals(db[v]), (g, v)


def test_file_chunks_keep_files_whole(session):
    root, _ = session
    from afmpipe.session import read_session

    curves = read_session(root).curves
    chunks = _file_chunks(curves, 7)
    assert np.array_equal(np.concatenate(chunks), np.arange(curves.sizes["curve"]))
    files = curves["file"].values.astype(str)
    for c1, c2 in zip(chunks, chunks[1:], strict=False):
        assert files[c1[-1]] != files[c2[0]]


def test_dask_extraction_equals_serial(session):
    root, _ = session
    from afmpipe.session import read_session

    curves = read_session(root).curves
    serial = extract_pulloff(curves)
    distributed = pytest.importorskip("distributed")
    # two in-process workers (the scheduler still splits and gathers the chunks); worker processes
    # made this test time out now and then on a loaded machine. The CLI's "local:N" uses processes.
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None, silence_logs=40) as cluster:
        with distributed.Client(cluster) as client:
            chunked = extract_pulloff_chunked(curves, scheduler=client, files_per_chunk=10)
    for v in serial.data_vars:
        assert serial[v].equals(chunked[v]), v


def test_dask_reading_and_run_equal_serial(session, tmp_path):
    """The files read in chunks across workers give the serial Dataset, and a run on Dask the same store."""
    from afmpipe.session import read_session

    root, _ = session
    distributed = pytest.importorskip("distributed")
    serial = read_session(root, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None, silence_logs=40) as cluster:
        with distributed.Client(cluster) as client:
            chunked = read_session(root, progress=False, scheduler=client)
            run(root, tmp_path / "d.nc", report=False, scheduler=client, progress=False)
    assert serial.inputs == chunked.inputs
    for v in serial.curves.variables:
        assert serial.curves[v].equals(chunked.curves[v]), v
    run(root, tmp_path / "s.nc", report=False, progress=False)
    a, b = open_store(tmp_path / "s.nc"), open_store(tmp_path / "d.nc")
    for g in _paths(root).values():
        for v in a[g].data_vars:
            assert a[g][v].equals(b[g][v]), (g, v)


def test_cli_run_prints_headline(session, tmp_path, capsys):
    root, _ = session
    code = main(["run", str(root), "--store", str(tmp_path / "s.nc"), "--no-report"])
    out = capsys.readouterr().out
    assert code == 0
    assert "critical RH" in out and "Kelvin" in out and "pi gamma d" in out


def test_bad_manifest_leaves_store(tmp_path, capsys):
    store = tmp_path / "s.nc"
    write_group(store, impact_group("keep"), xr.Dataset({"x": ("i", np.arange(4.0))}))
    before = store.read_bytes()
    (tmp_path / "sess").mkdir()
    (tmp_path / "sess" / "session.toml").write_text("[session]\ntemperature = \"20 degC\"\n[probe]\n")
    assert main(["run", str(tmp_path / "sess"), "--store", str(store)]) == 2
    assert "probe.diameter" in capsys.readouterr().err
    assert store.read_bytes() == before


def test_second_run_is_refused_before_any_work(session, tmp_path, monkeypatch):
    import subprocess
    import sys

    from afmpipe import pipeline
    from afmpipe.core.errors import StoreLockedError

    root, _ = session
    store = tmp_path / "s.nc"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom afmpipe.core.store import store_lock\n"
         f"with store_lock({str(store)!r}):\n    print('held', flush=True)\n    time.sleep(30)\n"],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"

        def must_not_read(*args, **kwargs):
            raise AssertionError("the session was read although the store is locked")

        monkeypatch.setattr(pipeline, "read_session", must_not_read)
        with pytest.raises(StoreLockedError, match=f"pid {holder.pid}"):
            run(root, store, report=False)
    finally:
        holder.kill()
        holder.wait()


# ----------------------------------------------------------------------------- the separate verbs
def test_the_steps_one_by_one_record_what_run_records(session, tmp_path):
    """ingest -> extract -> fit -> report on one store, run on another: the same groups, the same
    values and the same recorded settings (one step_record for both)."""
    import afmpipe
    from afmpipe.core.store import read_group, read_provenance

    root, _ = session
    steps, whole = tmp_path / "steps.nc", tmp_path / "run.nc"
    ing = afmpipe.ingest(root, steps, progress=False)
    ext = afmpipe.extract(steps)
    fitted = afmpipe.fit(steps, session=root, n_boot=50)
    rep = afmpipe.report(steps)
    res = run(root, whole, report=False, fit_options={"n_boot": 50}, progress=False)
    assert ext.n_curves == ing.n_curves == res.curves.sizes["curve"] > 0
    assert ext.n_with_fcrit == res.n_with_fcrit == int(np.isfinite(ext.curves["f_crit"].values).sum())
    assert sum(ext.flag_counts().values()) >= int((ext.curves["quality"].values != 0).sum()) > 0
    assert str(fitted) == str(fitted.law) == str(res.law)
    assert rep.html.is_file() and rep.html.parent == steps.parent / "report" == rep.out_dir
    a, b = read_provenance(steps), read_provenance(whole)
    for name in ("curves", "rh_law"):
        g = _paths(root)[name]
        assert a[g]["parameters"] == b[g]["parameters"], name
        assert a[g]["inputs_sha256"] == b[g]["inputs_sha256"] == ing.inputs
        da, db = read_group(steps, g), read_group(whole, g)
        for v in da.data_vars:
            assert da[v].equals(db[v]), (name, v)
    assert a[_paths(root)["curves"]]["parameters"] == ext.parameters
    assert a[_paths(root)["rh_law"]]["parameters"] == fitted.parameters
    assert fitted.parameters["session_values_from"] == "session manifest"
    assert fitted.parameters["n_boot"] == 50
    assert ext.parameters["pulloff_method"] == "fit" and "probe_diameter_m" in ext.parameters


def test_run_takes_the_extract_and_fit_options(session, tmp_path, capsys):
    from afmpipe.core.store import read_group, read_provenance

    root, _ = session
    store = tmp_path / "s.nc"
    argv = ["run", str(root), "--store", str(store), "--no-report", "--method", "min", "--min-snr", "8",
            "--model", "piecewise", "--n-boot", "20", "--contact-angle", "30"]
    assert main(argv) == 0
    assert "piecewise" in capsys.readouterr().out
    curves = read_group(store, GROUPS["curves"])
    assert curves.attrs["pulloff_method"] == "min" and curves.attrs["min_snr"] == 8.0
    law = read_provenance(store)[_paths(root)["rh_law"]]["parameters"]
    assert law["model"] == "piecewise" and law["n_boot"] == 20
    assert law["contact_angle"] == pytest.approx(np.radians(30))


def test_fit_without_write_leaves_the_store(session, tmp_path):
    from afmpipe.pipeline import extract, fit, ingest

    root, _ = session
    store = tmp_path / "s.nc"
    ingest(root, store, progress=False)
    extract(store)
    before = store.read_bytes()
    res = fit(store, write=False, n_boot=0)
    assert not res.written and res.law.rh_c_kelvin > 0
    assert res.parameters["session_values_from"] == "store parameters"
    assert store.read_bytes() == before


def test_the_public_api_resolves():
    import importlib

    import afmpipe

    for name, module in afmpipe._API.items():
        assert getattr(afmpipe, name) is getattr(importlib.import_module(module), name), name
    from afmpipe import pipeline

    assert [afmpipe.ingest, afmpipe.extract, afmpipe.fit, afmpipe.report, afmpipe.run] == [
        pipeline.ingest, pipeline.extract, pipeline.fit, pipeline.report, pipeline.run]
