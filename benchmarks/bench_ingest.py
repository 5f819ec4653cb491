"""Ingest throughput: our readers against the plain library call on the same files.

* JPK binary / .ibw / HDF5 / TSV: ``afmpipe.io.read_curves`` (calibrated Dataset, UTC times, adapter
  fixes) against ``afmformats.load_data`` alone with every curve's force/height/segment/time
  materialised (afmformats loads columns lazily). Target: overhead <= 1.3x.
* Text: ``read_curves`` against ``pandas.read_csv`` of the same numeric block (header rows skipped,
  the same separator). Target: overhead <= 1.5x.

Best of N alternating runs. Prints a table (and writes it to processed/bench_ingest.txt); never
asserts a time.
Run: ``.venv/bin/python benchmarks/bench_ingest.py [--repeat N]``.
"""

from __future__ import annotations

import argparse
import io
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "real_data"
sys.path.insert(0, str(REPO))

from afmpipe.io import read_curves  # noqa: E402
from afmpipe.io.afmtext import write_afmtext  # noqa: E402
from afmpipe.manifest import FileGroup  # noqa: E402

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


def _block_after(path: Path, is_header_end):
    """pandas.read_csv of the numeric block that follows the header (file read included)."""

    def find(data: bytes) -> int:
        pos = 0
        while pos < len(data):
            end = data.find(b"\n", pos)
            end = len(data) if end < 0 else end
            if is_header_end(data[pos:end]):
                return end + 1
            pos = end + 1
        return 0

    return find


def _pandas(path: Path, header_end, sep: str, decimal: str = ".", normalize: bool = False, comment=None):
    find = _block_after(path, header_end) if header_end else (lambda data: 0)

    def run():
        data = path.read_bytes()
        if normalize:
            data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        return pd.read_csv(io.BytesIO(data[find(data):]), sep=sep, header=None, decimal=decimal,
                           encoding="latin-1", comment=comment)

    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    rows = []

    suffixes = (".jpk-force", ".jpk-force-map", ".jpk-qi-data", ".ibw", ".h5", ".tab")
    binary = sorted(p for p in (REAL / "afm").glob("*") if p.name.endswith(suffixes))
    for p in binary:
        ours, base = _pair(lambda p=p: read_curves(p, None, SESSION), lambda p=p: _afmformats_alone(p),
                           args.repeat)
        n = int(read_curves(p, None, SESSION)["length"].sum())
        rows.append(("afmformats", p.name, n, ours, base, 1.3))

    with tempfile.TemporaryDirectory() as tmp:
        text_files = []
        for n in (2_000, 20_000, 200_000):
            h = np.r_[np.linspace(1e-6, 0, n // 2), np.linspace(0, 1e-6, n - n // 2)]
            seg = np.r_[np.zeros(n // 2, int), np.full(n - n // 2, 2)]
            p = write_afmtext(Path(tmp) / f"synthetic_{n}.txt", piezo_height=h,
                              deflection=np.random.default_rng(0).normal(0, 1e-2, n), segment=seg,
                              time=np.arange(n) * 1e-4, spring_constant=40.0, deflection_sensitivity=50e-9)
            text_files.append((p, _pandas(p, lambda b: b.startswith(b"# units:"), r"\s+")))
        t = REAL / "afm_text"
        jpk_txt = t / "AFM-analysis_afmformats" / "force-save-2021.06.30-12.04.16.071.txt"
        chiaro = t / "AFM-analysis_afmformats" / "fmt-chiaro-txt_AEBP1_Indentation_002.txt"
        bruker = t / "kejia6002_fdafm" / "180424_fc_mica_loc1.002.txt"
        workshop = t / "AFM-analysis_afmformats" / "fmt-afm-workshop-fd_single_2021-01-15.csv"
        ntmdt = (t / "AFM-analysis_afmformats"
                 / "fmt-ntmdt-txt-fd_2015_01_17_gel4-0,1_mQ_adh_6B_Curve_DFL_Height_51.txt")
        if jpk_txt.exists():
            text_files.append((jpk_txt, _pandas(jpk_txt, None, " ", comment="#")))
        if chiaro.exists():
            starts = lambda b: b.startswith(b"Time (s)")  # noqa: E731
            text_files.append((chiaro, _pandas(chiaro, starts, "\t", normalize=True)))
        if bruker.exists():
            text_files.append((bruker, _pandas(bruker, lambda b: True, "\t")))
        if workshop.exists():
            text_files.append((workshop, _pandas(workshop, lambda b: b.startswith(b"Extend"), ",")))
        if ntmdt.exists():
            text_files.append((ntmdt, _pandas(ntmdt, None, "\t", decimal=",")))
        group = FileGroup("*", options={"dfl_sensitivity": "61 nm/nA"})
        for p, base_fn in text_files:
            ours, base = _pair(lambda p=p: read_curves(p, group, SESSION), base_fn, args.repeat)
            n = int(read_curves(p, group, SESSION)["length"].sum())
            rows.append(("text", p.name, n, ours, base, 1.5))

    head = f"{'path':<11}{'file':<58}{'points':>8}{'ours ms':>10}{'base ms':>10}{'ratio':>8}{'target':>8}"
    lines = [head, "-" * len(head)]
    for kind, name, n, ours, base, target in rows:
        name = name if len(name) <= 56 else name[:26] + "..." + name[-27:]
        ratio = ours / base
        lines.append(f"{kind:<11}{name:<58}{n:>8}{ours * 1e3:>10.2f}{base * 1e3:>10.2f}{ratio:>7.2f}x"
                     f"{'<=' + format(target, '.1f') + 'x':>8}{'' if ratio <= target else '  over'}")
    for kind in ("afmformats", "text"):
        rs = [r[3] / r[4] for r in rows if r[0] == kind]
        if rs:
            lines.append(f"{kind}: median ratio {statistics.median(rs):.2f}x over {len(rs)} files")
    text = "\n".join(lines)
    print(text)
    out = REPO / "processed" / "bench_ingest.txt"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
