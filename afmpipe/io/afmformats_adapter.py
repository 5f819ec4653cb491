"""JPK binary, Asylum ``.ibw``, afmformats HDF5 and TSV through :mod:`afmformats` (MIT), fixed up.

What the adapter fixes:

* afmformats' errors derive from :class:`BaseException`; they are caught by name and re-raised as
  afmpipe errors (a missing spring constant or sensitivity becomes a
  :class:`~afmpipe.core.errors.MetadataError` naming the manifest key, or is filled from the manifest).
* ``.ibw`` curves come back with every point labelled approach: they are split at the wave note's
  ``Indexes`` / ``Direction`` (Direction 1 = extend, -1 = retract, 0 = dwell).
* JPK time stamps carry a UTC offset (``2016-03-31 17:51:14.543 +0200``) that afmformats drops;
  the adapter reads it from the archive so the time is exact without the manifest's zone.
* JPK archives are recognised by content as well as by suffix (``.jpk-qi-series`` included, or a
  renamed file): the zip guard, the exact time stamps and the calibration hand-over apply to all.
* SI-labelled fields are checked: a height or force column whose values cannot be in metres or
  newtons (beyond 1 cm or 10 mN) is refused rather than trusted.
* The force is turned back into the rawest deflection (volts = F / (k s), with the k and s that
  afmformats used), so a recalibration changes the force without re-reading.

Segments: force-distance 0/1 -> approach/retract; creep compliance 0/1/2 -> approach/dwell/retract;
stress relaxation 0/1/2/3 -> approach/approach/dwell/retract.
"""

from __future__ import annotations

import contextlib
import logging
import re
import zipfile
import zlib
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from ..core.errors import FormatError, MetadataError
from ._dataset import RawCurve
from ._util import ZIP_MAX_MEMBER, ZIP_MAX_RATIO, check_zip_members, guard, looks_like_jpk

__all__ = ["parse_afmformats", "sniff_jpk", "sniff_ibw", "sniff_hdf5", "sniff_tab", "AFMFORMATS_ERRORS",
           "JPK_SUFFIXES"]

#: afmformats' exception classes (all derive from BaseException), caught by name.
AFMFORMATS_ERRORS = frozenset(
    {
        "AFMFileFormatError",
        "DataFileBrokenError",
        "FileFormatNotSupportedError",
        "FileFormatMetaDataError",
        "InvalidFileFormatError",
        "MissingMetaDataError",
    }
)
_META_KEYS = {"spring constant": "probe.spring_constant", "sensitivity": "probe.deflection_sensitivity"}
_HINTS = {
    "probe.spring_constant": 'add to session.toml: [probe] spring_constant = "40 N/m"',
    "probe.deflection_sensitivity": 'add to session.toml: [probe] deflection_sensitivity = "50 nm/V"',
}
_SEGMENT_MAPS = {
    "force-distance": np.array([0, 2], dtype=np.int8),
    "creep-compliance": np.array([0, 1, 2], dtype=np.int8),
    "stress-relaxation": np.array([0, 0, 1, 2], dtype=np.int8),
}
_MAX_HEIGHT = 1e-2  # m: no AFM piezo moves a centimetre
_MAX_FORCE = 1e-2  # N


#: The suffixes of JPK archives (afmformats reads each with its JPK loader).
JPK_SUFFIXES = (".jpk-force", ".jpk-force-map", ".jpk-qi-data", ".jpk-qi-series")
def sniff_jpk(head: bytes, suffix: str) -> bool:
    """A JPK archive: a zip with a ``.jpk-*`` suffix, or a zip whose first members are a JPK archive's
    (a ``.jpk-qi-series``, or a JPK file renamed)."""
    if not head.startswith(b"PK\x03\x04"):
        return False
    return suffix in JPK_SUFFIXES or looks_like_jpk(head)


def sniff_ibw(head: bytes, suffix: str) -> bool:
    """Igor binary wave: version 5 (or 1-3) in the first two bytes, either byte order."""
    return suffix == ".ibw" and len(head) > 2 and head[:2] in (b"\x05\x00", b"\x00\x05", b"\x02\x00",
                                                                b"\x00\x02", b"\x03\x00", b"\x00\x03")


def sniff_hdf5(head: bytes, suffix: str) -> bool:
    """HDF5 signature."""
    return head.startswith(b"\x89HDF\r\n\x1a\n")


def sniff_tab(head: bytes, suffix: str) -> bool:
    """afmformats' TSV export: ``# BEGIN METADATA`` (JSON) in its comment header."""
    return b"# BEGIN METADATA" in head[:4096] or (suffix == ".tab" and head.startswith(b"#"))


@contextlib.contextmanager
def _quiet_afmformats():
    """afmformats logs a traceback for every failed loader; we report the error ourselves."""
    logger = logging.getLogger("afmformats")
    old = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        logger.setLevel(old)


def _load(path: Path, meta_override: dict) -> list:
    import afmformats

    try:
        with _quiet_afmformats():
            return list(afmformats.load_data(path, meta_override=meta_override))
    except (KeyboardInterrupt, SystemExit, GeneratorExit):
        raise
    except BaseException as exc:  # noqa: BLE001 - afmformats' errors derive from BaseException
        name = type(exc).__name__
        if name == "MissingMetaDataError":
            keys = list(getattr(exc, "meta_keys", None) or [])
            if not keys or not isinstance(keys, list | tuple):
                keys = ["spring constant", "sensitivity"]
            raise _Missing([str(k) for k in keys]) from None
        if name in AFMFORMATS_ERRORS:
            raise FormatError(f"afmformats cannot read it ({name}: {exc})", path=path,
                              hint="check that the file is complete; re-export it from the instrument") \
                from None
        raise FormatError(f"afmformats failed on it ({name}: {exc})", path=path,
                          hint="the file is damaged or a variant afmformats does not know") from None


class _Missing(Exception):
    def __init__(self, keys: list[str]):
        super().__init__(", ".join(keys))
        self.keys = keys


def _note_value(raw: bytes, key: bytes) -> str | None:
    """The value of the first ``key:value`` line of a wave note in ``raw`` (the key at the start of
    the bytes or after a CR/LF), by literal search: a regex starting with ``(?:^|[\r\n])`` has no
    literal prefix to skip by and tried every byte of the wave (~2 ms a key on a 42 kB file)."""
    at = raw.find(key + b":")
    while at > 0 and raw[at - 1] not in (10, 13):
        at = raw.find(key + b":", at + 1)
    if at < 0:
        return None
    start = at + len(key) + 1
    ends = [i for i in (raw.find(b"\r", start), raw.find(b"\n", start)) if i >= 0]
    return raw[start:min(ends, default=len(raw))].decode("latin-1").strip()


def _ibw_split(path: Path, n: int) -> np.ndarray | None:
    """Segment codes from the .ibw note's ``Indexes`` and ``Direction`` (None if absent)."""
    # The wave note is plain text (``key:value`` lines separated by CR) stored after the data;
    # reading the two keys from the bytes avoids parsing the whole wave a second time.
    with open(path, "rb") as fh:
        raw = fh.read()
    fields = {}
    for key in ("Indexes", "Direction"):
        value = _note_value(raw, key.encode())
        if value is not None:
            fields[key] = value
    if "Indexes" not in fields or "Direction" not in fields:
        return None
    try:
        idx = [int(float(x)) for x in fields["Indexes"].split(",") if x.strip()]
        dirs = [float(x) for x in fields["Direction"].split(",") if x.strip()]
    except ValueError:
        raise FormatError("the wave note's Indexes/Direction are not numbers", path=path,
                          key="Indexes") from None
    if not idx or len(idx) != len(dirs) or idx != sorted(idx) or idx[0] != 0 or idx[-1] > n - 1:
        raise FormatError(f"the wave note's Indexes {fields['Indexes']!r} do not fit {n} points",
                          path=path, key="Indexes")
    seg = np.zeros(n, dtype=np.int8)
    # Direction[k] describes the points from Indexes[k-1] to Indexes[k]
    for k in range(1, len(idx)):
        d = dirs[k]
        code = 0 if d > 0 else 2 if d < 0 else 1
        seg[idx[k - 1] : idx[k] + 1] = code
    return seg


_SEGMENT0 = re.compile(r"(?:index/(\d+)/)?segments/0/segment-header\.properties")
_TIME_STAMP = re.compile(r"^force-segment-header\.time-stamp=(.+)$", re.M)
#: The properties afmformats takes a JPK curve's calibration from (its primary metadata recipe:
#: ``channel.vDeflection.conversion-set.conversion.<force|distance>.scaling.multiplier``, written in a
#: segment's header or, through the ``lcd-info`` indirection, in ``shared-data/header.properties``).
_CALIBRATION_PROPERTIES = {
    "spring constant": b"conversion-set.conversion.force.scaling.multiplier",
    "sensitivity": b"conversion-set.conversion.distance.scaling.multiplier",
}
#: Where afmformats gathers the first curve's properties from (besides its segment headers).
_GENERAL_PROPERTIES = ("header.properties", "shared-data/header.properties", "index/0/header.properties")


@dataclass
class _JpkArchive:
    """What the adapter reads from a JPK archive itself, in one opening of the zip.

    Attributes
    ----------
    stamps
        index -> tz-aware start time of each curve (segment 0's time stamp).
    lacks
        afmformats' calibration keys (``"spring constant"``, ``"sensitivity"``) that no properties
        file of the first curve holds: afmformats would fail on them (it names a missing key only by
        failing the whole load), so the manifest's values are handed over at once.
    """

    stamps: dict[int, datetime]
    lacks: frozenset[str]


def _stamp(text: str) -> datetime | None:
    """A segment header's ``force-segment-header.time-stamp`` as a tz-aware datetime."""
    t = _TIME_STAMP.search(text)
    if not t:
        return None
    stamp = t.group(1).strip().replace("\\:", ":")
    for fmt in ("%Y-%m-%d %H:%M:%S.%f %z", "%Y-%m-%d %H:%M:%S %z"):
        try:
            return datetime.strptime(stamp, fmt)
        except ValueError:
            continue
    return None


def _read_jpk_archive(zf: zipfile.ZipFile, names: list[str]) -> _JpkArchive:
    """Time stamps and absent calibration keys from the archive's properties files (their reading
    guarded already by :func:`check_zip_members`). A member that cannot be read gives no stamps
    and assumes nothing absent (afmformats then says what is wrong)."""
    stamps: dict[int, datetime] = {}
    first: tuple[int, bytes] | None = None  # the segment-0 header of the lowest index
    try:
        for name in names:
            m = _SEGMENT0.fullmatch(name)
            if not m:
                continue
            raw = zf.read(name)
            index = int(m.group(1) or 0)
            if first is None or index < first[0]:
                first = (index, raw)
            when = _stamp(raw.decode("latin-1"))
            if when is not None:
                stamps[index] = when
        if first is None:
            return _JpkArchive(stamps, frozenset())
        texts = [first[1]] + [zf.read(n) for n in _GENERAL_PROPERTIES if n in names]
    except (zipfile.BadZipFile, OSError, KeyError, EOFError, RuntimeError, NotImplementedError, ValueError,
            zlib.error):
        return _JpkArchive({}, frozenset())
    lacks = frozenset(key for key, prop in _CALIBRATION_PROPERTIES.items()
                      if not any(prop in text for text in texts))
    return _JpkArchive(stamps, lacks)


def _naive_time(meta: dict) -> datetime | None:
    date, time = meta.get("date"), meta.get("time")
    if not date or not time:
        return None
    for fmt in ("%Y-%m-%d %H:%M:%S.%f", "%Y-%m-%d %H:%M:%S"):
        try:
            return datetime.strptime(f"{date} {time}", fmt)
        except ValueError:
            continue
    return None


def _check_si(values: np.ndarray, name: str, limit: float, unit: str, path: Path) -> None:
    finite = values[np.isfinite(values)]
    if finite.size and np.abs(finite).max() > limit:
        raise FormatError(
            f"'{name}' reaches {np.abs(finite).max():.3g}, which cannot be {unit}: the field is labelled SI"
            " but holds other units",
            path=path, key=name, hint="export the file again, or convert it to afmpipe's text format",
        )


def _check_hdf5_sizes(path: Path) -> None:
    """Refuse an HDF5 "bomb" before afmformats reads whole datasets into memory: a dataset declaring
    more than ZIP_MAX_MEMBER bytes, or (above 1 MiB) over ZIP_MAX_RATIO times the file's size (unwritten
    chunks of a huge dataset cost nothing on disk). The declared sizes come from the datasets' headers
    through h5py's low-level API (a third of the cost of ``File.visititems``, which builds an object
    per member); no data is read."""
    import h5py

    size = max(path.stat().st_size, 1)
    big: list[tuple[int, str]] = []
    try:
        fid = h5py.h5f.open(str(path).encode(), h5py.h5f.ACC_RDONLY)
    except (OSError, ValueError, KeyError, RuntimeError):
        return  # not readable as HDF5: afmformats says so
    try:
        def visit(name: bytes, info) -> None:
            if info.type == h5py.h5o.TYPE_DATASET:
                ds = h5py.h5d.open(fid, name)
                nbytes = int(ds.get_space().get_simple_extent_npoints()) * int(ds.get_type().get_size())
                big.append((nbytes, name.decode("utf-8", "replace")))

        h5py.h5o.visit(fid, visit, info=True)
    except (OSError, ValueError, KeyError, RuntimeError):
        return
    finally:
        fid.close()
    for nbytes, name in sorted(big, reverse=True)[:1]:
        if nbytes > ZIP_MAX_MEMBER or (nbytes > (1 << 20) and nbytes / size > ZIP_MAX_RATIO):
            raise FormatError(f"dataset {name} declares {nbytes} bytes in a {size}-byte file: refused as a "
                              "decompression bomb or a damaged file", path=path,
                              hint="re-export the file")


def _is_jpk_archive(path: Path) -> bool:
    """Whether ``path`` is a JPK archive, by suffix or by content (its zip members)."""
    if path.name.lower().endswith(JPK_SUFFIXES):
        return True
    try:
        with open(path, "rb") as fh:
            head = fh.read(8192)
    except OSError:
        return False
    return sniff_jpk(head, "")

#: Igor binary wave header by version: struct layout (after the byte order) and which fields are
#: the sizes of the sections that follow it (the rest: version, checksum)
_IBW_HEADERS = {
    1: ("hih", (1,)),  # version, wfmSize, checksum
    2: ("hiiih", (1, 2, 3)),  # version, wfmSize, noteSize, pictSize, checksum
    3: ("hiiiih", (1, 2, 3, 4)),  # version, wfmSize, noteSize, formulaSize, pictSize, checksum
    # version, checksum, wfmSize, formulaSize, noteSize, dataEUnitsSize, dimEUnitsSize[4],
    # dimLabelsSize[4], sIndicesSize, optionsSize1, optionsSize2
    5: ("hhiiiiiiiiiiiiiii", tuple(range(2, 17))),
}


def _check_ibw_sizes(path: Path) -> None:
    """Refuse an Igor wave whose header declares sections larger than the file: igor2 would
    allocate them whole before finding out (a damaged header can ask for gigabytes)."""
    import struct

    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(64)
    if len(head) < 2:
        return  # igor2 says what is wrong
    order = "<" if struct.unpack("<h", head[:2])[0] in _IBW_HEADERS else ">"
    layout = _IBW_HEADERS.get(struct.unpack(order + "h", head[:2])[0])
    if layout is None or len(head) < struct.calcsize(order + layout[0]):
        return
    fields = struct.unpack(order + layout[0], head[: struct.calcsize(order + layout[0])])
    sections = [fields[i] for i in layout[1]]
    if min(sections) < 0 or sum(sections) > size:
        raise FormatError(f"the wave header declares sections of {sum(sections)} bytes in a {size}-byte "
                          "file: refused as damaged", path=path, key="header",
                          hint="the file is damaged or truncated; re-export it")


def _check_container(path: Path, is_jpk: bool) -> _JpkArchive | None:
    """Refuse what afmformats would read whole into memory: a JPK archive declaring GBs (a zip
    bomb) or without its ``header.properties``, an HDF5 file declaring huge datasets, an Igor wave
    declaring sections larger than itself. For a JPK archive, what it holds of its own
    (:class:`_JpkArchive`), read in the same opening of the zip."""
    if is_jpk:
        try:
            with zipfile.ZipFile(path) as zf:
                check_zip_members(zf.infolist(), path)
                names = zf.namelist()
                if "header.properties" not in names:
                    raise FormatError("the JPK archive has no header.properties (its metadata)", path=path,
                                      hint="the file is incomplete or not a JPK export; re-export it")
                return _read_jpk_archive(zf, names)
        except (zipfile.BadZipFile, OSError, ValueError) as exc:
            raise FormatError(f"not a readable zip archive ({exc})", path=path,
                              hint="a JPK file is a zip archive; check that it is complete") from None
    with open(path, "rb") as fh:
        head = fh.read(8)
    if sniff_hdf5(head, ""):
        _check_hdf5_sizes(path)
    elif sniff_ibw(head, path.suffix.lower()):
        _check_ibw_sizes(path)
    return None


def _load_calibrated(path: Path, probe, jpk: _JpkArchive | None) -> tuple[list, dict]:
    """afmformats' curves, with the manifest's spring constant / sensitivity handed over where the
    file lacks them (or, for JPK with ``calibration = "override"``, at once). Returns (items, the
    values handed over).

    A JPK archive whose properties hold no calibration (``jpk.lacks``) gets the manifest's values at
    once: afmformats would fail on it and be called again with them (a second full load, most of
    which is parsing the properties). Any other missing key is found as before, by afmformats failing."""
    manifest = {
        "spring constant": getattr(probe, "spring_constant", None),
        "sensitivity": getattr(probe, "deflection_sensitivity", None),
    }
    override: dict = {}
    if jpk is not None and getattr(probe, "calibration", "fill") == "override":
        # the manifest wins anyway: hand its values to afmformats at once instead of letting a file
        # without them fail first (a second full load); the ibw loader refuses overrides
        override = {key: float(v) for key, v in manifest.items() if v is not None}
    elif jpk is not None:
        override = {key: float(manifest[key]) for key in sorted(jpk.lacks) if manifest.get(key) is not None}
    try:
        items = _load(path, override)
    except _Missing as missing:
        for key in missing.keys:
            value = manifest.get(key)
            if value is None:
                mkey = _META_KEYS.get(key, key)
                raise MetadataError(
                    f"the file holds no {key} and the manifest gives none",
                    path=path, key=mkey, hint=_HINTS.get(mkey),
                ) from None
            override[key] = float(value)
        try:
            items = _load(path, override)
        except _Missing as again:
            raise MetadataError(f"the file lacks {again}", path=path, key="probe") from None
    if not items:
        raise FormatError("afmformats found no curves in the file", path=path)
    return items, override


def _segment_codes(seg_af: np.ndarray, modality: str, i: int, path: Path) -> np.ndarray:
    """afmformats' segment numbers of a modality -> afmpipe's codes (see the module docstring)."""
    seg_map = _SEGMENT_MAPS.get(modality, _SEGMENT_MAPS["force-distance"])
    if seg_af.size and (seg_af.min() < 0 or seg_af.max() >= seg_map.size):
        raise FormatError(f"curve {i}: unexpected segment numbers {sorted(set(seg_af.tolist()))}",
                          path=path, key="segment")
    return seg_map[seg_af]


def _raw_deflection(force: np.ndarray, meta: dict) -> tuple[np.ndarray, str]:
    """The force back to volts with the k and s afmformats used (F / (k s)), else newtons."""
    k_used = meta.get("spring constant")
    s_used = meta.get("sensitivity")
    if k_used and s_used and np.isfinite(k_used * s_used) and k_used * s_used > 0:
        return force / (k_used * s_used), "V"
    return force, "N"


def _item_column(item, key: str, i: int, path: Path) -> np.ndarray:
    """A column of an afmformats curve, read now: HDF5 columns are read lazily, so a damaged
    (e.g. compressed) chunk fails here, not in ``afmformats.load_data``."""
    try:
        return np.asarray(item[key])
    except (KeyboardInterrupt, SystemExit, GeneratorExit):
        raise
    except BaseException as exc:  # noqa: BLE001 - h5py's OSError, afmformats' BaseException errors
        raise FormatError(f"curve {i}: its {key!r} data cannot be read ({type(exc).__name__}: {exc})",
                          path=path, hint="the file is damaged; re-export it") from None


def _raw_curve(item, i: int, path: Path, override: dict, stamps: dict[int, datetime]) -> RawCurve:
    """One afmformats curve -> a RawCurve: SI checked, segments fixed, the exact time stamp."""
    suffix = path.suffix.lower()
    meta = dict(item.metadata)
    modality = meta.get("imaging mode", getattr(item, "modality", "force-distance"))
    cols = item.columns
    hkey = "height (piezo)" if "height (piezo)" in cols else "height (measured)"
    if hkey not in cols or "force" not in cols or "segment" not in cols:
        raise FormatError(f"curve {i}: afmformats gives no height/force/segment columns", path=path)
    height = np.asarray(_item_column(item, hkey, i, path), dtype=float)
    force = np.asarray(_item_column(item, "force", i, path), dtype=float)
    seg_af = _item_column(item, "segment", i, path).astype(np.int64)
    _check_si(height, hkey, _MAX_HEIGHT, "metres", path)
    _check_si(force, "force", _MAX_FORCE, "newtons", path)
    segment = _segment_codes(seg_af, modality, i, path)
    if suffix == ".ibw":
        split = _ibw_split(path, height.size)
        if split is not None:
            segment = split
    time = np.asarray(_item_column(item, "time", i, path), dtype=float) if "time" in cols else None
    rate = meta.get("rate approach")
    if time is None and suffix == ".ibw" and rate and np.isfinite(rate) and rate > 0:
        time = np.arange(height.size) / float(rate)  # the note's NumPtsPerSec
    deflection, raw_unit = _raw_deflection(force, meta)
    acquired = stamps.get(int(meta.get("enum", i)), stamps.get(i)) if stamps else None
    if acquired is None:
        acquired = _naive_time(meta)
    grid = None
    if "grid index x" in meta and "grid index y" in meta:
        grid = (int(meta["grid index x"]), int(meta["grid index y"]),
                float(meta.get("position x", np.nan)), float(meta.get("position y", np.nan)))
    keep = {k: meta[k] for k in ("instrument", "software", "software version", "curve id",
                                 "session id", "imaging mode", "feedback mode") if k in meta}
    keep["height_column"] = hkey
    return RawCurve(
        piezo_height=height, deflection=deflection, segment=segment, raw_unit=raw_unit,
        time=time, acquired=acquired,
        spring_constant=None if "spring constant" in override else meta.get("spring constant"),
        sensitivity=None if "sensitivity" in override else meta.get("sensitivity"),
        index_in_file=i, grid=grid, metadata=keep,
    )


@guard
def parse_afmformats(path, data: bytes | None = None, group=None, *, session=None) -> list[RawCurve]:
    """Read a file through afmformats and fix what it gets wrong (see the module docstring).

    Parameters
    ----------
    path
        The file.
    data
        Unused (afmformats opens the path itself).
    group
        Unused.
    session
        Its probe's spring constant / sensitivity fill in what the file lacks (afmformats cannot
        compute a force without them).

    Raises
    ------
    MetadataError
        The file lacks a spring constant or sensitivity and the manifest gives none (names the key).
    FormatError
        afmformats cannot read the file, or a field's values are not in the units its label says.

    References
    ----------
    [afmformats] (the loaders and their SI column names).
    """
    path = Path(path)
    is_jpk = _is_jpk_archive(path)
    jpk = _check_container(path, is_jpk)
    with _as_jpk_name(path, is_jpk) as readable:
        try:
            items, override = _load_calibrated(readable, getattr(session, "probe", None), jpk)
            stamps = jpk.stamps if jpk is not None else {}
            return [_raw_curve(item, i, path, override, stamps) for i, item in enumerate(items)]
        finally:
            _release_archive(readable)


def _release_archive(path: Path) -> None:
    """Close the zip afmformats keeps open for a JPK file (its cache holds up to 32): every column has
    been read into memory, and a run must not hold its input files open."""
    try:
        from afmformats.formats.fmt_jpk.jpk_reader import ArchiveCache
    except ImportError:  # another afmformats layout: nothing cached that we know of
        return
    for key in [k for k in ArchiveCache.open_archives if Path(k) == path or str(k) == str(path)]:
        with contextlib.suppress(Exception):
            ArchiveCache.open_archives.pop(key).close()


@contextlib.contextmanager
def _as_jpk_name(path: Path, is_jpk: bool):
    """The path afmformats can open: a JPK archive under another name is reached through a symbolic
    link with a JPK suffix in a temporary folder (afmformats picks its loader by suffix; the file
    itself is never copied or touched)."""
    if not is_jpk or path.name.lower().endswith(JPK_SUFFIXES):
        yield path
        return
    import tempfile

    with tempfile.TemporaryDirectory(prefix="afmpipe-jpk-") as tmp:
        link = Path(tmp) / "archive.jpk-force"
        link.symlink_to(path.resolve())
        yield link
