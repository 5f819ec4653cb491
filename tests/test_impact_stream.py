"""Sweeps that stream into the store: the same values as in memory, flat memory, a killed or failed
sweep leaves the previous store as it was, and the CLI's --overwrite."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from impact import sweep as sweep_mod
from impact.cli import main as impact_main
from impact.scene import Scene
from impact.sweep import OUTPUT_UNITS, sweep, sweep_to_store

AXES = {"v0": np.linspace(0.2, 3.0, 6), "delta": np.geomspace(1e-5, 2e-3, 5), "liquid": ["M5", "M50"]}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_streamed_sweep_equals_the_in_memory_one(tmp_path):
    mem = sweep(Scene(), rtol=1e-7, chunk=7, **AXES)
    store = tmp_path / "s.nc"
    sweep_to_store(store, "grid", Scene(), rtol=1e-7, chunk=7, **AXES)
    got = xr.open_dataset(store, group="/impact/grid")
    for k in OUTPUT_UNITS:
        np.testing.assert_array_equal(got[k].values, mem[k].values)
        assert got[k].dims == mem[k].dims
    assert got.attrs["n_impacts"] == 60
    assert [p.name for p in tmp_path.iterdir() if "staging" in p.name] == []  # staging removed


def test_a_failing_sweep_leaves_the_previous_store_and_no_staging(tmp_path, monkeypatch):
    store = tmp_path / "s.nc"
    sweep_to_store(store, "old", Scene(), rtol=1e-6, chunk=20, **AXES)
    before = _sha(store)
    calls = {"n": 0}
    real = sweep_mod.solve_block

    def broken(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("the machine went away")
        return real(*args, **kwargs)

    monkeypatch.setattr(sweep_mod, "solve_block", broken)
    with pytest.raises(RuntimeError):
        sweep_to_store(store, "new", Scene(), rtol=1e-6, chunk=20, **AXES)
    assert _sha(store) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.nc"]  # no staging, no lock file left


def _big_sweep(store) -> str:
    """Python code of a sweep into ``store`` long enough (40 000 impacts at rtol 1e-10) to be caught
    streaming."""
    return ("import numpy as np; from impact.sweep import sweep_to_store; from impact.scene import Scene; "
            f"sweep_to_store({str(store)!r}, 'big', Scene(), rtol=1e-10, chunk=50, "
            "v0=np.linspace(0.2, 3, 200), delta=np.geomspace(1e-5, 2e-3, 100), liquid=['M5', 'M50'])")


def _wait_for_temporary_copy(proc, folder, timeout: float = 300) -> list:
    """The store's temporary copy once the sweep ``proc`` streams into it (it must still be running)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        staged = list(folder.glob(".s.nc.*.tmp"))
        if staged:
            return staged
        assert proc.poll() is None, "the sweep ended before it streamed"
        time.sleep(0.2)
    raise AssertionError(f"no temporary copy of the store after {timeout} s")


def test_a_killed_sweep_leaves_the_previous_store_intact(tmp_path):
    store = tmp_path / "s.nc"
    sweep_to_store(store, "old", Scene(), rtol=1e-6, chunk=20, **AXES)
    before = _sha(store)
    proc = subprocess.Popen([sys.executable, "-c", _big_sweep(store)])
    try:
        staged = _wait_for_temporary_copy(proc, tmp_path)  # kill it once it streams blocks into the copy
        time.sleep(1.5)  # some blocks
        assert proc.poll() is None, "the sweep ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert staged
    assert _sha(store) == before
    groups = xr.open_datatree(store).groups
    assert "/impact/old" in groups and "/impact/big" not in groups
    # the next write takes the dead writer's lock over and removes its temporary copy
    sweep_to_store(store, "small", Scene(), rtol=1e-6, chunk=20, v0=[0.5, 1.0])
    assert not list(tmp_path.glob(".s.nc.*.tmp"))
    assert {"/impact/old", "/impact/small"} <= set(xr.open_datatree(store).groups)


def test_the_store_is_locked_while_a_sweep_streams(tmp_path):
    from afmpipe.core.errors import StoreLockedError
    from afmpipe.core.store import write_group

    store = tmp_path / "s.nc"
    sweep_to_store(store, "old", Scene(), rtol=1e-6, chunk=20, **AXES)
    before = _sha(store)
    proc = subprocess.Popen([sys.executable, "-c", _big_sweep(store)])
    try:
        _wait_for_temporary_copy(proc, tmp_path)
        with pytest.raises(StoreLockedError, match=str(proc.pid)):
            write_group(store, "/impact/other", xr.Dataset({"x": ("i", [1.0])}))
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert _sha(store) == before


def test_sweep_refuses_a_file_that_is_not_a_store_unless_overwrite(tmp_path, capsys):
    other = tmp_path / "other.nc"
    xr.Dataset({"x": ("i", [1.0, 2.0])}).to_netcdf(other)
    argv = ["sweep", "--store", str(other), "--name", "g", "--v0", "0.5,1", "--delta", "1e-4",
            "--no-progress"]
    assert impact_main(argv) == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err
    assert impact_main([*argv, "--overwrite"]) == 0
    assert "/impact/g" in xr.open_datatree(other).groups
    backups = [p for p in tmp_path.iterdir()
               if p.name != "other.nc" and "other.nc" in p.name and "lock" not in p.name]  # fmt: skip
    assert backups, "the replaced file is kept as a backup"
