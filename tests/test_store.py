"""The store: exact round trips, group updates that leave the rest alone, atomicity, the lock.

The tests that take ``store`` run on both backends, the netCDF4 file and the zarr folder (the same
guarantees); those on one file format's own bytes (a netCDF file's root edited with netCDF4, the
schema-1 layout) run on netCDF, and their zarr counterparts are at the end."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from afmpipe.core import __version__
from afmpipe.core.errors import StoreError, StoreLockedError
from afmpipe.core.store import (
    GROUPS,
    impact_group,
    open_store,
    read_group,
    read_groups,
    read_provenance,
    store_lock,
    write_group,
    write_groups,
)


def curves_ds(n=5, seed=0):
    rng = np.random.default_rng(seed)
    times = pd.to_datetime(
        [
            "2024-03-31T00:59:59.123456789",
            "2024-03-31T01:00:00",
            "NaT",
            "2024-10-27T01:30:00.5",
            "2025-01-01",
        ],
        format="ISO8601",
    ).values[:n]
    return xr.Dataset(
        {
            "f_crit": ("curve", rng.normal(1e-6, 1e-7, n), {"units": "N", "long_name": "pull-off force"}),
            "f_crit_err": ("curve", np.r_[np.nan, rng.random(n - 1) * 1e-9], {"units": "N"}),
            "time": ("curve", times),
            "plateau": ("curve", np.arange(n, dtype=np.int32)),
            "flag_low_snr": ("curve", rng.random(n) > 0.5),
            "file": ("curve", np.array(["a.txt", "dir/ü.txt", "b c.txt", "x", ""][:n], dtype=object)),
            "quality": ("curve", np.array([0, 1, 2, 4, 255][:n], dtype=np.uint8), {"flag_masks": [1, 2, 4]}),
        },
        coords={"curve": np.arange(n)},
        attrs={"note": "β = 120° <b>", "count": 3, "ratio": 0.5, "ok": True},
    )


def big_ds():
    return xr.Dataset({"force": (("curve", "sample"), np.random.default_rng(1).normal(size=(4, 1000)))})


BACKENDS = ("nc", "zarr")


@pytest.fixture(params=BACKENDS)
def store(request, tmp_path):
    """A store path maker of one backend: ``store("s")`` -> ``tmp/s.nc`` or ``tmp/s.zarr``."""
    def make(name="s"):
        return tmp_path / f"{name}.{request.param}"

    make.backend = request.param
    return make


def _open_kwargs(p):
    return {"engine": "zarr", "consolidated": False} if p.suffix == ".zarr" else {"engine": "netcdf4"}


def test_round_trip_exact(store):
    p = store()
    ds = curves_ds()
    write_group(p, "/quasi_static/curves", ds, parameters={"k": 40.0}, inputs={"a.txt": "ab"})
    back = read_group(p, "quasi_static/curves")
    for name in ds.data_vars:
        a, b = ds[name].values, back[name].values
        if a.dtype.kind == "f":
            np.testing.assert_array_equal(a, b)  # bit-exact, NaN where NaN
        elif a.dtype.kind == "M":
            assert b.dtype.kind == "M"
            np.testing.assert_array_equal(a.astype("int64"), b.astype("int64"))
        else:
            assert list(a) == list(b)
        assert back[name].dtype.kind == ds[name].dtype.kind or a.dtype.kind == "O"
    assert back["flag_low_snr"].dtype == bool
    assert back["quality"].dtype == np.uint8
    assert back.attrs["note"] == "β = 120° <b>"
    assert back.attrs["count"] == 3 and back.attrs["ok"] == 1
    assert json.loads(back.attrs["parameters"]) == {"k": 40.0}
    assert json.loads(back.attrs["inputs_sha256"]) == {"a.txt": "ab"}
    assert back.attrs["software_version"]
    assert back["f_crit"].attrs["units"] == "N"
    assert list(back["quality"].attrs["flag_masks"]) == [1, 2, 4]


def test_readable_with_plain_xarray(store):
    p = store()
    write_groups(p, {"/quasi_static/curves": curves_ds(), "/impact/sweep_a": big_ds()})
    tree = xr.open_datatree(p, **_open_kwargs(p))
    assert set(tree["quasi_static"].children) == {"curves"}
    assert tree["impact/sweep_a"]["force"].shape == (4, 1000)
    tree.close()


def raw_groups(p):
    with xr.open_datatree(p, decode_cf=False, mask_and_scale=False, decode_times=False,
                          **_open_kwargs(p)) as t:
        t = t.load()
    return {n.path: n.to_dataset(inherit=False) for n in t.subtree}


def test_update_leaves_other_groups_identical(store):
    p = store()
    write_groups(
        p,
        {"/quasi_static/curves": curves_ds(), "/quasi_static/rh_log": big_ds(), "/impact/a": big_ds()},
    )
    before = raw_groups(p)
    write_group(p, "/impact/b", curves_ds(seed=3))
    write_group(p, "/quasi_static/rh_log", curves_ds(seed=4))
    after = raw_groups(p)
    for g in ("/quasi_static/curves", "/impact/a"):
        assert after[g].identical(before[g]), g
        for v in after[g].variables:
            assert after[g][v].dtype == before[g][v].dtype
    assert "/impact/b" in after
    assert not after["/quasi_static/rh_log"].identical(before["/quasi_static/rh_log"])
    # the untouched group kept its compression
    t = xr.open_datatree(p, **_open_kwargs(p))
    enc = t["impact/a"]["force"].encoding
    assert enc.get("zlib") is True if store.backend == "nc" else enc.get("compressors")
    t.close()


def test_remove_group_and_children_kept(store):
    p = store()
    write_groups(p, {"/impact/a": big_ds(), "/impact/b": big_ds()})
    write_groups(p, {}, remove=("/impact/a",))
    tree = open_store(p)
    assert "a" not in tree["impact"].children and "b" in tree["impact"].children


def test_not_a_store(tmp_path):
    p = tmp_path / "s.nc"
    p.write_text("hello")
    with pytest.raises(StoreError, match="refusing to write: it is not a netCDF4 file"):
        write_group(p, "/impact/a", big_ds())
    assert p.read_text() == "hello"
    with pytest.raises(StoreError, match="no store"):
        open_store(tmp_path / "missing.nc")
    write_group(tmp_path / "ok.nc", "/impact/a", big_ds())
    with pytest.raises(StoreError, match="groups present: /impact/a"):
        read_group(tmp_path / "ok.nc", "/impact/zzz")


def test_lock_refuses_second_writer(store):
    p = store()
    write_group(p, "/impact/a", big_ds())
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
            import sys, time
            from afmpipe.core.store import store_lock
            with store_lock({str(p)!r}):
                print("held", flush=True)
                time.sleep(30)
        """),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(StoreLockedError) as info:
            write_group(p, "/impact/b", big_ds())
        assert f"pid {holder.pid}" in info.value.one_line()
    finally:
        holder.kill()
        holder.wait()
    # a killed holder releases the lock
    write_group(p, "/impact/b", big_ds())
    assert "b" in open_store(p)["impact"].children
    with store_lock(p):
        pass


KILLER = """
import os, sys, signal, numpy as np, xarray as xr
from afmpipe.core import store
path = sys.argv[1]
real = xr.DataTree.to_netcdf
def dying(self, tmp, *a, **k):
    real(self, tmp, *a, **k)              # the temporary is fully written...
    with open(tmp, "r+b") as fh:           # ...then half-overwritten, and we die mid-write
        fh.seek(os.path.getsize(tmp) // 2); fh.write(b"\\0" * 4096); fh.flush()
    os.kill(os.getpid(), signal.SIGKILL)
xr.DataTree.to_netcdf = dying
store.write_group(path, "/quasi_static/curves", xr.Dataset({"x": ("i", np.zeros(10000))}))
"""


def test_sigkill_mid_write_leaves_previous_store(tmp_path):
    p = tmp_path / "s.nc"
    write_groups(p, {"/quasi_static/curves": curves_ds(), "/impact/a": big_ds()})
    before_bytes = p.read_bytes()
    before_mtime = os.stat(p).st_mtime_ns
    proc = subprocess.run([sys.executable, "-c", KILLER, str(p)], capture_output=True)
    assert proc.returncode == -signal.SIGKILL
    assert p.read_bytes() == before_bytes and os.stat(p).st_mtime_ns == before_mtime
    tree = open_store(p)
    np.testing.assert_array_equal(tree["quasi_static/curves"]["f_crit"].values, curves_ds()["f_crit"].values)
    # the next writer works, and clears the dead writer's temporary
    write_group(p, "/impact/b", big_ds())
    assert not list(tmp_path.glob(".s.nc.*.tmp"))


def test_sigkill_at_random_moments(store):
    """A real writer killed at several moments: the store is always the old one or the new one."""
    p = store()
    write_group(p, "/impact/a", big_ds())
    old = p.read_bytes() if p.is_file() else None
    script = (
        "import sys, numpy as np, xarray as xr\n"
        "from afmpipe.core.store import write_group\n"
        "write_group(sys.argv[1], '/impact/big', xr.Dataset({'x': (('i','j'), np.random.rand(400, 2000))}))\n"
    )
    outcomes = set()
    for delay in (0.0, 0.3, 0.6, 0.9, 1.2, 1.6):
        proc = subprocess.Popen([sys.executable, "-c", script, str(p)])
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        tree = open_store(p)  # always readable
        has_big = "big" in tree["impact"].children
        outcomes.add(has_big)
        np.testing.assert_array_equal(tree["impact/a"]["force"].values, big_ds()["force"].values)
        if has_big:
            assert tree["impact/big"]["x"].shape == (400, 2000)
        elif old is not None:
            assert p.read_bytes() == old
    assert False in outcomes  # at least one kill landed before the rename


def test_store_mode_follows_umask_and_is_kept(tmp_path):
    p = tmp_path / "s.nc"
    old = os.umask(0o022)
    try:
        write_group(p, "/impact/a", big_ds())
        assert os.stat(p).st_mode & 0o777 == 0o644  # not mkstemp's 0600
        os.chmod(p, 0o640)
        write_group(p, "/impact/b", big_ds())
        assert os.stat(p).st_mode & 0o777 == 0o640
    finally:
        os.umask(old)


def test_lock_is_reentrant_in_one_process_only(store):
    p = store()
    with store_lock(p):
        write_group(p, "/impact/a", big_ds())  # the pipeline holds the lock around its own writes
        with store_lock(p):
            pass
        child = subprocess.run(
            [sys.executable, "-c", f"from afmpipe.core.store import write_group; import xarray as xr; "
             f"write_group({str(p)!r}, '/impact/b', xr.Dataset())"],
            capture_output=True, text=True,
        )
        assert child.returncode != 0 and "StoreLockedError" in child.stderr
    write_group(p, "/impact/b", big_ds())


# --------------------------------------------------------------------------- group paths, provenance
def test_the_group_table():
    assert set(GROUPS) == {"force_curves", "curves", "rh_log", "rh_law", "rejected", "warnings"}
    assert all(path == f"/quasi_static/{name}" for name, path in GROUPS.items())
    assert impact_group("paper") == impact_group("/paper/") == "/impact/paper"
    with pytest.raises(StoreError, match="needs a name"):
        impact_group(" / ")


def test_read_provenance_parses_what_write_groups_records(store, tmp_path):
    p = store()
    write_groups(p, {GROUPS["curves"]: curves_ds(), impact_group("a"): big_ds()},
                 parameters={"k": 40.0, "method": "fit", "nested": {"a": [1, 2]}}, inputs={"b.txt": "cd"})
    # a group another program wrote (no provenance) and one whose JSON is damaged
    bad = xr.Dataset({"x": ("i", np.arange(2.0))}, attrs={"parameters": "{not json", "inputs_sha256": "[]"})
    other = xr.Dataset({"x": ("i", np.arange(3.0))})
    if store.backend == "nc":
        other.to_netcdf(p, mode="a", group="/other", engine="netcdf4")
        bad.to_netcdf(p, mode="a", group="/damaged", engine="netcdf4")
    else:
        other.to_zarr(p, mode="a", group="other", consolidated=False)
        bad.to_zarr(p, mode="a", group="damaged", consolidated=False)
    prov = read_provenance(p)
    assert set(prov) == {GROUPS["curves"], "/impact/a", "/other", "/damaged"}
    for g in (GROUPS["curves"], "/impact/a"):
        rec = prov[g]
        assert rec["parameters"] == {"k": 40.0, "method": "fit", "nested": {"a": [1, 2]}}
        assert rec["inputs_sha256"] == {"b.txt": "cd"}
        assert rec["software_version"] == __version__
        assert pd.Timestamp(rec["written_utc"]).tzinfo is not None  # ISO 8601 with Z
        assert rec["git_commit"]
    assert all(v is None for v in prov["/other"].values())
    assert prov["/damaged"]["parameters"] is None and prov["/damaged"]["inputs_sha256"] == []
    with pytest.raises(StoreError, match="no store"):
        read_provenance(tmp_path / "absent.nc")


def test_read_groups_one_read_absent_is_none(store):
    p = store()
    write_groups(p, {GROUPS["curves"]: curves_ds(), GROUPS["rh_log"]: xr.Dataset()})
    got = read_groups(p, GROUPS.values())
    assert list(got) == list(GROUPS.values())
    np.testing.assert_array_equal(got[GROUPS["curves"]]["f_crit"].values, curves_ds()["f_crit"].values)
    assert got[GROUPS["rh_log"]] is None  # written empty
    assert got[GROUPS["rh_law"]] is None and got[GROUPS["force_curves"]] is None  # absent


# ------------------------------------------------------------------------- the mark and the schema
def _sha(p):
    import hashlib

    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_the_store_marks_itself_and_keeps_its_root(tmp_path):
    import netCDF4

    from afmpipe.core.store import SCHEMA_ATTR, SCHEMA_VERSION, STORE_MARK, STORE_MARK_ATTR, store_status

    p = tmp_path / "s.nc"
    write_group(p, "/impact/a", big_ds())
    with netCDF4.Dataset(p) as nc:
        assert nc.getncattr(STORE_MARK_ATTR) == STORE_MARK and nc.getncattr(SCHEMA_ATTR) == SCHEMA_VERSION
    assert store_status(p).kind == "store" and store_status(p).version == SCHEMA_VERSION
    with netCDF4.Dataset(p, "a") as nc:  # a user adds to the root
        nc.setncattr("operator", "J. Doe")
        nc.createDimension("n", 2)
        nc.createVariable("calibration_log", "f8", ("n",))[:] = [1.5, 2.5]
    write_group(p, "/impact/b", big_ds())
    tree = open_store(p)
    assert tree.attrs["operator"] == "J. Doe" and tree.attrs[STORE_MARK_ATTR] == STORE_MARK
    assert tree["calibration_log"].values.tolist() == [1.5, 2.5]
    assert {"a", "b"} <= set(tree["impact"].children)


def test_a_foreign_netcdf_file_is_refused_untouched_and_overwritten_only_with_a_backup(tmp_path):
    p = tmp_path / "theirs.nc"
    xr.Dataset({"temp": ("t", np.arange(5.0))}, attrs={"institution": "another lab"}).to_netcdf(p)
    before, mtime = _sha(p), p.stat().st_mtime_ns
    with pytest.raises(StoreError, match="without the afmpipe mark.*left untouched") as e:
        write_group(p, "/impact/a", big_ds())
    assert "--overwrite" in e.value.one_line() and e.value.key == "--store"
    assert _sha(p) == before and p.stat().st_mtime_ns == mtime
    backup = write_group(p, "/impact/a", big_ds(), overwrite=True)
    assert backup is not None and _sha(backup) == before  # the foreign file, byte for byte
    assert backup.name.startswith("theirs.nc.backup-")
    tree = open_store(p)
    assert "temp" not in tree.to_dataset(inherit=False) and "a" in tree["impact"].children
    # a second overwrite never replaces the first backup
    xr.Dataset({"x": ("t", [1.0])}).to_netcdf(p)
    second = write_group(p, "/impact/a", big_ds(), overwrite=True)
    assert second != backup and backup.exists() and second.exists()


def test_a_newer_schema_and_a_directory_are_refused(tmp_path):
    import netCDF4

    from afmpipe.core.store import SCHEMA_ATTR, check_writable

    p = tmp_path / "s.nc"
    write_group(p, "/impact/a", big_ds())
    with netCDF4.Dataset(p, "a") as nc:
        nc.setncattr(SCHEMA_ATTR, 99)
    before = _sha(p)
    with pytest.raises(StoreError, match="newer afmpipe"):
        write_group(p, "/impact/b", big_ds())
    with pytest.raises(StoreError, match="newer afmpipe"):
        open_store(p)
    assert _sha(p) == before
    (tmp_path / "dir.nc").mkdir()
    with pytest.raises(StoreError, match="is a directory"):
        check_writable(tmp_path / "dir.nc", overwrite=True)


def test_an_unmarked_store_of_schema_1_is_upgraded(tmp_path):
    """A store written before the mark (title only, padded force curves) is afmpipe's: read, and
    rewritten in the ragged layout with the mark."""
    import netCDF4

    from afmpipe.core.store import SCHEMA_ATTR, STORE_MARK_ATTR, store_status
    from afmpipe.curves import as_ragged, curve_values, is_ragged

    p = tmp_path / "old.nc"
    padded = xr.Dataset({
        "force": (("curve", "sample"), np.array([[1.0, 2.0, np.nan], [3.0, 4.0, 5.0]])),
        "segment": (("curve", "sample"), np.array([[0, 2, -1], [0, 2, 2]], np.int8)),
        "length": ("curve", np.array([2, 3])),
    })
    write_group(p, GROUPS["force_curves"], padded)
    with netCDF4.Dataset(p, "a") as nc:  # what a schema-1 store looked like
        nc.delncattr(STORE_MARK_ATTR)
        nc.delncattr(SCHEMA_ATTR)
    assert store_status(p).kind == "legacy"
    old = read_group(p, GROUPS["force_curves"])
    assert not is_ragged(old)
    ragged = as_ragged(old)
    assert ragged["force"].values.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert curve_values(ragged, "segment", 1).tolist() == [0, 2, 2]
    write_group(p, GROUPS["force_curves"], ragged)
    assert store_status(p).kind == "store"


def test_a_schema_1_store_says_so_until_its_force_curves_are_rewritten(tmp_path):
    import netCDF4

    from afmpipe.core.store import SCHEMA_ATTR, SCHEMA_VERSION, STORE_MARK_ATTR, store_status

    p = tmp_path / "old.nc"
    padded = xr.Dataset({"force": (("curve", "sample"), np.ones((2, 3))), "length": ("curve", [2, 3])})
    write_group(p, GROUPS["force_curves"], padded)
    with netCDF4.Dataset(p, "a") as nc:
        nc.delncattr(STORE_MARK_ATTR)
        nc.delncattr(SCHEMA_ATTR)
    write_group(p, "/impact/a", big_ds())  # the padded curves carried over as they are
    assert store_status(p).kind == "store" and store_status(p).version == 1
    from afmpipe.curves import as_ragged

    write_group(p, GROUPS["force_curves"], as_ragged(read_group(p, GROUPS["force_curves"])))
    assert store_status(p).version == SCHEMA_VERSION


# ------------------------------------------------------------------------- the zarr store's own
def _tree_state(p):
    """Every file under a zarr store: relative path -> (sha256, mtime_ns)."""
    import hashlib

    return {str(f.relative_to(p)): (hashlib.sha256(f.read_bytes()).hexdigest(), f.stat().st_mtime_ns)
            for f in sorted(p.rglob("*")) if f.is_file()}


def _root_meta(p):
    return json.loads((p / "zarr.json").read_text())


def test_zarr_marks_itself_and_keeps_its_root(tmp_path):
    from afmpipe.core.store import SCHEMA_ATTR, SCHEMA_VERSION, STORE_MARK, STORE_MARK_ATTR, store_status

    p = tmp_path / "s.zarr"
    write_group(p, "/impact/a", big_ds())
    meta = _root_meta(p)
    assert meta["attributes"][STORE_MARK_ATTR] == STORE_MARK
    assert meta["attributes"][SCHEMA_ATTR] == SCHEMA_VERSION and store_status(p).kind == "store"
    meta["attributes"]["operator"] = "J. Doe"  # a user adds to the root
    (p / "zarr.json").write_text(json.dumps(meta))
    write_group(p, "/impact/b", big_ds())
    tree = open_store(p)
    assert tree.attrs["operator"] == "J. Doe" and {"a", "b"} <= set(tree["impact"].children)
    assert not (tmp_path / "s.zarr.staging").exists() and not (tmp_path / "s.zarr.journal.json").exists()


def test_zarr_foreign_folder_refused_untouched_and_overwritten_only_with_a_backup(tmp_path):
    p = tmp_path / "theirs.zarr"
    xr.Dataset({"temp": ("t", np.arange(5.0))}, attrs={"institution": "another lab"}).to_zarr(
        p, consolidated=False)
    before = _tree_state(p)
    with pytest.raises(StoreError, match="without the afmpipe mark.*left untouched"):
        write_group(p, "/impact/a", big_ds())
    assert _tree_state(p) == before
    backup = write_group(p, "/impact/a", big_ds(), overwrite=True)
    assert backup is not None and {k: v[0] for k, v in _tree_state(backup).items()} == \
        {k: v[0] for k, v in before.items()}
    tree = open_store(p)
    assert "temp" not in tree.to_dataset(inherit=False) and "a" in tree["impact"].children
    (tmp_path / "plain.zarr").mkdir()
    (tmp_path / "plain.zarr" / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not a zarr store"):
        write_group(tmp_path / "plain.zarr", "/impact/a", big_ds())
    assert (tmp_path / "plain.zarr" / "notes.txt").read_text() == "mine"


def test_zarr_newer_schema_is_refused(tmp_path):
    from afmpipe.core.store import SCHEMA_ATTR

    p = tmp_path / "s.zarr"
    write_group(p, "/impact/a", big_ds())
    meta = _root_meta(p)
    meta["attributes"][SCHEMA_ATTR] = 99
    (p / "zarr.json").write_text(json.dumps(meta))
    before = _tree_state(p)
    with pytest.raises(StoreError, match="newer afmpipe"):
        write_group(p, "/impact/b", big_ds())
    with pytest.raises(StoreError, match="newer afmpipe"):
        open_store(p)
    assert _tree_state(p) == before


def test_zarr_writes_only_the_groups_written(tmp_path):
    """Adding or replacing a group leaves every other group's files as they were (not rewritten)."""
    p = tmp_path / "s.zarr"
    write_groups(p, {"/quasi_static/a/curves": curves_ds(), "/impact/a": big_ds(), "/impact/b": big_ds()})
    keep = {k: v for k, v in _tree_state(p).items() if k.startswith(("quasi_static/a/", "impact/a/"))}
    assert keep
    time.sleep(0.01)
    write_group(p, "/impact/b", curves_ds(seed=4))
    write_group(p, "/quasi_static/b/curves", curves_ds(seed=5))
    after = _tree_state(p)
    assert {k: after[k] for k in keep} == keep  # same bytes, same mtimes
    np.testing.assert_array_equal(read_group(p, "/impact/b")["f_crit"].values,
                                  curves_ds(seed=4)["f_crit"].values)


ZARR_KILLER = """
import os, sys, signal, numpy as np, xarray as xr
from afmpipe.core import store, store_zarr
path, when = sys.argv[1], sys.argv[2]
if when == "staging":
    real_stage = store_zarr._stage
    def dying_stage(ds, staging, client=None):
        real_stage(ds, staging, client)
        os.kill(os.getpid(), signal.SIGKILL)
    store_zarr._stage = dying_stage
else:
    real_swap = store_zarr._swap_in
    def dying_swap(staging, target, write_id):
        real_swap(staging, target, write_id)
        os.kill(os.getpid(), signal.SIGKILL)       # after the first group's swap, before the second's
    store_zarr._swap_in = dying_swap
store.write_groups(path, {"/impact/a": xr.Dataset({"force": ("i", np.full(7, 2.0))}),
                          "/impact/c": xr.Dataset({"x": ("i", np.zeros(10))})})
"""


@pytest.mark.parametrize("when", ["staging", "swapping"])
def test_zarr_killed_writer_leaves_every_group_old_or_new(tmp_path, when):
    p = tmp_path / "s.zarr"
    write_groups(p, {"/impact/a": big_ds(), "/impact/b": big_ds()})
    before = _tree_state(p)
    proc = subprocess.run([sys.executable, "-c", ZARR_KILLER, str(p), when], capture_output=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    tree = open_store(p)  # readable at once, without any recovery
    np.testing.assert_array_equal(tree["impact/b"]["force"].values, big_ds()["force"].values)
    a = tree["impact/a"]["force"].values
    if when == "staging":
        assert _tree_state(p) == before  # nothing of the store changed
        np.testing.assert_array_equal(a, big_ds()["force"].values)
    else:
        np.testing.assert_array_equal(a, np.full(7, 2.0))  # the first swap happened, whole
        assert "c" not in tree["impact"].children
    # the next writer finishes the dead one's journal (c arrives) or discards its staging
    write_group(p, "/impact/d", big_ds())
    tree = open_store(p)
    assert ("c" in tree["impact"].children) == (when == "swapping")
    assert not (tmp_path / "s.zarr.staging").exists() and not (tmp_path / "s.zarr.journal.json").exists()


# --- groups streamed block by block (stream_group: the append mode of sweeps) ----------------------


def grid_ds(shape=(7, 5, 3), seed=2):
    """A sweep-like group: numeric variables over three axes (one of names), flags, chunk encodings."""
    rng = np.random.default_rng(seed)
    dims = ("v0", "delta", "liquid")
    ds = xr.Dataset(
        {
            "v3": (dims, rng.normal(size=shape), {"units": "m/s", "long_name": "velocity"}),
            "e_wet": (dims, np.where(rng.random(shape) > 0.8, np.nan, rng.random(shape)), {"units": "1"}),
            "outcome": (dims, rng.integers(0, 4, shape).astype(np.int8),
                        {"flag_values": np.arange(4, dtype=np.int8), "flag_meanings": "a b c d"}),
            "nfev": (dims, rng.integers(0, 10**9, shape), {"units": "1"}),
        },
        coords={"v0": ("v0", np.linspace(0.1, 3, shape[0]), {"units": "m/s"}),
                "delta": ("delta", np.geomspace(1e-5, 1e-3, shape[1]), {"units": "m"}),
                "liquid": ("liquid", np.array(["M5", "M50", "W"][: shape[2]]))},
        attrs={"title": "sweep", "axes": ["v0", "delta", "liquid"], "n": int(np.prod(shape))},
    )  # fmt: skip
    for k in ("v3", "nfev"):
        ds[k].encoding["chunksizes"] = (2, *shape[1:])
    return ds


def _placeholder(ds):
    """``ds`` with its data variables replaced by zero-stride arrays (no values, no memory)."""
    out = ds.copy()
    for k, v in ds.data_vars.items():
        out[k] = xr.Variable(v.dims, np.broadcast_to(np.zeros((), v.dtype), v.shape), v.attrs, v.encoding)
    return out


def _nc_layout(p, group):
    """Each variable's netCDF definition: dtype, dims, chunking, filters, attributes."""
    import netCDF4

    with netCDF4.Dataset(p) as nc:
        g = nc[group]
        return {k: (v.dtype, v.dimensions, v.chunking(), v.filters(),
                    {a: np.asarray(v.getncattr(a)).tolist() for a in sorted(v.ncattrs())})
                for k, v in sorted(g.variables.items())}  # fmt: skip


def test_flat_regions_cover_a_flat_range_exactly():
    from afmpipe.core.store import flat_regions

    rng = np.random.default_rng(5)
    for _ in range(300):
        shape = tuple(int(n) for n in rng.integers(1, 6, rng.integers(1, 5)))
        size = int(np.prod(shape))
        a = int(rng.integers(0, size + 1))
        b = int(rng.integers(a, size + 1))
        values = np.arange(a, b) + 1
        got = np.zeros(shape, dtype=int)
        regions = list(flat_regions(shape, a, b))
        for region, lo, hi in regions:
            got[region] = values[lo:hi].reshape([s.stop - s.start for s in region])
        want = np.zeros(size, dtype=int)
        want[a:b] = values
        np.testing.assert_array_equal(got.reshape(-1), want)
        assert len(regions) <= 2 * len(shape) - 1
        ends = [hi for _, _, hi in regions]
        assert [lo for _, lo, _ in regions] == [0, *ends][: len(regions)]  # in order, without a gap
    with pytest.raises(ValueError):
        list(flat_regions((2, 3), 4, 7))


def test_a_streamed_group_reads_as_if_written_whole(tmp_path):
    from afmpipe.core.store import stream_group

    ds = grid_ds()
    whole, streamed = tmp_path / "whole.nc", tmp_path / "streamed.nc"
    for p in (whole, streamed):
        write_group(p, "/quasi_static/demo/curves", curves_ds())
    write_group(whole, "/impact/g", ds, parameters={"k": 1})
    rng = np.random.default_rng(3)
    cuts = np.unique(np.r_[0, rng.integers(1, ds["v3"].size, 8), ds["v3"].size])
    blocks = list(zip(cuts[:-1], cuts[1:], strict=True))
    rng.shuffle(blocks)  # blocks arrive out of order (as Dask's do)
    with stream_group(streamed, "/impact/g", _placeholder(ds), parameters={"k": 1}) as stream:
        assert sorted(stream.names) == sorted(ds.data_vars)
        for a, b in blocks:
            for k in ds.data_vars:
                stream.write(k, int(a), ds[k].values.reshape(-1)[a:b])
        stream.attrs["late"] = {"counted": 3}
    a_, b_ = read_group(whole, "/impact/g"), read_group(streamed, "/impact/g")
    assert json.loads(b_.attrs.pop("late")) == {"counted": 3}
    for x in (a_, b_):
        x.attrs.pop("written_utc")
    xr.testing.assert_identical(a_, b_)
    for k in ds.variables:
        assert str(dict(a_[k].encoding, source="")) == str(dict(b_[k].encoding, source="")), k
    assert repr(_nc_layout(whole, "/impact/g")) == repr(_nc_layout(streamed, "/impact/g"))  # NaN fills
    curves = "/quasi_static/demo/curves"  # carried over from the open store, as stored
    xr.testing.assert_identical(read_group(whole, curves), read_group(streamed, curves))
    raw_whole, raw_streamed = raw_groups(whole)[curves], raw_groups(streamed)[curves]
    xr.testing.assert_identical(raw_whole, raw_streamed)
    for k, var in raw_whole.variables.items():
        assert str(dict(var.encoding, source="")) == str(dict(raw_streamed[k].encoding, source="")), k
    assert not list(tmp_path.glob(".*.tmp")) and not list(tmp_path.glob("*.lock"))


def test_a_failing_stream_leaves_the_store_as_it_was(tmp_path):
    import hashlib

    from afmpipe.core.store import stream_group

    p = tmp_path / "s.nc"
    write_group(p, "/impact/old", grid_ds())
    before = hashlib.sha256(p.read_bytes()).hexdigest()
    with pytest.raises(ZeroDivisionError):  # the caller's own error passes through as it is
        with stream_group(p, "/impact/new", _placeholder(grid_ds())) as stream:
            stream.write("v3", 0, np.ones(10))
            assert list(tmp_path.glob(".s.nc.*.tmp"))  # the blocks go to the store's temporary copy
            _ = 1 / 0
    assert hashlib.sha256(p.read_bytes()).hexdigest() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.nc"]  # no temporary, no lock left
    with pytest.raises(StoreError, match="not a streamed variable"):
        with stream_group(p, "/impact/new", _placeholder(grid_ds())) as stream:
            stream.write("nope", 0, [1.0])
    with pytest.raises(StoreError, match="outside"):
        with stream_group(p, "/impact/new", _placeholder(grid_ds())) as stream:
            stream.write("v3", 100, np.ones(10))  # 105 values
    assert hashlib.sha256(p.read_bytes()).hexdigest() == before


def test_a_stream_refuses_what_a_write_refuses_before_any_work(tmp_path):
    from afmpipe.core.store import stream_group

    other = tmp_path / "other.nc"
    xr.Dataset({"x": ("i", [1.0, 2.0])}).to_netcdf(other)
    before = other.read_bytes()
    entered = []
    with pytest.raises(StoreError, match="--overwrite"):
        with stream_group(other, "/impact/g", _placeholder(grid_ds())):
            entered.append(1)
    assert not entered and other.read_bytes() == before
    with pytest.raises(StoreError, match="netCDF store only"):
        with stream_group(tmp_path / "s.zarr", "/impact/g", _placeholder(grid_ds())):
            entered.append(1)
    with pytest.raises(StoreError, match="must be numeric"):
        with stream_group(tmp_path / "s.nc", "/impact/g", grid_ds().assign(s=("v0", np.array(list("abcdefg"),
                                                                                             dtype=object)))):
            entered.append(1)
    assert not entered and not (tmp_path / "s.nc").exists()
