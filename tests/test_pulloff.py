"""Pull-off force against the generator's truth, the quality flags, the Dataset contract, real files."""

from __future__ import annotations

import inspect
import re
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from afmpipe.curves import QUALITY_FLAGS, SEGMENTS
from afmpipe.pulloff import METHODS, extract_pulloff, pulloff_arrays
from afmpipe.synth import generate_session, retract_dataset, synth_retract_curves

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "raw_data" / "demo_session"
F = QUALITY_FLAGS
#: The generator's random-walk noise std as a fraction of the white sigma (its default).
LF_FRACTION = inspect.signature(synth_retract_curves).parameters["lf_fraction"].default
DEFECT_FLAGS = ("no_retract", "no_free_baseline", "not_detached", "saturated", "multiple_events", "low_snr",
                "no_contact", "no_adhesion")


def _curves(n, snr, *, kind="clean", tilt=0.0, drift=0.0, seed=0, m=1024):
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.2e-6, 2.0e-6, n)
    if isinstance(tilt, str):  # "random": uniform in +-10 % of F_crit
        tilt, drift = rng.uniform(-0.1, 0.1, n), rng.uniform(-0.1, 0.1, n)
    return synth_retract_curves(f, m, snr, tilt=tilt, drift=drift, kind=kind, rng=rng)


def _rel(res, sc):
    return np.abs(res["f_crit"] / sc.f_crit - 1.0)


# ----------------------------------------------------------------------------- accuracy vs truth
@pytest.mark.parametrize("shape", ["clean", "tilt+drift", "tilt_max"])
@pytest.mark.parametrize("snr, bound", [(10, 0.05), (50, 0.01), (200, 0.01), (1000, 0.01)])
def test_default_method_meets_the_accuracy_targets(shape, snr, bound):
    if shape == "clean":
        sc = _curves(400, snr, seed=snr)
    elif shape == "tilt+drift":
        sc = _curves(400, snr, tilt="random", seed=snr + 1)
    else:  # tilt and drift both at +-10 % of F_crit over the retract
        sign = np.where(np.arange(400) % 2, 1.0, -1.0)
        sc = _curves(400, snr, tilt=0.1 * sign, drift=0.1 * sign[::-1], seed=snr + 2)
    res = pulloff_arrays(sc.force, sc.piezo_height)
    rel = _rel(res, sc)
    assert np.isfinite(rel).all()
    assert np.median(rel) <= bound, f"median |error| {np.median(rel):.4f} at S/N {snr} ({shape})"


def test_fit_beats_the_raw_minimum_and_both_methods_run():
    sc = _curves(400, 10, seed=5)
    med = {m: np.median(_rel(pulloff_arrays(sc.force, sc.piezo_height, method=m), sc)) for m in METHODS}
    assert set(med) == {"fit", "min"}
    assert med["fit"] < 0.05 < med["min"]  # the raw minimum is biased by the noise's extreme
    with pytest.raises(ValueError, match="unknown pull-off method"):
        pulloff_arrays(sc.force, sc.piezo_height, method="magic")


def test_multi_event_curves_keep_the_main_rupture():
    sc = _curves(400, 100, kind="multi", tilt="random", seed=9)
    res = pulloff_arrays(sc.force, sc.piezo_height)
    assert np.median(_rel(res, sc)) < 0.01
    assert np.mean(res["n_events"] == sc.n_events) > 0.85


def test_uncertainty_is_calibrated_against_truth():
    for snr in (10, 50, 1000):
        sc = _curves(1500, snr, seed=100 + snr)
        res = pulloff_arrays(sc.force, sc.piezo_height)
        z = (res["f_crit"] - sc.f_crit) / res["f_crit_err"]
        assert 0.8 < np.std(z) < 1.25, (snr, np.std(z))
        # the noise estimate: the generator's total sigma, white and random-walk parts in quadrature
        assert np.median(res["noise"] / sc.noise) == pytest.approx(np.hypot(1.0, LF_FRACTION), abs=0.05)
        assert np.median(res["snr"] / snr) == pytest.approx(1.0, abs=0.08)


# ------------------------------------------------------------------------------------- flags
def _flag_rate(res, name):
    return float(np.mean((res["quality"] & F[name]) > 0))


@pytest.mark.parametrize(
    "kind, flag",
    [("not_detached", "not_detached"), ("saturated", "saturated"), ("multi", "multiple_events"),
     ("no_free", "no_free_baseline")],
)
def test_each_flag_is_raised_on_its_defect(kind, flag):
    sc = _curves(300, 50, kind=kind, seed=zlib.crc32(kind.encode()) % 1000)
    res = pulloff_arrays(sc.force, sc.piezo_height)
    assert _flag_rate(res, flag) >= 0.9, (kind, _flag_rate(res, flag))
    if flag in ("not_detached", "no_free_baseline"):
        assert np.isnan(res["f_crit"]).all()
    others = [f for f in DEFECT_FLAGS if f not in (flag, "low_snr")]
    if kind == "saturated":
        others.remove("multiple_events")  # the clipped bottom may leave a second step
    for other in others:
        assert _flag_rate(res, other) <= 0.02, (kind, other, _flag_rate(res, other))


def test_low_snr_no_retract_and_uncalibrated_flags():
    sc = _curves(400, 4.0, seed=3)
    res = pulloff_arrays(sc.force, sc.piezo_height)
    finite = np.isfinite(res["f_crit"])
    # at S/N 4 a pull-off is above the noise (F_crit kept) but below min_snr; a few retract-only
    # curves start within the noise of the baseline (0.5 F_crit of push is 2 sigma): no_contact
    assert finite.mean() >= 0.8 and ((res["quality"][finite] & F["low_snr"]) > 0).mean() >= 0.9
    sc = _curves(6, 50, seed=4)
    ds = retract_dataset(sc, no_retract=[1, 4])
    ds["raw_unit"][2] = "V"  # volts but no sensitivity: cannot be calibrated
    res = extract_pulloff(ds)
    q = res["quality"].values
    assert (q[[1, 4]] & F["no_retract"]).all() and np.isnan(res["f_crit"].values[[1, 4]]).all()
    assert q[2] & F["uncalibrated"] and np.isnan(res["f_crit"].values[2])
    assert not (q[[0, 3, 5]]).any()


def test_false_flag_rate_on_clean_curves(capsys):
    rates = {}
    for snr in (10, 50, 1000):
        sc = _curves(2000, snr, tilt="random", seed=snr + 77)
        res = pulloff_arrays(sc.force, sc.piezo_height)
        rates[snr] = float(np.mean(res["quality"] != 0))
        assert rates[snr] <= 0.01, rates
    with capsys.disabled():
        print(f"\nfalse-flag rate on clean curves (tilt/drift +-10 %): {rates}")


# -------------------------------------------------------------- the shapes real instruments show
def _kind(kind, n, snr, seed, m=1024, tilt=True):
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.2e-6, 2.0e-6, n)
    t = rng.uniform(-0.1, 0.1, n) if tilt else 0.0
    d = rng.uniform(-0.1, 0.1, n) if tilt else 0.0
    return synth_retract_curves(f, m, snr, tilt=t, drift=d, kind=kind, rng=rng)


def test_the_deepest_level_not_the_last_tooth_of_a_sawtooth():
    """A tether's deepest tooth is neither the contact line's rupture nor the last one (20-35 %
    shallower): F_crit is the deepest, f_last the last, and every tooth is an event."""
    sc = _kind("tether", 300, 300, seed=31)
    res = pulloff_arrays(sc.force, sc.piezo_height)
    assert np.median(_rel(res, sc)) < 0.005
    assert np.median(np.abs(res["f_last"] / sc.f_last - 1)) < 0.05
    assert np.all(sc.f_last < 0.85 * sc.f_crit)  # the generator's last tooth is shallower
    assert np.mean(res["n_events"] == sc.n_events) > 0.9 and (sc.n_events >= 3).all()
    span = sc.detach_height - sc.deepest_height
    assert np.median(np.abs(res["deepest_height"] - sc.deepest_height) / span) < 0.05
    assert np.median(np.abs(res["detach_height"] - sc.detach_height)) < 0.05 * np.median(sc.detach_height)


@pytest.mark.parametrize("kind, bound", [("smooth", 0.01), ("slow_recovery", 0.015), ("quantised", 0.01),
                                         ("narrow_dip", 0.025)])
def test_wells_dips_and_exports(kind, bound):
    """A smooth well, one that recovers slowly, a quantised export and a dip narrower than a block
    (25 samples of a 5000-sample retract) at S/N 100."""
    m = 5000 if kind == "narrow_dip" else 1024
    sc = _kind(kind, 200, 100, seed=zlib.crc32(kind.encode()) % 997, m=m)  # str hash() varies per run
    res = pulloff_arrays(sc.force, sc.piezo_height)
    assert np.isfinite(res["f_crit"]).all()
    assert np.median(_rel(res, sc)) < bound, (kind, np.median(_rel(res, sc)))
    assert _flag_rate(res, "saturated") == 0.0  # a quantised minimum is not a rail
    assert _flag_rate(res, "multiple_events") <= 0.02


def test_quantised_exports_are_rarely_taken_for_a_rail():
    """Across seeds, a quantised export (S/N 100) is flagged ``saturated`` at a rate of at most 1 in
    2000 curves: a well's flat bottom sits on one quantum for as long as the free part's longest run
    now and then (3 curves in 24 000 were seen: a known false-positive rate, not zero)."""
    flagged = 0
    for seed in range(20):
        sc = _kind("quantised", 200, 100, seed=seed, m=1024)
        flagged += int(((pulloff_arrays(sc.force, sc.piezo_height)["quality"] & F["saturated"]) > 0).sum())
    assert flagged <= 2, flagged


def _last_fall(y: np.ndarray) -> np.ndarray:
    """Per curve, the largest fall between neighbouring samples among the ten before its deepest one
    (the local line's step, which the half-step refinement may extend the level by)."""
    i = np.clip(y.argmin(1), 10, y.shape[1] - 1)
    idx = i[:, None] + np.arange(-10, 1)[None, :]
    seg = np.take_along_axis(y, idx, 1)
    return np.maximum((seg[:, :-1] - seg[:, 1:]).max(1), 0.0)


def test_pulloff_force_is_positive_or_nan_and_never_below_the_samples():
    """F_crit > 0 or NaN, never <= 0; the deepest level is never below the deepest sample by more
    than 3 noise sigmas and half a sample step of the contact line (the sub-sample refinement)."""
    for kind in ("clean", "multi", "tether", "narrow_dip", "smooth", "no_contact", "quantised"):
        for snr in (3, 20, 1000):
            sc = _kind(kind, 100, snr, seed=snr)
            res = pulloff_arrays(sc.force, sc.piezo_height)
            f = res["f_crit"]
            assert not (f <= 0).any(), (kind, snr)
            ok = np.isfinite(f)
            level = res["baseline"] - f
            floor = sc.force.min(1) - 3 * res["noise"] - 0.5 * _last_fall(sc.force)
            assert (level[ok] >= floor[ok] - 1e-18).all(), (kind, snr)


def test_no_contact_is_flagged_and_has_no_pull_off():
    """A ramp that turns above the sample, only the lever's ringing on its retract: never a pull-off
    force, whether the approach is recorded or not."""
    from afmpipe.synth import CurveTruth, forward_curve

    sc = _kind("no_contact", 300, 50, seed=5)
    res = pulloff_arrays(sc.force, sc.piezo_height)
    # without an approach a tilted ramp may also read as not detached, or a noise dip as a weak
    # (low S/N) pull-off: never as a clean one
    assert np.isnan(res["f_crit"]).mean() >= 0.95
    assert not (np.isfinite(res["f_crit"]) & (res["quality"] == 0)).any()
    assert _flag_rate(res, "no_contact") >= 0.7
    # at high S/N a baseline tilted down toward the far end lies above the far end's level all
    # along: no contact line (once ~10 % of such ramps read as a clean pull-off of the ringing)
    for snr, seed in ((300, 7), (1000, 8)):
        sc = _kind("no_contact", 400, snr, seed)
        res = pulloff_arrays(sc.force, sc.piezo_height)
        assert np.isfinite(res["f_crit"]).mean() <= 0.01, snr
    rng = np.random.default_rng(6)
    curves = [forward_curve(CurveTruth(f_crit=1e-6, stiffness=40.0, push=0.5e-6, ramp_top=100e-9,
                                       n_samples=800, noise=2e-8, tilt=float(t), kind="no_contact"), rng)
              for t in rng.uniform(-1e-7, 1e-7, 60)]
    y = np.stack([c.force for c in curves])
    z = np.stack([c.z for c in curves])
    seg = np.stack([c.segment for c in curves])
    res = pulloff_arrays(y, z, seg)
    assert (res["n_approach"] == 800).all() and np.isnan(res["f_crit"]).all()
    assert _flag_rate(res, "no_contact") >= 0.95  # the approach settles it (or no adhesion is found)


def test_no_adhesion_gives_nan_not_zero():
    """A contact line that meets the baseline and goes straight on to the free part."""
    rng = np.random.default_rng(7)
    n, m = 100, 1024
    z = np.tile(np.linspace(0.0, 100e-9, m), (n, 1))
    y = np.where(z < 30e-9, 40.0 * (30e-9 - z), 0.0) + 2e-9 * rng.standard_normal((n, m))
    res = pulloff_arrays(y, z)
    assert np.isnan(res["f_crit"]).mean() >= 0.95 and not (res["f_crit"] <= 0).any()
    assert _flag_rate(res, "no_adhesion") >= 0.95 and _flag_rate(res, "no_contact") == 0.0


def test_a_missing_or_one_point_approach_is_noted_not_an_error():
    sc = _curves(20, 100, seed=12)
    n, m = sc.force.shape
    seg = np.full((n, m), SEGMENTS["retract"], np.int8)
    seg[:, 0] = SEGMENTS["approach"]  # a 1-point approach: no evidence either way
    res = pulloff_arrays(sc.force, sc.piezo_height, seg)
    assert (res["n_approach"] == 1).all() and np.isfinite(res["f_crit"]).all()
    assert not (res["quality"] & F["no_contact"]).any()


def test_the_deepest_level_estimator_bias_is_bounded(capsys):
    """The estimator's bias (median of F_est / F_true - 1) on the generator, per shape, at S/N 300
    where the noise no longer hides it: within 0.5 % (``afmpipe bench pulloff`` tabulates it)."""
    bias = {}
    for kind in ("clean", "smooth", "tether", "narrow_dip", "slow_recovery", "quantised"):
        sc = _kind(kind, 400, 300, seed=41, m=5000 if kind == "narrow_dip" else 1024, tilt=False)
        res = pulloff_arrays(sc.force, sc.piezo_height)
        bias[kind] = float(np.nanmedian(res["f_crit"] / sc.f_crit - 1))
    with capsys.disabled():
        print("\ndeepest-level bias at S/N 300: "
              + ", ".join(f"{k} {100 * v:+.3f} %" for k, v in bias.items()))
    assert all(abs(v) < 0.005 for v in bias.values()), bias


# ----------------------------------------------------------------------------- Dataset contract
def test_dataset_output_units_carry_over_and_quality_or():
    sc = _curves(5, 100, seed=2)
    ds = retract_dataset(sc)
    ds["acquired"] = ("curve", np.array(["2026-03-02T01:00:00"] * 5, dtype="datetime64[ns]"))
    ds["rh"] = ("curve", np.linspace(2, 85, 5), {"units": "percent"})
    ds["plateau"] = ("curve", np.arange(5))
    ds["file"] = ("curve", np.array([f"c{i}.txt" for i in range(5)], dtype=object))
    ds["quality"] = ("curve", np.array([0, F["rh_transition"], 0, 0, F["no_rh"]], dtype=np.uint16))
    res = extract_pulloff(ds)
    assert res.sizes == {"curve": 5}
    for name, unit in (("f_crit", "N"), ("f_crit_err", "N"), ("detach_height", "m"), ("noise", "N"),
                       ("deepest_height", "m"), ("f_last", "N"), ("baseline", "N"), ("baseline_slope", "N/m"),
                       ("contact_force", "N"), ("n_approach", "1"), ("n_events", "1")):
        assert res[name].attrs["units"] == unit, name
    assert (res["n_approach"].values == 0).all()  # retract-only curves: noted, not an error
    assert np.isfinite(res["f_crit"].values).all()
    assert res["quality"].attrs["flag_meanings"].split()[0] == "no_retract"
    assert res["quality"].values[1] & F["rh_transition"] and res["quality"].values[4] & F["no_rh"]
    np.testing.assert_array_equal(res["time"].values, ds["acquired"].values)
    for name in ("rh", "plateau", "file", "spring_constant", "raw_unit"):
        np.testing.assert_array_equal(res[name].values, ds[name].values)
    assert res.attrs["pulloff_method"] == "fit"


def test_volts_are_calibrated_with_the_datasets_k_and_sensitivity():
    sc = _curves(20, 100, seed=8)
    k, s = 40.0, 50e-9
    ds = retract_dataset(sc)
    ds["deflection_raw"] = (("curve", "sample"), sc.force / (k * s))
    ds["raw_unit"] = ("curve", np.full(20, "V", dtype=object))
    ds["sensitivity"] = ("curve", np.full(20, s))
    in_volts = extract_pulloff(ds)
    in_newtons = extract_pulloff(retract_dataset(sc))
    np.testing.assert_allclose(in_volts["f_crit"], in_newtons["f_crit"], rtol=1e-9)
    ds["sensitivity"] = ("curve", np.full(20, 2 * s))  # a recalibration doubles every force
    np.testing.assert_allclose(extract_pulloff(ds)["f_crit"], 2 * in_newtons["f_crit"], rtol=1e-9)


def test_ragged_and_reversed_curves_give_the_same_answers():
    a = _curves(7, 80, seed=21, m=1024)
    b = _curves(5, 80, seed=22, m=600)
    whole = xr.concat([retract_dataset(a), _pad(retract_dataset(b), 1024)], dim="curve")
    res = extract_pulloff(whole)
    ra, rb = extract_pulloff(retract_dataset(a)), extract_pulloff(retract_dataset(b))
    np.testing.assert_allclose(res["f_crit"].values, np.concatenate([ra["f_crit"], rb["f_crit"]]), rtol=1e-12)
    # approach + retract, the retract stored far -> contact in some rows (a vendor's order)
    y = np.concatenate([a.force[:, ::-1], a.force], axis=1)
    z = np.concatenate([a.piezo_height[:, ::-1], a.piezo_height], axis=1)
    seg = np.zeros(y.shape, np.int8)
    seg[:, 1024:] = SEGMENTS["retract"]
    y[:3, 1024:] = y[:3, 1024:][:, ::-1]
    z[:3, 1024:] = z[:3, 1024:][:, ::-1]
    full = pulloff_arrays(y, z, seg)
    np.testing.assert_allclose(full["f_crit"], ra["f_crit"].values, rtol=1e-12)


def test_a_curves_result_does_not_depend_on_the_other_curves():
    """Bit for bit: the chunks of the Dask extraction (and of the core) hold other curves, some with
    gaps, so no fast path for a chunk without them may round differently."""
    rng = np.random.default_rng(3)
    parts = [synth_retract_curves(rng.uniform(0.2e-6, 2e-6, 12), 1024, 30, rng=rng, kind=kind,
                                  tilt=rng.uniform(-0.1, 0.1, 12))
             for kind in ("clean", "tether", "narrow_dip", "slow_recovery", "quantised", "no_contact")]
    y = np.concatenate([np.concatenate([p.force[:, ::-1], p.force], 1) for p in parts])
    z = np.concatenate([np.concatenate([p.piezo_height[:, ::-1], p.piezo_height], 1) for p in parts])
    seg = np.zeros(y.shape, np.int8)
    seg[:, 1024:] = SEGMENTS["retract"]
    y[5, 2000:], z[5, 2000:] = np.nan, np.nan  # a short retract
    y[17, 1500] = np.nan  # a gap in a retract
    y[30, 10:20] = np.nan  # and in an approach
    full = pulloff_arrays(y, z, seg)
    for idx in (np.array([5]), np.array([0, 1, 2]), np.arange(10, 40, 3), np.arange(40, 72)):
        part = pulloff_arrays(y[idx], z[idx], seg[idx])
        for key, val in part.items():
            np.testing.assert_array_equal(val, full[key][idx], err_msg=key)


def _pad(ds, n):
    have = ds.sizes["sample"]
    out = {}
    for name, var in ds.data_vars.items():
        if "sample" in var.dims:
            fill = -1 if var.dtype.kind == "i" else np.nan
            arr = np.full((var.shape[0], n), fill, dtype=var.dtype)
            arr[:, :have] = var.values
            out[name] = (var.dims, arr, var.attrs)
    return ds.assign(out)


# ------------------------------------------------------------------------ demo session + store
@pytest.fixture(scope="module")
def demo_store(tmp_path_factory):
    from afmpipe.pipeline import ingest as ingest_session

    if not DEMO.is_dir():
        pytest.skip("raw_data/demo_session is not committed here")
    store = tmp_path_factory.mktemp("store") / "store.nc"
    ingest_session(DEMO, store)
    return store


def test_extract_cli_writes_curves_group_matching_the_truth(demo_store):
    import pandas as pd

    from afmpipe.cli import main
    from afmpipe.core.store import read_group

    assert main(["extract", "--store", str(demo_store)]) == 0
    res = read_group(demo_store, "/quasi_static/curves")
    for name in ("f_crit", "f_crit_err", "rh", "temperature", "time", "plateau", "quality"):
        assert name in res, name
    assert res["f_crit"].attrs["units"] == "N" and "inputs_sha256" in res.attrs
    truth = pd.read_csv(DEMO / "truth_curves.csv").set_index("file").loc[res["file"].values]
    q = res["quality"].values
    kind = truth["kind"].values
    clean = kind == "clean"
    rel = np.abs(res["f_crit"].values / truth["f_crit"].values - 1)
    # 360-sample ramps: a sample step is 13 nN of force, 6 % of the weakest pull-off
    assert np.median(rel[clean]) < 0.02
    assert np.percentile(rel[clean], 95) < 0.06
    defects = {"no_retract": "no_retract", "not_detached": "not_detached", "saturated": "saturated",
               "multi": "multiple_events"}
    for k, flag in defects.items():
        assert ((q[kind == k] & F[flag]) > 0).all(), k
    bad = sum(F[f] for f in DEFECT_FLAGS)
    assert not (q[clean] & bad).any()
    # the pipeline found the RH the generator set
    assert np.nanmedian(np.abs(res["rh"].values - truth["rh"].values)) < 0.3


# ---------------------------------------------------------------------------------- real files
def _ibw_by_hand(path: Path) -> float:
    """Pull-off of the Asylum curve read independently of afmpipe: the raw wave through igor2,
    Defl [m] x SpringConstant, retract from the note's Indexes, baseline = median of the last
    quarter of the retract, pull-off = baseline - minimum."""
    import igor2.binarywave as bw

    wave = bw.load(str(path))["wave"]
    note = wave["note"].decode("latin-1", "replace")
    k = float(re.search(r"SpringConstant:\s*([-\d.eE+]+)", note).group(1))
    idx = [int(v) for v in re.search(r"Indexes:\s*([\d,]+)", note).group(1).split(",")]
    labels = [lab.decode() for lab in wave["labels"][1] if lab]
    defl = np.asarray(wave["wData"][:, labels.index("Defl")], dtype=float)
    force = defl[idx[1] : idx[2] + 1] * k
    tail = force[-len(force) // 4 :]
    return float(np.median(tail) - force.min())


def test_asylum_sin_pull_off_confirmed_by_an_independent_reading(real_data):
    from afmpipe.io import read_curves

    path = real_data / "afm" / "fmt-igor-fd_SiN_FD_plot.ibw"
    if not path.is_file():
        pytest.skip("the Asylum file is absent")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = extract_pulloff(read_curves(path))
    f = float(res["f_crit"].values[0])
    by_hand = _ibw_by_hand(path)
    assert by_hand == pytest.approx(12.9e-9, rel=0.02)
    assert f == pytest.approx(by_hand, rel=0.02)
    assert int(res["n_events"].values[0]) == 1 and int(res["quality"].values[0]) == 0
    assert res["snr"].values[0] > 100


@pytest.mark.parametrize(
    "name, n_events",
    [("fmt-tab-fd_version_0.13.3.tab", 2), ("fmt-hdf5-fd_version_0.13.3.h5", 2),
     ("fmt-jpk-fd_spot3-0192.jpk-force", 1), ("fmt-jpk-fd_flipsign_2015.05.22-15.31.49.352.jpk-force", 1)],
)
def test_real_rupture_event_counts(real_data, name, n_events):
    """The JPK CellHesion curve (afmformats' tab and HDF5 exports of one measurement) unbinds in
    steps (plateau, step, plateau); the JPK single curves have one sharp jump-off."""
    from afmpipe.io import read_curves

    path = real_data / "afm" / name
    if not path.is_file():
        pytest.skip(f"{name} is absent")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = extract_pulloff(read_curves(path))
    got = int(res["n_events"].values[0])
    if n_events > 1:
        assert got >= n_events and res["quality"].values[0] & F["multiple_events"]
    else:
        assert got == 1
    assert float(res["f_crit"].values[0]) > 0


def test_demo_generation_is_small_enough_to_commit(tmp_path):
    truth = generate_session(tmp_path / "s", seed=1, n_curves=30, n_samples=360)
    size = sum(p.stat().st_size for p in (tmp_path / "s").rglob("*") if p.is_file())
    assert size / truth.n_curves < 21_000  # bytes per curve: 240 curves stay under 5 MB


def test_bench_pulloff_quick_json(tmp_path, capsys):
    import json

    from afmpipe.bench.pulloff import SHAPES
    from afmpipe.cli import main

    assert main(["bench", "pulloff", "--quick", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert np.isfinite(out["ratio_to_numpy_pass"]) and out["ratio_to_numpy_pass"] > 0
    assert out["force_map"]["numpy_pass"] == "force.min(axis=1)"
    rows = out["accuracy"]
    assert {r["method"] for r in rows} == set(METHODS) and {r["snr"] for r in rows} == {3.0, 10.0, 1000.0}
    assert {r["shape"] for r in rows} == set(SHAPES)
    assert {"bias", "flagged", "usable"} <= set(rows[0])
    assert (tmp_path / "bench_pulloff.json").is_file() and (tmp_path / "bench_pulloff.txt").is_file()
