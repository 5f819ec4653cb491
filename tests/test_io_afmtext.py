"""afmpipe's own text format: round trip, units, calibration, errors with line and field."""

from __future__ import annotations

import io
from datetime import datetime, timedelta, timezone
from types import SimpleNamespace

import numpy as np
import pytest

from afmpipe.core.errors import AfmpipeError, DataError, FormatError, MetadataError
from afmpipe.curves import SEGMENTS, calibrate
from afmpipe.io import read_curves
from afmpipe.io.afmtext import parse_afmtext, write_afmtext
from afmpipe.manifest import FileGroup


def _curve(n=200):
    h = np.r_[np.linspace(1e-6, 0.0, n // 2), np.linspace(0.0, 1e-6, n - n // 2)]
    d = np.sin(np.arange(n) / 7.0) * 1e-2
    seg = np.r_[np.full(n // 2, "approach"), np.full(n - n // 2, "retract")]
    return h, d, seg


def test_round_trip_volts(tmp_path):
    h, d, seg = _curve()
    p = write_afmtext(
        tmp_path / "c.txt", piezo_height=h, deflection=d, segment=seg, time=np.arange(h.size) * 1e-3,
        acquired=datetime(2026, 3, 1, 10, 15, 30, 250000), spring_constant=40.0,
        deflection_sensitivity=50e-9, metadata={"instrument": "CSPM5500", "truth_f_crit": "1e-7 N"},
    )
    ds = read_curves(p, FileGroup("*.txt", timezone="Asia/Shanghai"))
    assert ds.sizes == {"curve": 1, "sample": h.size}
    np.testing.assert_allclose(ds.piezo_height, h, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(ds.deflection_raw, d, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(ds.force, d * 50e-9 * 40.0, rtol=1e-9, atol=1e-20)
    assert list(ds.segment.values) == [SEGMENTS[s] for s in seg]
    assert ds.raw_unit.item() == "V" and ds.spring_constant.item() == 40.0
    assert ds.spring_constant_source.item() == "file" and ds.sensitivity.item() == pytest.approx(50e-9)
    assert ds.length.item() == h.size and ds.format.item() == "afmtext"
    # Shanghai is UTC+8, no DST
    assert ds.acquired.values[0] == np.datetime64("2026-03-01T02:15:30.250", "ns")
    assert "CSPM5500" in ds.metadata.item() and len(ds.file_sha256.item()) == 64
    assert ds.force.attrs["units"] == "N" and ds.piezo_height.attrs["units"] == "m"
    # recalibration needs no re-read
    ds2 = calibrate(ds, spring_constant=20.0)
    np.testing.assert_allclose(ds2.force, ds.force / 2)
    ds3 = calibrate(ds, sensitivity=25e-9, source="recalibrated")  # F = V s k
    np.testing.assert_allclose(ds3.force, d * 25e-9 * 40.0, rtol=1e-9, atol=1e-20)
    assert ds3.sensitivity_source.item() == "recalibrated" and ds3.spring_constant_source.item() == "file"


def test_units_and_aware_time(tmp_path):
    h, d, seg = _curve(50)
    aware = datetime(2026, 3, 1, 10, 0, tzinfo=timezone(timedelta(hours=2)))
    p = write_afmtext(tmp_path / "c.txt", piezo_height=h, deflection=d * 1e-9, segment=seg,
                      acquired=aware, deflection_unit="nN", height_unit="um")
    ds = read_curves(p, FileGroup("*", timezone="America/New_York", clock_offset=5.0))
    assert ds.raw_unit.item() == "N"
    np.testing.assert_allclose(ds.force, d * 1e-9, rtol=1e-9)
    # the file's own offset wins over the zone; the clock offset still applies
    assert ds.acquired.values[0] == np.datetime64("2026-03-01T07:59:55", "ns")
    assert np.isnan(ds.time.values).all()


def test_integer_segments_and_metres(tmp_path):
    h, d, _ = _curve(40)
    p = write_afmtext(tmp_path / "c.txt", piezo_height=h, deflection=d * 1e-9,
                      segment=np.r_[np.zeros(20, int), np.full(20, 2)], deflection_unit="nm",
                      spring_constant="0.1 N/m")
    ds = read_curves(p)
    np.testing.assert_allclose(ds.force, d * 1e-9 * 0.1, rtol=1e-9)


def test_manifest_calibration_override_and_fill(tmp_path):
    h, d, seg = _curve(40)
    p = write_afmtext(tmp_path / "c.txt", piezo_height=h, deflection=d, segment=seg,
                      spring_constant=40.0, deflection_sensitivity=50e-9)
    probe = SimpleNamespace(spring_constant=10.0, deflection_sensitivity=None, calibration="override")
    ds = read_curves(p, session=SimpleNamespace(probe=probe))
    assert ds.spring_constant.item() == 10.0 and ds.spring_constant_source.item() == "manifest"
    assert ds.sensitivity_source.item() == "file"
    probe = SimpleNamespace(spring_constant=10.0, deflection_sensitivity=None, calibration="fill")
    ds = read_curves(p, session=SimpleNamespace(probe=probe))
    assert ds.spring_constant.item() == 40.0 and ds.spring_constant_source.item() == "file"


def test_missing_calibration_names_the_manifest_key(tmp_path):
    h, d, seg = _curve(40)
    p = write_afmtext(tmp_path / "c.txt", piezo_height=h, deflection=d, segment=seg,
                      deflection_sensitivity=50e-9)
    with pytest.raises(MetadataError) as e:
        read_curves(p)
    assert e.value.key == "probe.spring_constant" and "spring_constant" in e.value.one_line()
    p = write_afmtext(tmp_path / "c.txt", piezo_height=h, deflection=d, segment=seg, spring_constant=1.0)
    with pytest.raises(MetadataError) as e:
        read_curves(p)
    assert e.value.key == "probe.deflection_sensitivity"


GOOD = (
    "# afmpipe-force-curve: 1\n# spring_constant: 1 N/m\n# columns: piezo_height deflection segment\n"
    "# units: nm nN 1\n"
)


@pytest.mark.parametrize(
    "text, kind, line, needle",
    [
        (GOOD + "1 2 approach\n3 x retract\n", FormatError, 6, "not a number"),
        (GOOD + "1 2 approach\n3 4\n", FormatError, 6, "fields"),
        (GOOD + "1 2 approach\n3 4 sideways\n", FormatError, None, "unknown segment"),
        (GOOD, FormatError, 5, "no data rows"),
        (GOOD.replace("nN 1", "nN"), FormatError, 4, "units for"),
        (GOOD.replace("nN", "kg") + "1 2 approach\n", FormatError, 4, "column deflection"),
        (GOOD.replace(": 1\n", ": 2\n", 1), FormatError, 1, "version"),
        (GOOD.replace("1 N/m", "lots") + "1 2 approach\n", FormatError, 2, "not a number"),
        (GOOD.replace("1 N/m", "-1 N/m") + "1 2 approach\n", FormatError, 2, "positive"),
        ("# afmpipe-force-curve: 1\n# acquired: yesterday\n" + GOOD[25:] + "1 2 approach\n",
         MetadataError, 2, "ISO 8601"),
        ("hello\n", FormatError, 1, "not an afmpipe"),
        (GOOD + "1 2 approach\n\x00\x00", FormatError, 6, "NUL"),
    ],
)
def test_errors_name_line_and_field(tmp_path, text, kind, line, needle):
    p = tmp_path / "bad.txt"
    p.write_bytes(text.encode("utf-8"))
    with pytest.raises(kind) as e:
        parse_afmtext(p)
    assert needle in e.value.one_line()
    if line is not None:
        assert e.value.line == line
    assert str(p) in e.value.one_line()


def test_not_utf8(tmp_path):
    p = tmp_path / "bad.txt"
    p.write_bytes(GOOD.encode() + b"1 2 approach\n3 4 retr\xe9ct\n")
    with pytest.raises(AfmpipeError):
        parse_afmtext(p)


def test_all_nan_is_a_data_error(tmp_path):
    p = tmp_path / "nan.txt"
    p.write_text(GOOD + "nan nan approach\nnan nan retract\n")
    with pytest.raises(DataError):
        read_curves(p)


@pytest.mark.parametrize("n", [200, 12_000])  # segments factorised / parsed as categories
@pytest.mark.parametrize("edit", ["tabs", "double spaces", "leading and trailing spaces", "CRLF",
                                  "upper-case words"])
def test_any_whitespace_reads_like_the_writers_single_spaces(tmp_path, n, edit):
    """The reader's fast path (a single space, as written) and its fallback (any whitespace) give
    the same curve."""
    h, d, seg = _curve(n)
    path = write_afmtext(tmp_path / "a.txt", piezo_height=h, deflection=d, segment=seg,
                         time=np.arange(n) * 1e-3, spring_constant=40.0, deflection_sensitivity=50e-9)
    ref = parse_afmtext(path)[0]
    head, body = path.read_bytes().split(b"# units:", 1)
    units, rows = body.split(b"\n", 1)
    rows = {
        "tabs": lambda b: b.replace(b" ", b"\t"),
        "double spaces": lambda b: b.replace(b" ", b"  "),
        "leading and trailing spaces": lambda b: b.replace(b"\n", b" \n  "),
        "CRLF": lambda b: b.replace(b"\n", b"\r\n"),
        "upper-case words": lambda b: b.replace(b"retract", b"RETRACT"),
    }[edit](rows)
    other = tmp_path / "b.txt"
    other.write_bytes(head + b"# units:" + units + b"\n" + rows)
    got = parse_afmtext(other)[0]
    for name in ("piezo_height", "deflection", "segment", "time"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)


def test_a_field_that_is_no_number_is_named_after_the_fast_path_fails(tmp_path):
    h, d, seg = _curve()
    path = write_afmtext(tmp_path / "a.txt", piezo_height=h, deflection=d, segment=seg)
    lines = path.read_text().split("\n")
    first = next(i for i, s in enumerate(lines) if s and not s.startswith("#"))
    lines[first + 3] = lines[first + 3].replace(" ", " x", 1)
    path.write_text("\n".join(lines))
    with pytest.raises(FormatError) as err:
        parse_afmtext(path)
    assert err.value.line == first + 4 and "not a number" in err.value.message


def test_a_line_longer_than_the_limit_is_named_wherever_it_lies():
    from afmpipe.io._text import check_line_length

    limit = 100
    ok_lines = [b"x" * limit] * 50  # every line at the limit: accepted
    check_line_length(b"\n".join(ok_lines), "f", limit)
    check_line_length(b"\n".join(ok_lines) + b"\n", "f", limit)
    for at in (0, 1, 25, 49):
        lines = list(ok_lines)
        lines[at] = b"y" * (limit + 1 + at)
        with pytest.raises(FormatError) as err:
            check_line_length(b"\n".join(lines), "f", limit)
        assert err.value.line == at + 1 and f"{limit + 1 + at} bytes" in err.value.message



def test_a_large_file_hashed_beside_its_parse_is_its_sha256(tmp_path):
    """A file over HASH_THREAD_BYTES is hashed on the second thread: the stored sha256 is the file's
    (hashlib of its bytes, computed here apart), and a damaged large file still fails clearly."""
    import hashlib

    from afmpipe.io import HASH_THREAD_BYTES

    n = 60_000
    seg = np.r_[np.zeros(n // 2, int), np.full(n - n // 2, 2)]
    h = np.r_[np.linspace(1e-6, 0, n // 2), np.linspace(0, 1e-6, n - n // 2)]
    p = write_afmtext(tmp_path / "big.txt", piezo_height=h,
                      deflection=np.random.default_rng(1).normal(0, 1e-2, n), segment=seg,
                      spring_constant=40.0, deflection_sensitivity=50e-9)
    data = p.read_bytes()
    assert len(data) >= HASH_THREAD_BYTES
    assert read_curves(p).file_sha256.item() == hashlib.sha256(data).hexdigest()
    bad = tmp_path / "bad.txt"
    bad.write_bytes(data[: len(data) // 2] + b"1.0 nonsense 2.0 3\n" + data[len(data) // 2:])
    with pytest.raises(FormatError):
        read_curves(bad)



@pytest.mark.parametrize("engine", ["odd", "absent"])
def test_read_columns_falls_back_to_public_pandas(monkeypatch, engine):
    """read_columns uses pandas' parser engine directly; if a pandas release returns something else
    from it (or has no such engine), the columns still come from the public reader, equal to
    read_csv's, not from a reader the engine has already emptied."""
    import pandas as pd

    from afmpipe.io import _text

    block = b"1 2.5 0\n3 4.5 2\n5 6.5 2\n"
    real = pd.read_csv
    want = real(io.BytesIO(block), sep=" ", header=None)

    class Absent:  # an engine without read(); closing still reaches the real one
        def __init__(self, inner):
            self.inner = inner

        def close(self):
            self.inner.close()

    class Odd(Absent):  # an engine whose read() consumes the block and returns another shape
        def read(self, *a):
            self.inner.read()
            return "not the tuple of pandas 2"

    def patched(*args, **kwargs):
        reader = real(*args, **kwargs)
        if kwargs.get("iterator"):
            reader._engine = (Odd if engine == "odd" else Absent)(reader._engine)
        return reader

    monkeypatch.setattr(_text.pd, "read_csv", patched)
    cols = _text.read_columns(block, sep=" ", header=None)
    assert list(cols) == list(want.columns)
    for c in want.columns:
        np.testing.assert_array_equal(cols[c], want[c].to_numpy())
