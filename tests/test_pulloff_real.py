"""Pull-off on real curves from other labs' instruments, against a reference computed without afmpipe.

Every curve of ``../shared/real_data/{afm,afm_text}`` is in :data:`CASES`, classified once by eye
from its figure (``python tests/test_pulloff_real.py`` writes them to ``processed/pulloff_real/``):

* ``"pulloff"``: a clear pull-off. The pipeline (afmpipe's readers, :func:`extract_pulloff`, the
  quality policy) must find F_crit within 10 % of the reference and call the curve usable.
* ``"none"``: no contact, no adhesion above the noise, a ramp that never let go, or forces that are
  only nominal: the curve must not be usable.

The reference reads the retract with ``afmformats`` (or, for the formats it does not read, from
the raw text with NumPy) and applies a simple estimator (:func:`reference_pulloff`): the median of
the far retract (the last ``tail`` fraction, chosen per curve where the free part is short) minus
the minimum of the running median of the rest, its window scaled to the noise. It ignores tilt but
on the curves whose straight free part is visibly tilted, where it fits a line through the far
part instead (``tilt``); the figures show both baselines.

Calibration missing from a file is supplied as a user would, through the manifest's values and the
readers' options, with the values the files' sources and afmformats' tests use (AFM Workshop
20 N/m and 10 nm/V; NT-MDT 0.055 N/m and 61 nm/nA; a nominal 0.05 N/m and 50 nm/V elsewhere).
"""

from __future__ import annotations

import re
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "real_data"
OUT = Path(__file__).resolve().parents[1] / "processed" / "pulloff_real"
TOLERANCE = 0.10

NOMINAL = (0.05, 50e-9)  # N/m, m/V: the project's nominal values for files that carry none
WORKSHOP = (20.0, 0.01e-6)  # afmformats' tests of the AFM Workshop files
WS_HEADER = (1.0, 1e-6)  # the AFM Workshop 4.0 header's values (its defaults, which afmformats ignores)
NTMDT = (0.055, 61e-9)  # the source's values: N/m and m/A (61 nm/nA; afmformats takes 61 "m/A" x 1e-9)


@dataclass(frozen=True)
class Case:
    """One real curve: where it is, what it shows, how to calibrate it and where its free part is."""

    path: str  # relative to ../shared/real_data
    index: int
    expect: str  # "pulloff" or "none"
    why: str
    calibration: tuple[float, float] | None = None  # (k [N/m], sensitivity): only where the file has none
    tail: float = 0.25  # the far fraction of the retract the reference's baseline is taken from
    tilt: bool = False  # the reference's baseline: a line through the far part, not its median
    options: dict = field(default_factory=dict)


_QI = "afm/fmt-jpk-fd_2020.02.07-16.29.05.036.jpk-qi-data"
_MAP = "afm/fmt-jpk-fd_map2x2_extracted.jpk-force-map"
_WS_MAP = "afm/fmt-afm-workshop-fd_mapping_16_2018-08-01_13.07.zip"
_NTMDT_NAME = "fmt-ntmdt-txt-fd_2015_01_17_gel4-0,1_mQ_adh_6B_Curve_DFL_Height_51.txt"
_NT_OPT = {"dfl_sensitivity": "61 nm/nA"}

CASES: tuple[Case, ...] = (
    Case("afm/fmt-igor-fd_SiN_FD_plot.ibw", 0, "pulloff", "textbook sharp pull-off"),
    Case("afm/fmt-jpk-fd_spot3-0192.jpk-force", 0, "pulloff", "rounded bottom, then a jump"),
    Case("afm/fmt-jpk-fd_flipsign_2015.05.22-15.31.49.352.jpk-force", 0, "pulloff",
         "smooth well, slow recovery (a force-map pixel)"),
    *(Case(_MAP, i, "pulloff", "force map: well or jump, slow recovery") for i in range(4)),
    Case("afm/fmt-hdf5-fd_version_0.13.3.h5", 0, "pulloff", "CellHesion: well, then unbinding steps",
         tilt=True),
    Case("afm/fmt-tab-fd_version_0.13.3.tab", 0, "pulloff", "the same CellHesion curve (tab export)"),
    Case("afm/" + _NTMDT_NAME, 0, "pulloff", "broad JKR-like well", NTMDT, options=_NT_OPT),
    Case("afm_text/AFM-analysis_afmformats/" + _NTMDT_NAME, 0, "pulloff", "the same NT-MDT file", NTMDT,
         options=_NT_OPT),
    Case("afm/fmt-afm-workshop-fd_single_2020-02-14_13.41.25.csv", 0, "pulloff",
         "broad well, slow recovery, short free part", tail=0.12),
    Case("afm/fmt-chiaro-txt_AEBP1_Indentation_002.zip", 0, "pulloff", "broad well, late final step",
         tail=0.1),
    Case("afm_text/AFM-analysis_afmformats/fmt-chiaro-txt_AEBP1_Indentation_002.txt", 0, "pulloff",
         "the same Chiaro curve", tail=0.1),
    Case("afm/fmt-jpk-cc_pr14-brain-2021.06.30.jpk-force", 0, "pulloff",
         "tissue: sawtooth of unbinding steps, free only at the end", tail=0.05),
    Case("afm_text/AFM-analysis_afmformats/force-save-2021.06.30-12.04.16.071.txt", 0, "pulloff",
         "the same tissue curve (JPK text export)", tail=0.05),
    Case("afm_text/kejia6002_fdafm/180424_fc_mica_loc1.002.txt", 0, "pulloff", "small sharp pull-off on mica",
         NOMINAL, tilt=True),
    Case("afm/fmt-afm-workshop-fd_single_2018-08-01_13.06.09.csv", 0, "none",
         "weak dip within the baseline's own wander", WORKSHOP),
    Case("afm_text/AFM-analysis_afmformats/fmt-afm-workshop-fd_single_2018-08-01_13.06.09.csv", 0, "none",
         "the same AFM Workshop file", WORKSHOP),
    *(Case(_WS_MAP, i, "pulloff", "weak well, short tilted free part (one curve replicated 16 times)",
           WORKSHOP, tilt=True) for i in range(16)),
    Case("afm/fmt-afm-workshop-fd_single_2021-01-15.csv", 0, "none", "no adhesion: an S-shaped baseline",
         WS_HEADER),
    Case("afm_text/AFM-analysis_afmformats/fmt-afm-workshop-fd_single_2021-01-15.csv", 0, "none",
         "the same AFM Workshop file", WS_HEADER),
    Case("afm/fmt-jpk-fd_single-modified_2023.jpk-force", 0, "none",
         "no contact: flat approach, only the lever's ringing on the retract", (12.0, 89.3e-9)),
    *(Case(_QI, i, "none", "QI: barely touches, only ringing on the retract") for i in range(4)),
    Case("afm/fmt-jpk-sr_cell1-0008.jpk-force", 0, "none", "stress relaxation: never lets go"),
    Case("afm/fmt-jpk-cl_calibration_force-save-2015.02.04-11.25.21.294.jpk-force", 0, "pulloff",
         "weak adhesion under interference fringes (nominal calibration)", NOMINAL),
)


def _case_id(c: Case) -> str:
    return f"{Path(c.path).name}#{c.index}"


# ------------------------------------------------------------------------ the independent reading
def _retract_by_afmformats(path: Path, index: int, meta: dict | None) -> np.ndarray:
    """The retract's force [N] in time order, read by afmformats (the last segment)."""
    import afmformats

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            data = afmformats.load_data(path, meta_override=meta or {})
        except NotImplementedError:  # formats that carry their own calibration refuse an override
            data = afmformats.load_data(path)
    fd = data[index]
    seg = np.asarray(fd["segment"])
    return np.asarray(fd["force"], dtype=float)[seg == seg.max()]


def _retract_jpk_text(path: Path) -> np.ndarray:
    """The ``vDeflection`` [N] of the JPK text export's retract segment, from its raw lines."""
    text = path.read_text(encoding="latin-1")
    block = text.split("# segment: retract")[1]
    columns = re.search(r"# columns: (.*)", block).group(1).split()
    rows = [ln for ln in block.splitlines() if ln.strip() and not ln.startswith("#")]
    values = np.array([ln.split() for ln in rows], dtype=float)
    return values[:, columns.index("vDeflection")]


def _retract_bruker(path: Path, k: float, s: float) -> np.ndarray:
    """NanoScope ASCII export: the retract deflection column (V, time order) x sensitivity x k."""
    values = np.loadtxt(path, skiprows=1)
    return values[:, 3] * s * k


def reference_retract(case: Case, tmp: Path) -> np.ndarray:
    """The retract of a case's curve, read without afmpipe."""
    path = REAL / case.path
    k, s = case.calibration or (np.nan, np.nan)
    if path.name.startswith("force-save"):
        return _retract_jpk_text(path)
    if "fdafm" in case.path:
        return _retract_bruker(path, k, s)
    if path.suffix == ".zip" and "chiaro" in path.name:
        with zipfile.ZipFile(path) as zf:
            member = next(n for n in zf.namelist() if n.endswith(".txt"))
            target = tmp / Path(member).name
            target.write_bytes(zf.read(member))
        path = target
    if case.calibration is None:
        return _retract_by_afmformats(path, case.index, None)
    if "ntmdt" in path.name:  # afmformats multiplies the current [nA] by 1e-9 and the sensitivity [m/A]
        return _retract_by_afmformats(path, case.index, {"spring constant": k, "sensitivity": s * 1e9})
    return _retract_by_afmformats(path, case.index, {"spring constant": k, "sensitivity": s})


def _running_median(y: np.ndarray, w: int) -> np.ndarray:
    return np.median(np.lib.stride_tricks.sliding_window_view(y, w), axis=1)


@dataclass(frozen=True)
class Reference:
    """The reference estimator's result: F_crit and the numbers to draw it by."""

    f_crit: float
    baseline: float  # the median of the far retract
    minimum: float  # the running median's minimum
    at: int  # its sample (centre of the window)
    window: int  # running-median width
    tail_start: int  # first sample of the far retract


def reference_pulloff(retract: np.ndarray, tail: float = 0.25, tilt: bool = False) -> Reference:
    """The reference pull-off of a retract (force in time order, contact -> free).

    Baseline: the median of the last ``tail`` of the samples (at least 10). Noise: 1.4826 x the MAD
    of their successive differences / sqrt 2. The deepest level: the minimum of the running median
    of the samples before that window, over ``w`` samples, ``w`` the smallest odd width that makes
    the running median's noise (about 1.25 sigma / sqrt w) 2.5 % of the depth a 3-sample running
    median shows, but no wider than half the dip (the samples of that running median below half
    its depth) and within 3 .. 1/20 of the retract. F = baseline - that minimum. With ``tilt`` the
    baseline is the least-squares line through the far part, at the minimum (JPK DP's "offset and
    tilt"), for the curves whose free part is straight and visibly tilted by eye.
    """
    y = np.asarray(retract, dtype=float)
    y = y[np.isfinite(y)]
    n_tail = max(int(tail * y.size), 10)
    far, body = y[-n_tail:], y[:-n_tail]
    base = float(np.median(far))
    steps = np.diff(far)
    sigma = 1.4826 * np.median(np.abs(steps - np.median(steps))) / np.sqrt(2)
    rough = _running_median(body, 3)
    depth0 = base - rough.min()
    w = int(np.ceil((1.25 * sigma / (0.025 * max(depth0, 1e-300))) ** 2)) if depth0 > 0 else 3
    half_width = int(np.sum(rough < base - depth0 / 2)) // 2
    w = int(np.clip(min(w, max(half_width, 3)) | 1, 3, max(3, (y.size // 20) | 1)))
    smooth = _running_median(body, w)
    at = int(smooth.argmin()) + w // 2
    if tilt:  # the line through the far part, at the minimum
        base = float(np.polyval(np.polyfit(np.arange(y.size - n_tail, y.size), far, 1), at))
    minimum = float(smooth[at - w // 2])
    return Reference(base - minimum, base, minimum, at, w, y.size - n_tail)


# ------------------------------------------------------------------------------------- the pipeline
def pipeline_result(case: Case):
    """(curves, pull-off result with the policy's ``usable``) of a case's file, read as a user would."""
    from afmpipe.io import read_curves
    from afmpipe.manifest import FileGroup
    from afmpipe.pulloff import extract_pulloff
    from afmpipe.quality import QualityPolicy, apply_policy

    session = None
    if case.calibration is not None:
        k, s = case.calibration
        session = SimpleNamespace(probe=SimpleNamespace(spring_constant=k, deflection_sensitivity=s,
                                                        calibration="fill"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        curves = read_curves(REAL / case.path, FileGroup("*", options=dict(case.options)), session)
    res = extract_pulloff(curves)
    res["rh"] = ("curve", np.full(res.sizes["curve"], 50.0))  # the policy needs an RH: any will do
    return curves, apply_policy(res, QualityPolicy())


def _flags(q: int) -> str:
    from afmpipe.curves import QUALITY_FLAGS

    return ",".join(n for n, b in QUALITY_FLAGS.items() if int(q) & b) or "-"


@dataclass
class Row:
    case: Case
    ref: Reference | None
    f_crit: float
    flags: str
    usable: bool
    n_events: int

    @property
    def ratio(self) -> float:
        return self.f_crit / self.ref.f_crit if self.ref is not None and self.ref.f_crit > 0 else float("nan")


_CACHE: dict[str, tuple] = {}


def _evaluate(case: Case, tmp: Path) -> tuple[Row, object, object]:
    key = _case_id(case) + case.path
    if key not in _CACHE:
        curves, res = pipeline_result(case)
        _CACHE[key] = (curves, res)
    curves, res = _CACHE[key]
    i = case.index
    ref = reference_pulloff(reference_retract(case, tmp), case.tail, case.tilt)
    row = Row(case, ref, float(res["f_crit"].values[i]), _flags(res["quality"].values[i]),
              bool(res["usable"].values[i]), int(res["n_events"].values[i]))
    return row, curves, res


def _present(case: Case) -> bool:
    return (REAL / case.path).is_file()


# ------------------------------------------------------------------------------------------ tests
def test_every_real_file_has_a_case(real_data):
    """A new real file needs its classification here (and its figure looked at once)."""
    skip = {"SOURCES.md", "LICENSE.afmformats.txt"}
    files = {str(p.relative_to(real_data)) for folder in ("afm", "afm_text")
             for p in (real_data / folder).rglob("*") if p.is_file() and p.name not in skip}
    assert files, "no real curve files"
    assert files <= {c.path for c in CASES}


@pytest.mark.parametrize("case", [c for c in CASES if c.expect == "pulloff"], ids=_case_id)
def test_real_pulloff_matches_the_independent_reference(real_data, tmp_path, case):
    if not _present(case):
        pytest.skip(f"{case.path} is absent")
    row, _, _ = _evaluate(case, tmp_path)
    assert row.usable, f"{_case_id(case)} ({case.why}): not usable, flags {row.flags}"
    assert row.f_crit == pytest.approx(row.ref.f_crit, rel=TOLERANCE), (
        f"{_case_id(case)} ({case.why}): F_crit {row.f_crit:.4g} N "
        f"against the reference {row.ref.f_crit:.4g} N")


@pytest.mark.parametrize("case", [c for c in CASES if c.expect == "none"], ids=_case_id)
def test_degenerate_real_curves_are_not_usable(real_data, tmp_path, case):
    if not _present(case):
        pytest.skip(f"{case.path} is absent")
    row, _, _ = _evaluate(case, tmp_path)
    assert not row.usable, f"{_case_id(case)} ({case.why}): usable with F_crit {row.f_crit:.4g} N"
    assert not row.f_crit <= 0  # F_crit is > 0 or NaN


def test_real_curves_table(real_data, tmp_path, capsys):
    """Every real curve: reference, F_crit, ratio, flags, usable (printed; the assertions are above)."""
    rows = [_evaluate(c, tmp_path)[0] for c in CASES if _present(c)]
    with capsys.disabled():
        print("\n" + format_table(rows))
    assert len(rows) == sum(_present(c) for c in CASES)


def format_table(rows: list[Row]) -> str:
    """The rows as a plain-text table."""
    out = [f"{'file':<58} {'#':>2} {'expect':<7} {'ref [N]':>10} {'F_crit [N]':>10} {'ratio':>6} "
           f"{'ev':>2} {'usable':<6} flags"]
    for r in rows:
        out.append(f"{Path(r.case.path).name[:58]:<58} {r.case.index:>2} {r.case.expect:<7} "
                   f"{r.ref.f_crit:>10.4g} {r.f_crit:>10.4g} {r.ratio:>6.3f} {r.n_events:>2} "
                   f"{str(r.usable):<6} {r.flags}")
    return "\n".join(out)


# ---------------------------------------------------------------------------------------- figures
def write_figures(out: Path = OUT) -> list[Path]:
    """One PNG per real curve: the retract with afmpipe's free baseline, deepest level and final
    detachment, and the reference's baseline and minimum; a zoom on the bottom beside it."""
    import tempfile

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from afmpipe.curves import SEGMENTS, curve_values

    out.mkdir(parents=True, exist_ok=True)
    written = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in CASES:
            if not _present(case):
                continue
            row, curves, res = _evaluate(case, Path(tmp))
            i = case.index
            seg = curve_values(curves, "segment", i)  # either sample layout (padded or ragged)
            ret = seg == SEGMENTS["retract"]
            z = curve_values(curves, "piezo_height", i)[ret]
            f = curve_values(curves, "force", i)[ret]
            if z.size and z[-1] < z[0]:
                z, f = z[::-1], f[::-1]
            fig, axes = plt.subplots(1, 2, figsize=(14, 4.2))
            for ax, zoom in zip(axes, (False, True), strict=True):
                _draw(ax, z, f, res, i, row, zoom)
            fig.suptitle(f"{Path(case.path).name} #{i} ({case.expect}: {case.why})\n"
                         f"reference {row.ref.f_crit:.4g} N, "
                         f"F_crit {row.f_crit:.4g} N, ratio {row.ratio:.3f}, events {row.n_events}, "
                         f"usable {row.usable}, flags {row.flags}", fontsize=9)
            fig.tight_layout()
            path = out / f"{Path(case.path).name}_{i}.png"
            fig.savefig(path, dpi=80)
            plt.close(fig)
            written.append(path)
    return written


def _draw(ax, z, f, res, i, row: Row, zoom: bool) -> None:
    """The retract (nm, nN) with both estimates; ``zoom``: around the deepest level."""
    zn, fn = z * 1e9, f * 1e9
    ax.plot(zn, fn, ".", ms=1.5, color="0.5", label="retract")
    ref = row.ref
    ax.axhline(ref.baseline * 1e9, color="tab:blue", lw=0.8, ls=":", label="reference baseline")
    if ref.at < zn.size:
        ax.plot([zn[ref.at]], [ref.minimum * 1e9], "s", mfc="none", color="tab:blue",
                label="reference minimum")
    zd, base, slope = (float(res[v].values[i]) for v in ("deepest_height", "baseline", "baseline_slope"))
    if np.isfinite(base) and np.isfinite(slope):
        z0 = zd if np.isfinite(zd) else float(z[-1])
        ax.plot(zn, (base + slope * (z - z0)) * 1e9, color="tab:green", lw=1, label="free baseline")
    if np.isfinite(row.f_crit):
        ax.plot([zd * 1e9], [(base - row.f_crit) * 1e9], "o", color="tab:red", label="deepest level")
        zf = float(res["detach_height"].values[i])
        if np.isfinite(zf):
            ax.axvline(zf * 1e9, color="tab:red", lw=0.6, ls="--", label="final detachment")
    if zoom and np.isfinite(ref.f_crit):
        centre = zd * 1e9 if np.isfinite(zd) else zn[min(ref.at, zn.size - 1)]
        span = max(0.08 * (zn.max() - zn.min()), 1e-3)
        ax.set_xlim(centre - span, centre + span)
        depth = max(ref.f_crit, np.nan_to_num(row.f_crit)) * 1e9
        if not depth > 0:  # no adhesion: the whole range
            depth = max((np.nanmax(f) - np.nanmin(f)) * 1e9, 1e-3)
        ax.set_ylim(ref.baseline * 1e9 - 1.4 * depth, ref.baseline * 1e9 + 0.6 * depth)
    ax.set_xlabel("piezo height (nm)")
    ax.set_ylabel("force (nN)")
    if not zoom:
        ax.legend(fontsize=6, loc="best")


@pytest.mark.slow
def test_figures_of_every_real_curve(real_data):
    """The figures are written (``processed/pulloff_real/``, git-ignored), one per curve."""
    written = write_figures()
    assert len(written) == sum(_present(c) for c in CASES)


if __name__ == "__main__":
    for p in write_figures():
        print(p)
