"""The compiled kernels of :mod:`afmpipe.pulloff` against independent NumPy computations.

The pull-off results themselves are checked against truth and real curves in ``test_pulloff.py``
and ``test_pulloff_real.py``; these tests pin the building blocks whose failure would be subtle:
the medians (quickselect, the masked median's +inf padding), the end of a short
least-squares line, and the one pass of block means.
"""

from __future__ import annotations

import numpy as np
import pytest

from afmpipe.pulloff import _kernels as K

P = K.settings_vector()


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 16, 31, 32, 126, 127, 500])
def test_medians_match_numpy(n):
    rng = np.random.default_rng(n)
    for trial in range(30):
        a = rng.integers(0, 4, n).astype(float) if trial % 2 else rng.normal(size=n)  # ties, or none
        assert K._median_select(a.copy(), n) == np.median(a)
    assert np.isnan(K._median_select(np.zeros(3), 0))


def test_masked_median_orders_nan_after_the_padding_as_a_sorted_row_does():
    rng = np.random.default_rng(1)
    for _ in range(300):
        nb = int(rng.integers(1, 33))
        a = rng.normal(size=nb)
        a[rng.random(nb) < 0.1] = np.nan
        mask = rng.random(nb) < 0.7
        # the reference: the masked values among +inf pads, sorted (NaN last), middle of the count
        row = np.sort(np.where(mask, a, np.inf))
        cnt = int(mask.sum())
        ref = np.nan if cnt == 0 else 0.5 * (row[(cnt - 1) // 2] + row[cnt // 2])
        got = K._masked_median(a, mask, np.empty(nb))
        assert (np.isnan(ref) and np.isnan(got)) or got == ref


def test_line_at_is_the_end_of_the_least_squares_line():
    rng = np.random.default_rng(2)
    vals = rng.normal(size=(50, 16)).cumsum(1)
    ok = rng.random((50, 16)) < 0.8
    ok[0] = False  # no sample: NaN
    ok[1] = False
    ok[1, 5] = True  # one sample: its value
    at = rng.uniform(0, 15, 50)
    got = np.array([K._line_end(vals[i], ok[i], 16, at[i], 7.5) for i in range(50)])
    assert np.isnan(got[0]) and got[1] == pytest.approx(vals[1, 5])
    for i in range(2, 50):
        cols = np.flatnonzero(ok[i])
        if cols.size >= 2:
            ref = np.polyval(np.polyfit(cols, vals[i, cols], 1), at[i])
            assert got[i] == pytest.approx(ref, rel=1e-9, abs=1e-9)


def _blocks_of(y, z, bf, nf):
    """The block pass of every row (:func:`_block_row`), stacked."""
    n, fine = y.shape[0], 4
    nb = nf // fine
    rows = {k: [] for k in ("fmean", "fz", "bmean", "zmean", "bmean0", "zmean0", "bvalid", "kend")}
    for i in range(n):
        a = {k: np.empty(nf if k in ("fmean", "fz") else nb) for k in rows if k not in ("bvalid", "kend")}
        a["bvalid"] = np.empty(nb, dtype=bool)
        a["kend"] = K._block_row(y, z, i, bf, nf, fine, a["fmean"], a["fz"], a["bmean"], a["zmean"],
                                 a["bmean0"], a["zmean0"], a["bvalid"])
        for k in rows:
            rows[k].append(a[k])
    return {k: np.array(v) for k, v in rows.items()}


def test_block_means_are_the_means_of_the_blocks():
    rng = np.random.default_rng(3)
    y = rng.normal(size=(7, 2 * 4 * 8 * 3))
    z = np.cumsum(rng.uniform(0.5, 1.5, y.shape), axis=1)
    y[2, 11] = np.nan  # one NaN sample: its fine and coarse block are invalid, the others not
    y[4, -3] = np.nan  # in the last block: kend is the block before
    got = _blocks_of(y, z, 8, 24)
    fmean = y.reshape(7, 24, 8).mean(2)
    assert got["fmean"] == pytest.approx(fmean, nan_ok=True)
    fz = 0.5 * (z[:, 0::8] + z[:, 7::8])
    assert got["fz"] == pytest.approx(np.where(np.isfinite(fmean), fz, np.nan), nan_ok=True)
    bmean = fmean.reshape(7, 6, 4).mean(2)
    assert got["bmean"] == pytest.approx(bmean, nan_ok=True)
    assert got["zmean"] == pytest.approx(0.5 * (fz[:, 0::4] + fz[:, 3::4]))
    assert got["bmean0"] == pytest.approx(np.where(np.isfinite(bmean), bmean, 0.0))
    assert np.isnan(got["fmean"][2, 1]) and np.isfinite(got["fmean"]).sum() == got["fmean"].size - 2
    assert not got["bvalid"][2, 0] and got["bvalid"].sum() == got["bvalid"].size - 2
    assert list(got["kend"]) == [5, 5, 5, 5, 4, 5, 5]


def _longest_true_run(cond):
    """The independent reference: the longest run of True, by splitting the row at its False."""
    return max((len(r) for r in "".join("1" if c else "0" for c in cond).split("0")), default=0)


def test_rail_runs_and_saturation_against_a_plain_reference():
    """The rail at an extreme: the longest run of valid samples equal to it (0 under RAIL_RUN equal
    samples), and saturation: a rail of RAIL_QUANTISATION x (the tail's longest equal run + 1)."""
    from afmpipe.pulloff.settings import RAIL_QUANTISATION, RAIL_RUN

    rng = np.random.default_rng(5)
    b, seen = 8, set()
    for _ in range(300):
        lr = int(rng.integers(4 * b, 8 * b))
        y = np.round(rng.normal(size=lr) * rng.uniform(0.3, 3))  # ties everywhere
        y[rng.random(lr) < 0.05] = np.nan
        if rng.random() < 0.5:  # a rail at the top of contact
            y[int(rng.integers(0, 3)): int(rng.integers(4, 2 * b))] = 9.0
        ok = np.isfinite(y)
        for lowest in (True, False):
            ext = np.nanmin(y) if lowest else np.nanmax(y)
            hit = ok & (y == ext)
            ref = _longest_true_run(hit) if hit.sum() >= RAIL_RUN else 0
            assert K._rail_run(y, ok, lr, lowest, P) == ref
        head = y[: 2 * b]
        top = _longest_true_run(np.isfinite(head) & (head == np.nanmax(head)))
        top = top if (head == np.nanmax(head)).sum() >= RAIL_RUN else 0
        kend = lr // b - 1
        tail = y[(kend - 1) * b: (kend + 1) * b]
        same = np.isfinite(tail[1:]) & np.isfinite(tail[:-1]) & (tail[1:] == tail[:-1])
        need = max(RAIL_RUN, RAIL_QUANTISATION * (_longest_true_run(same) + 1))
        bottom = float(rng.integers(0, 30))
        got = K._saturated(y[None, :], 0, kend, b, bottom, P, np.empty(2 * b), np.empty(2 * b, dtype=bool))
        assert got == (bottom >= need or top >= need)
        seen.add(bool(got))
    assert seen == {True, False}


def test_the_kernels_are_cached_on_disk():
    """The compiled code is reused by the next process (numba's ``cache=True``)."""
    for name in ("pulloff_rows", "approach_means"):
        assert getattr(K, name)._cache.__class__.__name__ != "NullCache", name


def test_chunks_on_threads_give_the_serial_result(monkeypatch):
    """A chunk's result depends on its rows only: threads change nothing, to the bit."""
    import afmpipe.pulloff.core as core
    from afmpipe.pulloff import pulloff_arrays
    from afmpipe.synth import synth_retract_curves

    rng = np.random.default_rng(4)
    sc = synth_retract_curves(rng.uniform(0.2e-6, 2e-6, 700), 512, 30.0, rng=rng, kind="multi")
    monkeypatch.setattr(core, "CHUNK", 128)
    monkeypatch.setattr(core, "THREADS", 1)
    serial = pulloff_arrays(sc.force, sc.piezo_height)
    monkeypatch.setattr(core, "THREADS", 3)
    threaded = pulloff_arrays(sc.force, sc.piezo_height)
    for key, val in serial.items():
        np.testing.assert_array_equal(threaded[key], val, err_msg=key)


def test_single_rise_against_array_operations():
    """The coarse test of the events against the same rule written with array operations."""
    rng = np.random.default_rng(6)
    n, nb = 400, 32
    br = np.cumsum(rng.normal(size=(n, nb)), axis=1) - rng.uniform(0, 6, (n, 1))
    br[rng.random((n, nb)) < 0.02] = np.nan
    k_free = rng.integers(0, nb, n)
    thr = rng.uniform(0.5, 4, n)
    low = 0.35 * thr[:, None]
    cand = np.zeros((n, nb), dtype=bool)
    with np.errstate(invalid="ignore"):
        lag2, bend = br[:, 2:] - br[:, :-2], br[:, 2:] - 2 * br[:, 1:-1] + br[:, :-2]
        cand[:, 1:-1] = ((lag2 > low) | (bend > low)) & (br[:, :-2] < -low)
    cand &= np.arange(nb)[None, :] < np.where(k_free > 0, k_free + 2, nb)[:, None]
    starts = cand[:, 1:] & ~cand[:, :-1]
    ref = (starts.sum(1) + cand[:, 0] <= 1) & (cand.sum(1) <= 3)
    line, zeros, scratch = np.zeros(7), np.zeros(nb), np.empty(nb)  # a zero baseline: br itself
    got = np.array([K._single_rise(br[i], zeros, line, k_free[i], thr[i], 0.35, scratch) for i in range(n)])
    np.testing.assert_array_equal(got, ref)
    assert 0 < ref.sum() < n


@pytest.mark.parametrize("name, value, key", [("WELL_MODEL", 0.2, "f_crit_err"),
                                              ("SMOOTH_NOISE", 0.5, "f_crit"), ("HUBER_C", 0.2, "baseline")])
def test_a_changed_setting_changes_the_result_in_the_same_process(monkeypatch, name, value, key):
    """The kernels take the settings as an argument (not as globals frozen into the cached machine
    code): a setting changed in this process changes the next result, and restoring it restores
    the result."""
    from afmpipe.pulloff import pulloff_arrays, settings
    from afmpipe.synth import synth_retract_curves

    rng = np.random.default_rng(8)
    sc = synth_retract_curves(rng.uniform(0.2e-6, 2e-6, 60), 512, 10.0, rng=rng, kind="slow_recovery",
                              tilt=rng.uniform(-0.1, 0.1, 60))
    before = pulloff_arrays(sc.force, sc.piezo_height)[key]
    assert name in K.SETTINGS
    monkeypatch.setattr(settings, name, value)
    changed = pulloff_arrays(sc.force, sc.piezo_height)[key]
    monkeypatch.undo()
    again = pulloff_arrays(sc.force, sc.piezo_height)[key]
    finite = np.isfinite(before) & np.isfinite(changed)
    assert finite.sum() > 30 and not np.allclose(before[finite], changed[finite], rtol=1e-6, atol=0)
    np.testing.assert_array_equal(again, before)


def test_no_setting_is_frozen_into_the_kernels():
    """No compiled kernel reads a name of the settings module as a global (numba would freeze its
    value into the cached code): each comes through the settings vector."""
    from afmpipe.pulloff import settings

    names = {n for n in vars(settings) if n.isupper()}
    kernels = [f for f in vars(K).values() if hasattr(f, "py_func")]
    assert len(kernels) > 30
    for f in kernels:
        assert not names & set(f.py_func.__code__.co_names), f.__name__


def test_a_curve_result_is_its_own_rows_when_others_are_unusable():
    """Curves left out of the analysis (no retract) change nothing of the others' results: the
    chunks, the approach's ends and the selection of usable rows line up (the path a force map with
    a few broken curves takes)."""
    from afmpipe.bench.pulloff import _force_map_arrays
    from afmpipe.pulloff.core import pulloff_arrays

    _, force, z, seg = _force_map_arrays(np.random.default_rng(3), 3000, 2048)
    whole = pulloff_arrays(force, z, seg)
    broken = [5, 1500, 2999]
    seg_b = seg.copy()
    seg_b[broken] = 0  # approach only: no retract
    part = pulloff_arrays(force, z, seg_b)
    keep = np.setdiff1d(np.arange(force.shape[0]), broken)
    assert np.isnan(part["f_crit"][broken]).all()
    for key, values in whole.items():
        np.testing.assert_array_equal(part[key][keep], values[keep], err_msg=key)
