"""Sweeps: the Dataset, blocks, the store round trip, Dask against serial, the CLI, the collapse fit."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from afmpipe.core.store import read_group
from impact.chain import OUTCOMES, simulate_batch
from impact.cli import main as impact_main
from impact.scene import Scene
from impact.sweep import OUTPUT_UNITS, collapse_fit, parse_values, sweep, write_sweep

V0 = [0.3, 1.0, 2.5]
DELTA = [2e-5, 5e-4]
LIQ = ["M5", "M50"]
VARS = (
    "v1",
    "v2",
    "v3",
    "de_wet",
    "de_wet_paper",
    "de_dissipated",
    "de_budget",
    "e_wet",
    "stokes",
    "outcome",
)


@pytest.fixture(scope="module")
def small():
    return sweep(v0=V0, delta=DELTA, liquid=LIQ, rtol=1e-8, chunk=5)


def test_dataset_layout_units_and_attrs(small):
    ds = small
    assert list(ds.dims) == ["v0", "delta", "liquid"]
    assert ds.sizes == {"v0": 3, "delta": 2, "liquid": 2}
    assert list(ds["liquid"].values) == LIQ
    for name in VARS:
        assert name in ds and ds[name].dims == ("v0", "delta", "liquid")
        assert ds[name].attrs.get("units", "1") == OUTPUT_UNITS[name]
    assert ds["v0"].attrs["units"] == "m/s" and ds["delta"].attrs["units"] == "m"
    assert ds.attrs["solver"] == "batch" and ds.attrs["rtol"] == 1e-8
    assert ds["outcome"].attrs["flag_meanings"].split() == list(OUTCOMES)


def test_values_match_the_per_impact_reference_path(small):
    # each grid point solved on its own by the scipy DOP853 reference path
    for iv, v0 in enumerate(V0):
        for il, liq in enumerate(LIQ):
            for idl, delta in enumerate(DELTA):
                p = Scene.make(liq, v0=v0, delta=delta).params()
                ref = simulate_batch(p, rtol=1e-11, method="DOP853")
                pt = small.isel(v0=iv, delta=idl, liquid=il)
                assert OUTCOMES[int(pt["outcome"])] == ref.outcome[0]
                assert float(pt["v3"]) == pytest.approx(ref.v3[0], abs=1e-6 * v0)
                assert float(pt["de_wet"]) == pytest.approx(ref.de_wet[0], abs=1e-6 * ref.e0[0])


def test_stokes_numbers_pinned_by_the_spec(small):
    # St = 343 v0 in M5, 32.8 v0 in M50 for the paper's sphere
    st = small["stokes"].isel(delta=0)
    np.testing.assert_allclose(st.sel(liquid="M5").values / np.array(V0), 343, rtol=2e-3)
    np.testing.assert_allclose(st.sel(liquid="M50").values / np.array(V0), 32.8, rtol=2e-3)


def test_blocks_do_not_change_the_result(small):
    # equal to round-off (BLAS may sum the stages in another order for another block width)
    whole = sweep(v0=V0, delta=DELTA, liquid=LIQ, rtol=1e-8, chunk=10_000)
    for name in VARS:
        np.testing.assert_allclose(whole[name].values, small[name].values, rtol=1e-11, atol=1e-18)


def test_store_round_trip(tmp_path, small):
    path = tmp_path / "study.nc"
    group = write_sweep(path, "grid", small)
    assert group == "/impact/grid"
    back = read_group(path, group)
    xr.testing.assert_identical(back[list(VARS)].drop_attrs(), small[list(VARS)].drop_attrs())
    assert back["de_wet"].attrs["units"] == "J"
    assert back.attrs["solver"] == "batch"
    prov = json.loads(back.attrs["parameters"])
    assert prov["axes"]["liquid"] == LIQ and prov["axes"]["v0"] == V0
    assert "software_version" in back.attrs and "git_commit" in back.attrs


def test_other_axes_and_liquid_properties():
    ds = sweep(Scene.make("M5", v0=1.0), e_dry=[0.0, 0.9], mu=[4.6e-3, 0.2], chunk=3)
    assert ds.sizes == {"e_dry": 2, "mu": 2}
    assert np.all(ds["outcome"].sel(e_dry=0.0).values == OUTCOMES.index("captured"))
    assert float(ds["stokes"].sel(e_dry=0.9, mu=0.2)) == pytest.approx(2580 * 5.5e-3 / (9.0 * 0.2), rel=1e-3)


def test_dask_two_worker_cluster_equals_serial(small):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as c:
        with distributed.Client(c) as client:
            ds = sweep(v0=V0, delta=DELTA, liquid=LIQ, rtol=1e-8, chunk=5, scheduler=client)
    assert ds.attrs["scheduler"] != "serial"
    for name in VARS:
        np.testing.assert_array_equal(ds[name].values, small[name].values)


def test_cli_sweep_writes_the_store(tmp_path, capsys):
    path = tmp_path / "s.nc"
    rc = impact_main(
        ["sweep", "--store", str(path), "--name", "cli", "--v0", "0.5,1", "--delta", "0.1 mm,0.5 mm",
         "--liquid", "M5,M50", "--set", "e_dry=0.9", "--json"]
    )  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["group"] == "/impact/cli" and out["n_impacts"] == 8
    ds = read_group(path, "/impact/cli")
    np.testing.assert_allclose(ds["delta"].values, [1e-4, 5e-4])
    np.testing.assert_allclose(ds["v2"].values, -0.9 * ds["v1"].values)


def test_parse_values():
    assert parse_values("lin:0:1:3") == [0.0, 0.5, 1.0]
    np.testing.assert_allclose(parse_values("log:1e-5:1e-3:3"), [1e-5, 1e-4, 1e-3])
    assert parse_values("10 um, 2 mm", "m") == pytest.approx([1e-5, 2e-3])
    assert parse_values("M5,M50") == ["M5", "M50"]


def test_collapse_fit_recovers_known_coefficients():
    # generated truth: dE_wet/E0 = a x^2 + b x + c with x = 1/St, plus tiny noise
    rng = np.random.default_rng(3)
    st = np.geomspace(20, 2000, 60)
    a, b, c = 120.0, 9.0, 0.05
    e0 = np.full(st.size, 1e-3)
    y = a / st**2 + b / st + c + 1e-6 * rng.standard_normal(st.size)
    ds = xr.Dataset(
        {
            "stokes": ("i", st),
            "e0": ("i", e0),
            "de_wet": ("i", y * e0),
            "outcome": ("i", np.zeros(st.size, np.int8)),
        }
    )
    fit = collapse_fit(ds)
    assert fit["a"] == pytest.approx(a, rel=1e-3) and fit["b"] == pytest.approx(b, rel=1e-3)
    assert fit["c"] == pytest.approx(c, abs=1e-5) and fit["r2"] > 0.999999


def test_a_sweep_of_the_model_collapses(small):
    fit = collapse_fit(small)
    assert fit["n"] >= 8 and np.isfinite([fit["a"], fit["b"], fit["c"]]).all()
    # the rebounds and the least-squares coefficients, found another way (numpy.polyfit)
    reb = small["outcome"].values.ravel() == OUTCOMES.index("rebound")
    assert fit["n"] == int(reb.sum())
    x = 1.0 / small["stokes"].values.ravel()[reb]
    y = (small["de_wet"].values / small["e0"].values).ravel()[reb]
    np.testing.assert_allclose([fit["a"], fit["b"], fit["c"]], np.polyfit(x, y, 2), rtol=1e-8)


@pytest.mark.slow
def test_dask_local_cluster_of_processes_by_name(small):
    pytest.importorskip("distributed")
    ds = sweep(v0=V0, delta=DELTA, liquid=LIQ, rtol=1e-8, chunk=5, scheduler="local:2")
    assert ds.attrs["scheduler"] == "local:2"
    for name in VARS:
        np.testing.assert_array_equal(ds[name].values, small[name].values)


def test_a_sweep_streamed_from_dask_blocks_equals_the_serial_one(tmp_path, small):
    """Blocks that straddle the store's chunks and arrive out of order from Dask land at their place."""
    from impact.sweep import sweep_to_store

    distributed = pytest.importorskip("distributed")
    path = tmp_path / "s.nc"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as c, distributed.Client(c) as client:  # fmt: skip
        out = sweep_to_store(path, "dask", v0=V0, delta=DELTA, liquid=LIQ, rtol=1e-8, chunk=5,
                             scheduler=client)
    assert not out.data_vars and dict(out.sizes) == dict(small.sizes)  # values are in the store only
    got = read_group(path, "/impact/dask")
    for name in OUTPUT_UNITS:
        np.testing.assert_array_equal(got[name].values, small[name].values)
        assert got[name].encoding["chunksizes"] == (1, 2, 2)  # slabs of the first axis (~chunk impacts)
    def parsed(value):  # the store holds a dict attribute as JSON
        return json.loads(value) if isinstance(value, str) else value

    for key in ("outcome_counts", "failures", "ca_beyond_range", "n_impacts"):
        assert out.attrs[key] == small.attrs[key], key
        assert parsed(got.attrs[key]) == parsed(small.attrs[key]), key


def test_the_sweep_memory_bench_runs_impact_sweep_on_its_grids(tmp_path):
    from impact.bench_sweep import GRIDS, format_table, sweep_argv
    from impact.cli import build_parser

    for n in GRIDS:
        args = build_parser().parse_args(sweep_argv(n, tmp_path / "s.nc", "local:2"))
        assert len(parse_values(args.v0)) * len(parse_values(args.delta)) * len(args.liquid.split(",")) == n
        assert args.scheduler == "local:2" and args.rtol == 1e-6 and args.json
    with pytest.raises(ValueError):
        sweep_argv(12345, tmp_path / "s.nc")
    row = {"n": 10**6, "scheduler": "local:2", "wall_s": 1.0, "sweep_s": 0.5, "main_peak_mb": 280.0,
           "ratio": 1.01, "main_anon_peak_mb": 140.0, "tree_peak_mb": 900.0, "store_mb": 57.0}
    line = "| 1e+06 | LocalCluster (local:2) | 1.0 | 0.5 | 280 | 1.010 | 140 | 900 | 57.0 |"
    assert line in format_table([row])
    assert impact_main(["bench", "--sweep-memory", "--sweep-sizes", "5"]) == 2
