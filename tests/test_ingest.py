"""Sessions end to end: read_session, the ingest verb's groups, incremental re-ingest, the CLI's contract."""

from __future__ import annotations

from datetime import datetime, timedelta

import netCDF4
import numpy as np
import pytest

import afmpipe
from afmpipe.cli import EXIT_ERROR, EXIT_REJECTED, main
from afmpipe.core.errors import AfmpipeError
from afmpipe.core.store import GROUPS, read_group, resolve_group
from afmpipe.curves import QUALITY_FLAGS
from afmpipe.io.afmtext import write_afmtext
from afmpipe.pipeline import ingest
from afmpipe.session import read_session

MANIFEST = """
[session]
temperature = "20 degC"
[probe]
diameter = "15.52 um"
spring_constant = "40 N/m"
deflection_sensitivity = "50 nm/V"
[sample]
roughness_rms = "2.98 nm"
[[curves]]
glob = "curves/*"
timezone = "Asia/Shanghai"
[[rh_logs]]
glob = "rh/*.log"
timezone = "Asia/Shanghai"
"""
T0 = datetime(2026, 3, 1, 10, 0, 0)


def _write_curve(path, minutes, n=300, seed=0):
    rng = np.random.default_rng(seed)
    h = np.r_[np.linspace(500e-9, 0, n // 2), np.linspace(0, 500e-9, n - n // 2)]
    v = np.where(h < 50e-9, (50e-9 - h) * 1e6, 0.0) + rng.normal(0, 1e-3, n)
    seg = np.r_[np.zeros(n // 2, int), np.full(n - n // 2, 2)]
    write_afmtext(path, piezo_height=h, deflection=v, segment=seg, time=np.arange(n) * 1e-3,
                  acquired=T0 + timedelta(minutes=minutes))


def _session(tmp_path, n_curves=3):
    root = tmp_path / "session"
    (root / "curves").mkdir(parents=True)
    (root / "rh").mkdir()
    (root / "session.toml").write_text(MANIFEST)
    for i in range(n_curves):
        _write_curve(root / "curves" / f"c{i:02d}.txt", 5 + 20 * i, seed=i)
    # RH steps 10 -> 30 -> 50 % every 20 min, 30 s sampling, local (Shanghai) PC clock
    lines = []
    for k in range(0, 90 * 60, 30):
        rh = 10.0 + 20.0 * min(k // 1200, 2)
        lines.append(f"{(T0 + timedelta(seconds=k)).isoformat(' ')} RH= {rh:.1f} %RH T= 20.0 'C")
    (root / "rh" / "a.log").write_text("\n".join(lines) + "\n")
    (root / "curves" / "broken.txt").write_text("# afmpipe-force-curve: 1\n# columns: piezo_height\n")
    return root


def test_read_session(tmp_path):
    root = _session(tmp_path)
    res = read_session(root, progress=False)
    c = res.curves
    assert c.sizes["curve"] == 3
    assert list(c.file.values) == ["curves/c00.txt", "curves/c01.txt", "curves/c02.txt"]
    np.testing.assert_allclose(c.rh.values, [10.0, 30.0, 50.0])
    assert (c.plateau.values >= 0).all() and (c.quality.values == 0).all()
    assert c.acquired.values[0] == np.datetime64("2026-03-01T02:05:00", "ns")  # UTC+8
    assert (c.spring_constant_source.values == "manifest").all()
    assert res.n_rejected == 1 and res.rejected.file.values[0] == "curves/broken.txt"
    reason = res.rejected.reason.values[0]
    assert reason.startswith("curves/broken.txt") and "units" in reason and "\n" not in reason
    assert set(res.inputs) == {"curves/c00.txt", "curves/c01.txt", "curves/c02.txt", "curves/broken.txt",
                               "rh/a.log"}
    assert res.rh_log.sizes["time"] == 180 and "plateau" in res.rh_log
    assert afmpipe.read_session is read_session


def test_strict_stops_at_the_first(tmp_path):
    with pytest.raises(AfmpipeError):
        read_session(_session(tmp_path), strict=True, progress=False)


def test_store_groups_reuse_and_determinism(tmp_path, monkeypatch):
    root = _session(tmp_path)
    store = tmp_path / "out" / "store.nc"
    first = ingest(root, store, progress=False)
    fc = read_group(store, GROUPS["force_curves"])
    assert fc.sizes["curve"] == 3 and fc.force.attrs["units"] == "N"
    assert read_group(store, GROUPS["rejected"]).file.values.tolist() == ["curves/broken.txt"]
    log = read_group(store, GROUPS["rh_log"])
    assert log.rh.attrs["units"] == "percent" and log.sizes["time"] == 180
    assert "c00.txt" in fc.attrs["inputs_sha256"] and "probe_diameter_m" in fc.attrs["parameters"]
    with netCDF4.Dataset(store) as nc:
        assert nc[resolve_group(store, GROUPS["force_curves"])]["force"].filters()["zlib"]

    # same inputs twice -> the same values; nothing re-read
    import afmpipe.session as ingest_mod

    calls = []
    real = ingest_mod.read_curves

    def counting(p, *a, **k):
        calls.append(p.name)
        return real(p, *a, **k)

    monkeypatch.setattr(ingest_mod, "read_curves", counting)
    second = ingest(root, store, progress=False)
    assert calls == ["broken.txt"] and len(second.reused) == 3
    again = read_group(store, GROUPS["force_curves"])
    for name in fc.data_vars:
        a, b = fc[name].values, again[name].values
        assert a.dtype == b.dtype and (np.array_equal(a, b, equal_nan=a.dtype.kind in "fc") if a.dtype.kind
                                       in "fc" else np.array_equal(a, b)), name
    del first

    # adding a file reads only that file and adds only its curves
    calls.clear()
    _write_curve(root / "curves" / "c03.txt", 70, seed=3)
    third = ingest(root, store, progress=False)
    assert sorted(calls) == ["broken.txt", "c03.txt"]
    after = read_group(store, GROUPS["force_curves"])
    assert after.sizes["curve"] == 4 and after.file.values[-1] == "curves/c03.txt"
    # the samples lie end to end (the ragged layout): the old curves' samples first, unchanged
    np.testing.assert_array_equal(after.force.values[: fc.sizes["sample"]], fc.force.values)
    assert third.curves.rh.values[-1] == pytest.approx(50.0)

    # a changed manifest (calibration) invalidates the reuse
    calls.clear()
    (root / "session.toml").write_text(MANIFEST.replace('"40 N/m"', '"20 N/m"'))
    fourth = ingest(root, store, progress=False)
    assert len(calls) == 5 and not fourth.reused
    n3 = int(after.length.values[:3].sum())
    np.testing.assert_allclose(fourth.curves.force.values[:n3], after.force.values[:n3] / 2)


def test_curves_far_from_rh_are_flagged_not_dropped(tmp_path):
    root = _session(tmp_path)
    _write_curve(root / "curves" / "late.txt", 500)
    res = read_session(root, progress=False)
    late = res.curves.isel(curve=int(np.flatnonzero(res.curves.file.values == "curves/late.txt")[0]))
    assert int(late.quality) & QUALITY_FLAGS["no_rh"] and np.isnan(late.rh)


def test_cli_ingest(tmp_path, capsys):
    root = _session(tmp_path)
    store = tmp_path / "s.nc"
    assert main(["ingest", str(root), "--store", str(store)]) == EXIT_REJECTED
    out = capsys.readouterr()
    lines = [x for x in out.err.splitlines() if x]
    assert len(lines) == 1 and lines[0].startswith("afmpipe: rejected: curves/broken.txt")
    assert "Traceback" not in out.err and "3 curves" in out.out
    (root / "curves" / "broken.txt").unlink()
    assert main(["ingest", str(root), "--store", str(store)]) == 0
    (root / "curves" / "broken.txt").write_text("garbage")
    before = store.read_bytes()
    assert main(["ingest", str(root), "--store", str(store), "--strict"]) == EXIT_ERROR
    assert store.read_bytes() == before  # stopped before writing
    assert main(["--debug", "ingest", str(root), "--store", str(store)]) == EXIT_REJECTED
    assert "Traceback" in capsys.readouterr().err


def test_real_session(tmp_path, real_data):
    """Real JPK / .ibw files in a session: the two without a spring constant are rejected by name."""
    root = tmp_path / "real"
    (root / "curves").mkdir(parents=True)
    afm = real_data / "afm"
    files = sorted(afm.glob("*.jpk-force")) + [afm / "fmt-igor-fd_SiN_FD_plot.ibw"]
    for p in files:
        (root / "curves" / p.name).symlink_to(p)
    (root / "session.toml").write_text(
        '[session]\ntemperature = "20 degC"\n[probe]\ndiameter = "15.52 um"\n[sample]\n'
        'roughness_rms = "2.98 nm"\n[[curves]]\nglob = "curves/*"\n')
    res = read_session(root, progress=False)
    assert res.curves.sizes["curve"] == 5 and res.n_rejected == 2
    assert all("probe.spring_constant" in r for r in res.rejected.reason.values)
    assert (res.curves.quality.values & QUALITY_FLAGS["no_rh"]).all()  # no RH log in this session


def test_synthetic_session_against_its_truth(fit_session):
    """The generator's own clocks (AFM in Shanghai, -7.5 s; logger in UTC, +42 s), its RH at each curve
    and its plateau labels, recovered by ingest: times exactly, RH within the logger's noise."""
    truth = fit_session.truth
    res = read_session(fit_session.path, progress=False)
    assert res.n_rejected == 0
    by_file = {r["file"]: r for r in truth.curves}
    c = res.curves
    assert c.sizes["curve"] == len(truth.curves)
    for i, name in enumerate(c.file.values):
        t = by_file[str(name)]
        assert c.acquired.values[i] == np.datetime64(t["acquired_utc"], "ns")
        assert abs(c.rh.values[i] - t["rh"]) < 0.5  # sensor noise 0.1 %, 0.1 % resolution, AR(1) wander
        assert (c.plateau.values[i] == -1) == (t["plateau"] == -1)
        assert bool(c.quality.values[i] & QUALITY_FLAGS["rh_transition"]) == (t["plateau"] == -1)
    # plateau ids follow the set points in time order
    truth_ids = [by_file[str(n)]["plateau"] for n in c.file.values]
    pairs = {(a, int(b)) for a, b in zip(truth_ids, c.plateau.values, strict=True) if a >= 0}
    assert len(pairs) == len({a for a, _ in pairs}) == len({b for _, b in pairs})
