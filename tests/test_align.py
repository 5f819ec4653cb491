"""Alignment: clocks to UTC (known offset across a DST change), interpolation limits, plateaus, flags."""

from __future__ import annotations

from datetime import datetime

import numpy as np
import pytest
import xarray as xr

from afmpipe.align import align, detect_plateaus, instrument_time_to_utc, local_times_to_utc, rh_at
from afmpipe.curves import QUALITY_FLAGS
from afmpipe.io import read_curves
from afmpipe.io.afmtext import write_afmtext
from afmpipe.io.rhlog import read_rh_log
from afmpipe.manifest import Alignment, FileGroup

BERLIN_FAST = FileGroup("*", timezone="Europe/Berlin", clock_offset=90.0)  # clock 90 s ahead


def _log(times, rh, temp=293.15):
    t = np.array(times, dtype="datetime64[ns]")
    return xr.Dataset(
        {"rh": ("time", np.asarray(rh, float)), "temperature": ("time", np.full(t.size, temp)),
         "valid": ("time", np.ones(t.size, bool))},
        coords={"time": t},
    )


def test_clock_to_utc_across_spring_dst_change():
    # Berlin jumps from 02:00 CET to 03:00 CEST on 2026-03-29 (01:00 UTC)
    after = instrument_time_to_utc(datetime(2026, 3, 29, 3, 0, 30), "Europe/Berlin", 90.0)
    before = instrument_time_to_utc(datetime(2026, 3, 29, 1, 59, 30), "Europe/Berlin", 90.0)
    assert after == np.datetime64("2026-03-29T00:59:00", "ns")  # 01:00:30 UTC - 90 s
    assert before == np.datetime64("2026-03-29T00:58:00", "ns")  # 00:59:30 UTC - 90 s
    # the same in the vectorised path used for logs
    both = local_times_to_utc(np.array(["2026-03-29T01:59:30", "2026-03-29T03:00:30"], "datetime64[ns]"),
                              "Europe/Berlin", 90.0)
    assert list(both) == [before, after]


def test_curve_gets_rh_from_the_right_side_of_a_step_across_dst(tmp_path):
    """A curve file written 30 s after the DST jump by a clock running 90 s fast is 60 s before a
    step of the (UTC, correct) RH log; a naive conversion would put it after the step."""
    h = np.r_[np.linspace(1e-6, 0, 50), np.linspace(0, 1e-6, 50)]
    seg = np.r_[np.zeros(50, int), np.full(50, 2)]
    p = write_afmtext(tmp_path / "c.txt", piezo_height=h, deflection=np.zeros(100), segment=seg,
                      acquired=datetime(2026, 3, 29, 3, 0, 30), deflection_unit="nN")
    curves = read_curves(p, BERLIN_FAST)
    assert curves.acquired.values[0] == np.datetime64("2026-03-29T00:59:00", "ns")
    # the log (its own clock in UTC, 10 s sampling): 20 % until 00:59:30 UTC, 60 % from 00:59:40
    t = np.arange(np.datetime64("2026-03-29T00:30:00"), np.datetime64("2026-03-29T01:30:00"),
                  np.timedelta64(10, "s"))
    rh = np.where(t < np.datetime64("2026-03-29T00:59:35"), 20.0, 60.0)
    out, _ = align(curves, _log(t, rh), Alignment(window=20.0))
    assert out.rh.values[0] == pytest.approx(20.0)
    assert out.rh_spread.values[0] == 0.0
    # with the offset forgotten the curve would be 90 s later, on the other side of the step
    naive = read_curves(p, FileGroup("*", timezone="Europe/Berlin"))
    assert align(naive, _log(t, rh), Alignment(window=20.0))[0].rh.values[0] == pytest.approx(60.0)


def test_log_and_curve_clocks_with_offsets(tmp_path):
    # the RH logger's PC clock is 1 h behind (wrong zone setting): clock_offset = -3600 s
    p = tmp_path / "rh.log"
    p.write_text("\n".join(f"2026-03-29 00:{m:02d}:00 RH= {m:.1f} %RH T= 20.0 'C" for m in range(0, 60)))
    log = read_rh_log(p, FileGroup("*", timezone="UTC", clock_offset=-3600.0))
    assert log.time.values[0] == np.datetime64("2026-03-29T01:00:00", "ns")


def test_interpolation_never_crosses_a_long_gap():
    t0 = np.datetime64("2026-01-01T00:00:00", "ns")
    s = np.timedelta64(1, "s")
    lt = np.array([t0, t0 + 60 * s, t0 + 1000 * s])
    v = np.array([10.0, 20.0, 50.0])
    q = np.array([t0 + 30 * s, t0 + 60 * s, t0 + 500 * s, t0 + 100 * s, t0 + 1030 * s, t0 + 2000 * s,
                  t0 - 30 * s, np.datetime64("NaT")])
    got = rh_at(q, lt, v, max_gap=120.0)
    # linear inside; 500 s is mid-gap; 100 s is 40 s after the last sample before the gap (< 60 s)
    expected = [15.0, 20.0, np.nan, 20.0, 50.0, np.nan, 10.0, np.nan]
    np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
    np.testing.assert_allclose(got[~np.isnan(got)], np.array(expected)[~np.isnan(expected)])


def _stepped_log(seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0, 3 * 1800 + 2 * 300, 10.0)  # 30 min plateaus at 20, 40, 60 % with 5 min ramps
    rh = np.interp(t, [0, 1800, 2100, 3900, 4200, 6000], [20, 20, 40, 40, 60, 60])
    rh = np.round(rh + rng.normal(0, 0.05, t.size), 1)  # the logger's 0.1 % resolution
    times = np.datetime64("2026-05-01T08:00:00", "ns") + (t * 1e9).astype("timedelta64[ns]")
    return t, times, rh


def test_plateau_detection_on_a_stepped_log():
    t, times, rh = _stepped_log()
    pid = detect_plateaus(times, rh, rate=0.01, min_duration=120.0, max_gap=120.0, window=60.0)
    assert sorted(set(pid.tolist())) == [-1, 0, 1, 2]
    for k, (a, b) in enumerate([(0, 1800), (2100, 3900), (4200, 6000)]):
        inner = (t > a + 90) & (t < b - 90)
        assert (pid[inner] == k).all()
    ramps = ((t > 1830) & (t < 2070)) | ((t > 3930) & (t < 4170))
    assert (pid[ramps] == -1).all()


def test_plateau_broken_by_a_gap():
    t, times, rh = _stepped_log()
    keep = (t < 600) | (t > 1200)  # a 10-minute hole inside the first plateau
    pid = detect_plateaus(times[keep], rh[keep], max_gap=120.0)
    tk = t[keep]
    before, after = pid[tk == 300][0], pid[tk == 1500][0]
    assert before >= 0 and after >= 0 and before != after


def test_align_flags_and_keeps_every_curve(tmp_path):
    t, times, rh = _stepped_log()
    log = _log(times, rh)
    h = np.r_[np.linspace(1e-6, 0, 20), np.linspace(0, 1e-6, 20)]
    seg = np.r_[np.zeros(20, int), np.full(20, 2)]
    acquired = [600.0, 1950.0, 3000.0, 9000.0, None]  # plateau, ramp, plateau, after the log, no time
    parts = []
    for i, a in enumerate(acquired):
        when = None if a is None else datetime(2026, 5, 1, 8) + (np.timedelta64(int(a), "s")).item()
        p = write_afmtext(tmp_path / f"c{i}.txt", piezo_height=h, deflection=np.zeros(40), segment=seg,
                          acquired=when, deflection_unit="nN")
        parts.append(read_curves(p))
    from afmpipe.io import concat_curves

    curves = concat_curves(parts)
    curves["quality"] = ("curve", np.array([QUALITY_FLAGS["low_snr"], 0, 0, 0, 0], np.uint16))
    out, log_out = align(curves, log)
    assert out.sizes["curve"] == 5 and "plateau" in log_out
    assert out.quality.dtype == np.uint16 and out.quality.attrs["flag_meanings"].split()[6] == "rh_transition"
    q = out.quality.values
    assert list(out.plateau.values) == [0, -1, 1, -1, -1]
    assert q[0] == QUALITY_FLAGS["low_snr"]  # kept, and no RH flag on a plateau
    assert q[1] == QUALITY_FLAGS["rh_transition"]
    assert q[2] == 0
    assert q[3] == q[4] == QUALITY_FLAGS["no_rh"]
    assert out.rh.values[0] == pytest.approx(20.0, abs=0.3) and out.rh.values[2] == pytest.approx(40, abs=0.3)
    assert out.rh_spread.values[1] > 3.0 > out.rh_spread.values[0]
    assert np.isnan(out.rh.values[3]) and np.isnan(out.temperature.values[4])
    assert out.rh.attrs["units"] == "percent" and out.temperature.attrs["units"] == "K"
