"""The afmformats adapter's fixes, the generic column reader, and the registry's choices."""

from __future__ import annotations

import zipfile
from types import SimpleNamespace

import numpy as np
import pytest

from afmpipe.core.errors import AfmpipeError, FormatError, ManifestError, MetadataError
from afmpipe.io import READERS, pick_reader, read_curves
from afmpipe.io.afmformats_adapter import _check_si
from afmpipe.io.afmtext import write_afmtext
from afmpipe.manifest import FileGroup

K = SimpleNamespace(
    probe=SimpleNamespace(spring_constant=0.1, deflection_sensitivity=50e-9, calibration="fill")
)


@pytest.mark.parametrize("suffix, content", [
    (".jpk-force", b"PK\x03\x04" + b"\x00" * 100),  # a broken zip
    (".ibw", b"\x05\x00" + bytes(range(256)) * 4),  # a broken Igor wave
    (".h5", b"\x89HDF\r\n\x1a\n" + b"\x00" * 300),  # a broken HDF5 file
])
def test_afmformats_errors_become_ours(tmp_path, suffix, content):
    p = tmp_path / f"bad{suffix}"
    p.write_bytes(content)
    with pytest.raises(AfmpipeError) as e:  # never afmformats' BaseException-derived errors
        read_curves(p, None, K)
    assert str(p) in e.value.one_line()
    # translated by the adapter, not caught by the readers' safety net (afmpipe.io._util.guard)
    assert not getattr(e.value, "unexpected", False), e.value.one_line()


def test_jpk_archive_without_curves(tmp_path):
    p = tmp_path / "empty.jpk-force"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("header.properties", "nothing=here\n")
    with pytest.raises(FormatError):
        read_curves(p, None, K)


def test_si_labelled_field_in_other_units_is_refused():
    _check_si(np.array([1e-6, 2e-6]), "height (piezo)", 1e-2, "metres", "f")
    with pytest.raises(FormatError) as e:
        _check_si(np.array([1500.0, 20.0]), "height (piezo)", 1e-2, "metres", "f")  # nanometres
    assert e.value.key == "height (piezo)" and "cannot be metres" in e.value.message


def test_missing_calibration_filled_from_the_manifest(real_data):
    p = real_data / "afm" / "fmt-jpk-fd_single-modified_2023.jpk-force"
    with pytest.raises(MetadataError) as e:
        read_curves(p)
    assert e.value.key == "probe.spring_constant"
    ds = read_curves(p, None, K)
    assert ds.spring_constant.values[0] == 0.1 and ds.spring_constant_source.values[0] == "manifest"
    assert ds.sensitivity_source.values[0] == "file"  # 89.3 nm/V stays the file's


def test_registry_picks_by_content_not_suffix(tmp_path):
    h = np.r_[np.linspace(1e-6, 0, 20), np.linspace(0, 1e-6, 20)]
    p = write_afmtext(tmp_path / "curve.csv", piezo_height=h, deflection=np.zeros(40),
                      segment=np.r_[np.zeros(20, int), np.full(20, 2)], deflection_unit="nN")
    assert pick_reader(p, p.read_bytes()[:4096]).name == "afmtext"
    assert read_curves(p).format.values[0] == "afmtext"
    q = tmp_path / "unknown.txt"
    q.write_text("just some words\n")
    with pytest.raises(FormatError) as e:
        read_curves(q)
    assert "format" in e.value.hint
    with pytest.raises(ManifestError):
        read_curves(p, FileGroup("*", format="no-such-format"))
    assert {"afmtext", "jpk", "ibw", "jpk-text", "bruker-ascii", "afm-workshop", "chiaro", "ntmdt", "zip",
            "columns", "afmformats-hdf5", "afmformats-tab"} <= set(READERS)


def _columns(tmp_path, text, **group):
    p = tmp_path / "export.csv"
    p.write_text(text)
    return read_curves(p, FileGroup("*", **group), K)


def test_generic_columns(tmp_path):
    text = ("Instrument X export\n\nZ [um];Defl (nm);Phase\n"
            "1,0;0,0;ext\n0,5;0,0;ext\n0,0;10,0;ext\n0,5;-2,0;ret\n")
    ds = _columns(tmp_path, text, columns={"Z [um]": "piezo_height", "Defl (nm)": "deflection",
                                           "Phase": "segment"},
                  options={"delimiter": ";", "decimal": ","})
    np.testing.assert_allclose(ds.piezo_height.values, [1e-6, 0.5e-6, 0.0, 0.5e-6])
    np.testing.assert_allclose(ds.force.values, np.array([0, 0, 10e-9, -2e-9]) * 0.1)
    assert list(ds.segment.values) == [0, 0, 0, 2] and ds.raw_unit.values[0] == "m"
    # no segment column: split at the closest approach; Z growing toward the sample
    ds = _columns(tmp_path, "z,f\n0,0\n5,1\n10,5\n5,-1\n0,0\n",
                  columns={"z": "piezo_height", "f": "deflection"},
                  options={"units": {"z": "nm", "f": "nN"}, "height_grows_toward_sample": True,
                           "acquired": "2026-01-01T12:00:00"})
    assert list(ds.segment.values) == [0, 0, 0, 2, 2]
    assert ds.acquired.values[0] == np.datetime64("2026-01-01T12:00:00", "ns")


@pytest.mark.parametrize("text, group, kind, needle", [
    ("a,b\n1,2\n", {"columns": {"x": "piezo_height", "b": "deflection"}}, FormatError, "no header row"),
    ("a,b\n1,2\n", {"columns": {"a": "piezo_height", "b": "deflection"}}, FormatError, "no unit"),
    ("a (nm),b (V)\n1,2\n3,x\n", {"columns": {"a (nm)": "piezo_height", "b (V)": "deflection"}},
     FormatError, "not a number"),
    ("a (nm),b (V)\n1,2\n", {"columns": {"a (nm)": "height_of_tip", "b (V)": "deflection"}},
     ManifestError, "unknown"),
    ("a (nm),b (kg)\n1,2\n", {"columns": {"a (nm)": "piezo_height", "b (kg)": "deflection"}},
     FormatError, "kg"),
])
def test_generic_columns_errors(tmp_path, text, group, kind, needle):
    with pytest.raises(kind) as e:
        _columns(tmp_path, text, **group)
    assert needle in e.value.one_line()


def test_override_mode_hands_the_manifest_values_to_afmformats(real_data, monkeypatch):
    import afmpipe.io.afmformats_adapter as adapter

    calls = []
    real = adapter._load
    monkeypatch.setattr(adapter, "_load", lambda p, o: calls.append(dict(o)) or real(p, o))
    over = SimpleNamespace(probe=SimpleNamespace(spring_constant=0.1, deflection_sensitivity=None,
                                                 calibration="override"))
    ds = read_curves(real_data / "afm" / "fmt-jpk-fd_single-modified_2023.jpk-force", None, over)
    assert calls == [{"spring constant": 0.1}]  # one load, not a failing one first
    assert ds.spring_constant_source.values[0] == "manifest" and ds.sensitivity_source.values[0] == "file"


def test_igor_header_declaring_more_than_the_file_is_refused_before_loading(real_data, tmp_path):
    """A damaged BinHeader5 (dimLabelsSize of ~2 GB in a 42 kB file) made igor2 allocate it whole."""
    import struct

    src = real_data / "afm" / "fmt-igor-fd_SiN_FD_plot.ibw"
    data = bytearray(src.read_bytes())
    assert struct.unpack("<h", data[:2])[0] == 5  # version 5, little-endian
    data[36:40] = struct.pack("<i", 2**31 - 1)  # dimLabelsSize[0]
    p = tmp_path / "damaged.ibw"
    p.write_bytes(bytes(data))
    with pytest.raises(FormatError) as e:
        read_curves(p)
    assert e.value.key == "header" and "declares sections" in e.value.message
    assert not getattr(e.value, "unexpected", False)


def test_damaged_hdf5_chunk_names_the_column(real_data, tmp_path):
    """afmformats reads HDF5 columns lazily: a damaged gzip chunk fails when the column is read."""
    import h5py

    src = real_data / "afm" / "fmt-hdf5-fd_version_0.13.3.h5"
    with h5py.File(src) as f:
        chunk = f["0/force"].id.get_chunk_info(0)
    data = bytearray(src.read_bytes())
    for i in range(chunk.byte_offset + 100, chunk.byte_offset + 140):
        data[i] ^= 0xFF
    p = tmp_path / "damaged.h5"
    p.write_bytes(bytes(data))
    with pytest.raises(FormatError) as e:
        read_curves(p)
    assert "'force' data cannot be read" in e.value.message
    assert not getattr(e.value, "unexpected", False)


@pytest.mark.parametrize("name, lacks", [
    ("fmt-jpk-fd_single-modified_2023.jpk-force", {"spring constant"}),
    ("fmt-jpk-cl_calibration_force-save-2015.02.04-11.25.21.294.jpk-force",
     {"spring constant", "sensitivity"}),
    ("fmt-jpk-fd_spot3-0192.jpk-force", set()),
])
def test_fill_mode_loads_a_jpk_file_once(real_data, monkeypatch, name, lacks):
    """The calibration a JPK archive lacks is seen in its properties, so afmformats is called once with
    the manifest's values (not a failing load first); a file with its calibration gets no override."""
    import afmpipe.io.afmformats_adapter as adapter

    calls = []
    real = adapter._load
    monkeypatch.setattr(adapter, "_load", lambda p, o: calls.append(dict(o)) or real(p, o))
    ds = read_curves(real_data / "afm" / name, None, K)
    manifest = {"spring constant": 0.1, "sensitivity": 50e-9}
    assert calls == [{key: manifest[key] for key in sorted(lacks)}]
    assert set(ds.spring_constant_source.values) == {"manifest" if "spring constant" in lacks else "file"}
    assert set(ds.sensitivity_source.values) == {"manifest" if "sensitivity" in lacks else "file"}


def test_jpk_without_calibration_and_no_manifest_value_names_the_key(real_data):
    """The early hand-over only passes values the manifest has: a key it lacks is still an error."""
    p = real_data / "afm" / "fmt-jpk-cl_calibration_force-save-2015.02.04-11.25.21.294.jpk-force"
    half = SimpleNamespace(probe=SimpleNamespace(spring_constant=0.1, deflection_sensitivity=None,
                                                 calibration="fill"))
    with pytest.raises(MetadataError) as e:
        read_curves(p, None, half)
    assert e.value.key == "probe.deflection_sensitivity"


def test_hdf5_declaring_a_huge_dataset_is_refused_from_its_header(tmp_path):
    """An unwritten chunked dataset declares 1.6 GB in a file of a few kB: refused before afmformats
    reads anything (the sizes come from the datasets' headers)."""
    import h5py

    p = tmp_path / "declared.h5"
    with h5py.File(p, "w") as h5:
        h5.attrs["software"] = "afmformats"
        h5.attrs["software version"] = "0.13.3"
        g = h5.create_group("0")
        g.attrs["imaging mode"] = "force-distance"
        g.create_dataset("force", shape=(200_000_000,), dtype="f8", chunks=(1024,))
    assert p.stat().st_size < 100_000
    with pytest.raises(FormatError) as e:
        read_curves(p, None, K)
    assert "0/force declares 1600000000 bytes" in e.value.message and "bomb" in e.value.message
