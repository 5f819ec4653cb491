"""``afmpipe bench scale``: the table's rows and columns on a tiny study (timings are printed, never
asserted); the quick size of the command as a slow test."""

from __future__ import annotations

import json

import pytest

from afmpipe.bench.scale import format_table, run_table


def test_run_table_on_a_tiny_study(tmp_path):
    rows = run_table(tmp_path, n_sessions=1, n_curves=24, n_samples=96, backends=("zarr",), dask=(False,))
    (row,) = rows
    assert row["backend"] == "zarr" and row["scheduler"] == "serial"
    assert row["sessions"] == 1 and row["curves_per_session"] == 24
    assert row["wall_median_s"] > 0 and row["peak_rss_mb"] > 10 and row["write_first_s"] > 0
    assert row["write_added_s"] > 0 and row["store_mb"] > 0
    # both sessions (the study's and the one added) are in the store, side by side
    from afmpipe.study import session_names

    assert session_names(tmp_path / "store-zarr-serial.zarr") == ["scale-00", "scale-01"]
    text = format_table(rows)
    assert "zarr" in text and "write +1 s" in text


@pytest.mark.slow
def test_cli_bench_scale_quick(tmp_path, capsys):
    from afmpipe.cli import main

    assert main(["bench", "scale", "--quick", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "bench_scale.json").read_text())
    assert {(r["backend"], r["scheduler"]) for r in rows} == {
        ("netCDF4", "serial"), ("netCDF4", "LocalCluster(2)"), ("zarr", "serial"),
        ("zarr", "LocalCluster(2)")}
    assert "peak RSS MB" in capsys.readouterr().out
