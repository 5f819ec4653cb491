"""``afmpipe bench ingest``: ingest throughput, our readers against the plain library call on the same files.

* JPK binary / .ibw / HDF5 / TSV: ``afmpipe.io.read_curves`` (calibrated Dataset, UTC times, adapter
  fixes) against ``afmformats.load_data`` alone with every curve's force/height/segment/time
  materialised (afmformats loads columns lazily). Target: <= 1.2x.
* Text: ``read_curves`` against ``pandas.read_csv`` of the same numeric block as a user would call
  it (the path; the header skipped by ``skiprows`` or ``comment``; the file's separator, decimal
  mark and encoding; for afmpipe's own format its whitespace separator and column names). Target:
  <= 1.3x for a small file (< 10 k points), <= 1.2x for a large one.

The real files come from a folder of other labs' files (``real_data``; by default
``../shared/real_data`` seen from the current folder); those absent are left out, the synthetic text
files are always timed. Best of N alternating runs. Prints a table (and writes it to
``OUT_DIR/bench_ingest.txt``); never asserts a time.
"""

from __future__ import annotations

import statistics
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple

import numpy as np
import pandas as pd

from ..io import read_curves
from ..io.afmtext import write_afmtext
from ..manifest import FileGroup

__all__ = ["run_bench", "format_table", "main", "Row", "DEFAULT_REAL_DATA"]

#: Where the real files are looked for by default (relative to the current folder: the repository's).
DEFAULT_REAL_DATA = Path("..") / "shared" / "real_data"

#: Targets (our time / the baseline's): the afmformats path, and text below / above SMALL points.
TARGET_BINARY = 1.2
TARGET_TEXT_SMALL, TARGET_TEXT_LARGE, SMALL = 1.3, 1.2, 10_000


def text_target(points: int) -> float:
    """The text target for a file of ``points`` samples."""
    return TARGET_TEXT_SMALL if points < SMALL else TARGET_TEXT_LARGE


SESSION = SimpleNamespace(probe=SimpleNamespace(spring_constant=0.05, deflection_sensitivity=50e-9,
                                                calibration="fill"))


def _pair(ours, base, repeat: int) -> tuple[float, float]:
    """Best-of-``repeat`` times of two callables, run alternately so that a busy machine slows both
    alike (the minimum is the least disturbed run; medians drift with the load)."""
    ours()
    base()  # warm-up (imports, caches)
    t_ours, t_base = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        ours()
        t_ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        base()
        t_base.append(time.perf_counter() - t)
    return min(t_ours), min(t_base)


def _afmformats_alone(path: Path):
    import afmformats

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = afmformats.load_data(path, meta_override={"spring constant": 0.05, "sensitivity": 50e-9}
                                    if "calibration" in path.name or "modified" in path.name else None)
        for d in data:
            for col in ("force", "height (piezo)", "segment", "time"):
                if col in d.columns:
                    np.asarray(d[col])
    return data


def _lines_before(path: Path, is_header_end) -> int:
    """The number of lines up to and including the header's last line (what a user counts once,
    looking at the file, and passes as ``skiprows``); 0 without a header."""
    if is_header_end is None:
        return 0
    lines = path.read_bytes().replace(b"\r\n", b"\n").replace(b"\r", b"\n").split(b"\n")
    return next((i + 1 for i, line in enumerate(lines) if is_header_end(line)), 0)


def _pandas(path: Path, header_end=None, **options):
    """``pandas.read_csv`` of the file's numeric block as a user would call it: the path (so the
    file is read by pandas), the header's lines skipped by count (or by ``comment``), the
    separator, decimal mark and encoding the file needs; nothing else."""
    skip = _lines_before(path, header_end)
    kw = {"header": None, **({"skiprows": skip} if skip else {}), **options}

    def run():
        return pd.read_csv(path, **kw)

    return run


class Row(NamedTuple):
    """One timed file: reader path, file name, points, our time and the baseline's [s], the target ratio."""

    kind: str
    file: str
    points: int
    ours: float
    base: float
    target: float


def _binary_rows(real: Path, repeat: int) -> list[Row]:
    """The afmformats-read files of ``real/afm`` against ``afmformats`` alone."""
    suffixes = (".jpk-force", ".jpk-force-map", ".jpk-qi-data", ".ibw", ".h5", ".tab")
    rows = []
    for p in sorted(p for p in (real / "afm").glob("*") if p.name.endswith(suffixes)):
        ours, base = _pair(lambda p=p: read_curves(p, None, SESSION), lambda p=p: _afmformats_alone(p),
                           repeat)
        n = int(read_curves(p, None, SESSION)["length"].sum())
        rows.append(Row("afmformats", p.name, n, ours, base, TARGET_BINARY))
    return rows


def _text_files(real: Path, tmp: Path) -> list[tuple[Path, Callable[[], object]]]:
    """Text files and their pandas baselines: three synthetic afmtext files, and the real exports present."""
    files = []
    for n in (2_000, 20_000, 200_000):
        h = np.r_[np.linspace(1e-6, 0, n // 2), np.linspace(0, 1e-6, n - n // 2)]
        seg = np.r_[np.zeros(n // 2, int), np.full(n - n // 2, 2)]
        p = write_afmtext(tmp / f"synthetic_{n}.txt", piezo_height=h,
                          deflection=np.random.default_rng(0).normal(0, 1e-2, n), segment=seg,
                          time=np.arange(n) * 1e-4, spring_constant=40.0, deflection_sensitivity=50e-9)
        # the format's own description: whitespace-separated columns named in "# columns:"
        files.append((p, _pandas(p, sep=r"\s+", comment="#",
                                 names=["time", "piezo_height", "deflection", "segment"])))
    t = real / "afm_text"
    af = t / "AFM-analysis_afmformats"
    starts = bytes.startswith
    real_files = (  # path, the header's last line (None: no header), read_csv options
        (af / "force-save-2021.06.30-12.04.16.071.txt", None, {"sep": " ", "comment": "#"}),
        (af / "fmt-chiaro-txt_AEBP1_Indentation_002.txt", lambda b: starts(b, b"Time (s)"),
         {"sep": "\t", "encoding": "latin-1"}),
        (t / "kejia6002_fdafm" / "180424_fc_mica_loc1.002.txt", lambda b: True, {"sep": "\t"}),
        (af / "fmt-afm-workshop-fd_single_2021-01-15.csv", lambda b: starts(b, b"Extend"), {"sep": ","}),
        (af / "fmt-ntmdt-txt-fd_2015_01_17_gel4-0,1_mQ_adh_6B_Curve_DFL_Height_51.txt", None,
         {"sep": "\t", "decimal": ","}),
    )
    for path, header_end, kw in real_files:
        if path.exists():
            files.append((path, _pandas(path, header_end, **kw)))
    return files


def run_bench(real_data: str | Path = DEFAULT_REAL_DATA, repeat: int = 7) -> list[Row]:
    """Time every reader against its baseline (best of ``repeat`` alternating runs)."""
    real = Path(real_data)
    rows = _binary_rows(real, repeat)
    group = FileGroup("*", options={"dfl_sensitivity": "61 nm/nA"})
    with tempfile.TemporaryDirectory() as tmp:
        for p, base_fn in _text_files(real, Path(tmp)):
            ours, base = _pair(lambda p=p: read_curves(p, group, SESSION), base_fn, repeat)
            n = int(read_curves(p, group, SESSION)["length"].sum())
            rows.append(Row("text", p.name, n, ours, base, text_target(n)))
    return rows


def format_table(rows: list[Row]) -> str:
    """The rows as a plain-text table, with the median ratio of each reader path."""
    head = f"{'path':<11}{'file':<58}{'points':>8}{'ours ms':>10}{'base ms':>10}{'ratio':>8}{'target':>8}"
    lines = [head, "-" * len(head)]
    for r in rows:
        name = r.file if len(r.file) <= 56 else r.file[:26] + "..." + r.file[-27:]
        ratio = r.ours / r.base
        lines.append(f"{r.kind:<11}{name:<58}{r.points:>8}{r.ours * 1e3:>10.2f}{r.base * 1e3:>10.2f}"
                     f"{ratio:>7.2f}x{'<=' + format(r.target, '.1f') + 'x':>8}"
                     f"{'' if ratio <= r.target else '  over'}")
    for kind in ("afmformats", "text"):
        rs = [r.ours / r.base for r in rows if r.kind == kind]
        if rs:
            lines.append(f"{kind}: median ratio {statistics.median(rs):.2f}x over {len(rs)} files")
    if not any(r.kind == "afmformats" for r in rows):
        lines.append("afmformats: no real files found (see --real-data)")
    return "\n".join(lines)


def main(real_data: str | Path = DEFAULT_REAL_DATA, repeat: int = 7, out_dir: str | Path = "processed"
         ) -> list[Row]:
    """Run, print the table and write it to ``OUT_DIR/bench_ingest.txt``."""
    rows = run_bench(real_data, repeat)
    text = format_table(rows)
    print(text)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_ingest.txt").write_text(text + "\n", encoding="utf-8")
    return rows
