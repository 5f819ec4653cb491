"""The study report: the Kelvin test across sessions as one HTML page, two PNGs and a JSON table.

Figures (matplotlib :class:`~matplotlib.figure.Figure` objects, no pyplot state):

* ``rhc_vs_roughness.png``: each session's fitted critical RH with its interval against its RMS
  roughness R_q, beside the Kelvin curves ``RH_c(R_q)`` (spherical meniscus, factor 2, [paper] Eq. 5;
  and cylindrical, without the factor) at each of the study's temperatures, and each session's Kelvin
  interval; a session without a second regime in its data is drawn as a lower bound at the highest RH
  it measured.
* ``fsat_vs_diameter.png``: the fitted saturation force against the probe diameter, beside
  ``pi gamma d`` (the paper's equal-sphere form) and ``4 pi gamma R`` (sphere-plate).

Text from the store (session names, verdicts) is escaped before it reaches the page.
"""

from __future__ import annotations

import base64
import html
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from ..core.constants import ZERO_CELSIUS
from .figures import save_png

__all__ = ["figure_rhc_vs_roughness", "figure_fsat_vs_diameter", "render_study_report", "study_text",
           "STUDY_FILES"]

#: The files of a study report.
STUDY_FILES = {"html": "study.html", "rhc": "rhc_vs_roughness.png", "fsat": "fsat_vs_diameter.png",
               "json": "study.json"}


def _col(ds: xr.Dataset, name: str) -> np.ndarray:
    return np.asarray(ds[name].values, float) if name in ds else np.full(ds.sizes.get("session", 0), np.nan)


def _txt(v: Any) -> str:
    return str(v).replace("$", r"\$")


def _temperatures(ds: xr.Dataset) -> list[float]:
    """The study's distinct temperatures (to 0.1 K), each a Kelvin curve."""
    t = _col(ds, "temperature")
    return sorted({round(float(x), 1) for x in t[np.isfinite(t)]})


def figure_rhc_vs_roughness(ds: xr.Dataset) -> Figure:
    """Fitted critical RH (interval) against R_q, with the Kelvin curves (factor 2 and without)."""
    from ..study import kelvin_rh_c

    fig = Figure(figsize=(7.2, 4.8))
    ax = fig.add_subplot()
    rq = _col(ds, "roughness_rms") * 1e9
    good = rq[np.isfinite(rq)]
    lo_x, hi_x = (max(0.3, good.min() * 0.6), good.max() * 1.4) if good.size else (0.5, 10.0)
    grid = np.linspace(lo_x, hi_x, 200)
    temps = _temperatures(ds)
    liquid = str(ds["liquid"].values[0]) if "liquid" in ds and ds.sizes.get("session") else "water"
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown"]
    for j, t in enumerate(temps):
        c = colors[j % len(colors)]
        ax.plot(grid, kelvin_rh_c(grid * 1e-9, t, factor=2.0, liquid=liquid), "-", color=c, lw=1.4,
                label=f"Kelvin, factor 2 (spherical), {t - ZERO_CELSIUS:.1f} degC")
        ax.plot(grid, kelvin_rh_c(grid * 1e-9, t, factor=1.0, liquid=liquid), ":", color=c, lw=1.4,
                label=f"Kelvin, no factor 2 (cylindrical), {t - ZERO_CELSIUS:.1f} degC")
    names = ds["session"].values.astype(str)
    fit, lo, hi = _col(ds, "rh_c_fit"), _col(ds, "rh_c_ci_low"), _col(ds, "rh_c_ci_high")
    klo, khi = _col(ds, "rh_c_kelvin_factor2_low"), _col(ds, "rh_c_kelvin_factor2_high")
    top = _col(ds, "rh_max_used")
    t_s = _col(ds, "temperature")
    for i, name in enumerate(names):
        tj = min(range(len(temps)), key=lambda j: abs(temps[j] - t_s[i])) if temps else 0
        c = colors[tj % len(colors)]
        if np.isfinite(khi[i]):  # the session's Kelvin interval (R_q and T ranges), a thin bar
            ax.plot([rq[i] * 1.015] * 2, [klo[i], khi[i]], "-", color=c, lw=5, alpha=0.3,
                    solid_capstyle="butt")
        if np.isfinite(fit[i]):
            ax.errorbar([rq[i]], [fit[i]], yerr=[[fit[i] - lo[i]], [hi[i] - fit[i]]], fmt="o", color=c, ms=5,
                        capsize=3)
        elif np.isfinite(top[i]):
            ax.annotate("", xy=(rq[i], top[i] + 6), xytext=(rq[i], top[i]),
                        arrowprops={"arrowstyle": "-|>", "color": c})
            ax.plot([rq[i]], [top[i]], "_", color=c, ms=12, mew=2)
        y = fit[i] if np.isfinite(fit[i]) else top[i]
        if np.isfinite(y):
            ax.annotate(_txt(name), (rq[i], y), xytext=(6, -10), textcoords="offset points", fontsize=7)
    ax.errorbar([], [], yerr=[], fmt="o", color="0.3", label="fitted critical RH (interval)")
    ax.plot([], [], "_", color="0.3", ms=12, mew=2,
            label="no second regime: critical RH above the highest RH measured (arrow)")
    ax.plot([], [], "-", color="0.3", lw=5, alpha=0.3, label="Kelvin interval of the session (R_q, T)")
    ax.set_xlabel("sample RMS roughness R_q (nm)")
    ax.set_ylabel("critical RH (%RH)")
    ax.set_xlim(lo_x, hi_x)
    ax.set_ylim(0, 100)
    ax.set_title("critical RH against roughness: the Kelvin test across sessions", fontsize=10)
    ax.legend(fontsize=6.5, loc="lower right")
    fig.tight_layout()
    return fig


def figure_fsat_vs_diameter(ds: xr.Dataset) -> Figure:
    """Fitted F_sat against the probe diameter, with pi gamma d and 4 pi gamma R."""
    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.add_subplot()
    d = _col(ds, "probe_diameter") * 1e6
    f, fe = _col(ds, "f_sat") * 1e6, _col(ds, "f_sat_stderr") * 1e6
    gamma = _col(ds, "surface_tension")
    g = float(np.nanmedian(gamma)) if np.isfinite(gamma).any() else np.nan
    good = d[np.isfinite(d)]
    grid = np.linspace(0, (good.max() if good.size else 20.0) * 1.25, 100)
    ax.plot(grid, np.pi * g * grid, "--", color="tab:purple",
            label=f"pi gamma d (gamma = {g * 1e3:.1f} mN/m)")
    ax.plot(grid, 4 * np.pi * g * grid / 2, "-.", color="tab:green", label="4 pi gamma R (sphere-plate)")
    ok = np.isfinite(f)
    ax.errorbar(d[ok], f[ok], yerr=np.where(np.isfinite(fe[ok]), fe[ok], 0), fmt="o", color="k", capsize=3,
                label="fitted F_sat (one point per session)")
    for i, name in enumerate(ds["session"].values.astype(str)):
        if ok[i]:
            ax.annotate(_txt(name), (d[i], f[i]), xytext=(5, -10), textcoords="offset points", fontsize=7)
    ax.set_xlabel("probe diameter d (um)")
    ax.set_ylabel("saturation force F_sat (uN)")
    ax.set_xlim(0, grid[-1])
    ax.set_ylim(0, None)
    ax.set_title("saturation force against probe diameter", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig


def _fmt(v: float, scale: float = 1.0, digits: int = 1) -> str:
    return f"{v * scale:.{digits}f}" if np.isfinite(v) else "-"


def study_rows(ds: xr.Dataset) -> list[dict[str, Any]]:
    """The study table as JSON-able rows (SI; RH in percent)."""
    rows = []
    for i, name in enumerate(ds["session"].values.astype(str)):
        row: dict[str, Any] = {"session": name}
        for k in ds.data_vars:
            v = ds[k].values[i]
            row[k] = (None if isinstance(v, float) and not np.isfinite(v) else
                      (v.item() if hasattr(v, "item") else str(v)))
        rows.append(row)
    return rows


def study_text(ds: xr.Dataset) -> str:
    """The Kelvin test as lines of text, one per session."""
    lines = ["the Kelvin test across sessions (critical RH: fit [interval] vs Kelvin factor 2 [interval], "
             "no factor 2 [interval])"]
    for r in study_rows(ds):
        def g(k, r=r):
            return r.get(k) if r.get(k) is not None else float("nan")

        lines.append(
            f"  {r['session']}: R_q {_fmt(g('roughness_rms'), 1e9, 2)} nm, "
            f"T {_fmt(g('temperature') - ZERO_CELSIUS)} degC: fit {_fmt(g('rh_c_fit'))} "
            f"[{_fmt(g('rh_c_ci_low'))}, {_fmt(g('rh_c_ci_high'))}] %RH; "
            f"Kelvin {_fmt(g('rh_c_kelvin_factor2'))} [{_fmt(g('rh_c_kelvin_factor2_low'))}, "
            f"{_fmt(g('rh_c_kelvin_factor2_high'))}] -> {r['verdict_factor2']}; no factor 2 "
            f"{_fmt(g('rh_c_kelvin_no_factor2'))} -> {r['verdict_no_factor2']}; F_sat "
            f"{_fmt(g('f_sat'), 1e6, 3)} uN vs pi gamma d {_fmt(g('f_sat_pi_gamma_d'), 1e6, 3)} uN")
    return "\n".join(lines)


def _table_html(ds: xr.Dataset) -> str:
    head = ["session", "R_q (nm)", "T (degC)", "RH_c fit [interval] (%RH)", "Kelvin factor 2 [interval]",
            "verdict", "Kelvin no factor 2 [interval]", "verdict", "d (um)", "F_sat fit (uN)",
            "pi gamma d (uN)", "4 pi gamma R (uN)"]
    out = ["<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"]
    for r in study_rows(ds):
        def g(k, r=r):
            return r.get(k) if r.get(k) is not None else float("nan")

        def iv(k, g=g):
            return f"{_fmt(g(k))} [{_fmt(g(k + '_low'))}, {_fmt(g(k + '_high'))}]"

        cells = [r["session"], _fmt(g("roughness_rms"), 1e9, 2), _fmt(g("temperature") - ZERO_CELSIUS),
                 f"{_fmt(g('rh_c_fit'))} [{_fmt(g('rh_c_ci_low'))}, {_fmt(g('rh_c_ci_high'))}]",
                 iv("rh_c_kelvin_factor2"), r["verdict_factor2"], iv("rh_c_kelvin_no_factor2"),
                 r["verdict_no_factor2"], _fmt(g("probe_diameter"), 1e6, 2), _fmt(g("f_sat"), 1e6, 3),
                 _fmt(g("f_sat_pi_gamma_d"), 1e6, 3), _fmt(g("f_sat_4_pi_gamma_r"), 1e6, 3)]
        out.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    return "\n".join(out + ["</table>"])


def _page(ds: xr.Dataset, png: dict[str, bytes], source: str) -> str:
    imgs = "".join(f'<figure><img alt="{html.escape(k)}" src="data:image/png;base64,'
                   f'{base64.b64encode(v).decode()}"></figure>' for k, v in png.items())
    note = (f"Kelvin equation: {ds.attrs.get('kelvin_equation', '')}. Each session's prediction interval "
            f"spans R_q within +-{100 * float(ds.attrs.get('roughness_rel_err', 0)):.0f} % (an assumption) "
            "and the session's measured temperatures (5th-95th percentile of its usable curves); "
            f"{ds.attrs.get('interval_rule', '')}.")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>afmpipe study</title><style>"
            "body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse;"
            "font-size:13px}td,th{border:1px solid #ccc;padding:3px 6px}img{max-width:100%}</style></head>"
            "<body>"
            f"<h1>The Kelvin test across sessions</h1><p>Store: {html.escape(source)}</p>"
            f"<p>{html.escape(note)}</p>{imgs}<h2>Sessions</h2>{_table_html(ds)}</body></html>")


def render_study_report(ds: xr.Dataset, out_dir: str | os.PathLike[str],
                        source: str = "") -> tuple[Path, list[Path]]:
    """Write ``study.html`` (figures embedded), the two PNGs and ``study.json`` into ``out_dir``.

    Each file is written to a staging folder, then renamed into place (the HTML last).

    Returns
    -------
    (html, pngs)
    """
    import io

    final = Path(out_dir)
    final.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".study-", dir=final))
    try:
        png: dict[str, bytes] = {}
        for key, fig in (("rhc", figure_rhc_vs_roughness(ds)), ("fsat", figure_fsat_vs_diameter(ds))):
            save_png(fig, stage / STUDY_FILES[key])
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=90)
            png[key] = buf.getvalue()
        summary = {"source": source, "sessions": study_rows(ds),
                   "attrs": {k: str(v) for k, v in ds.attrs.items()}}
        (stage / STUDY_FILES["json"]).write_text(json.dumps(summary, indent=1), encoding="utf-8")
        (stage / STUDY_FILES["html"]).write_text(_page(ds, png, source), encoding="utf-8")
        for key in ("rhc", "fsat", "json", "html"):
            os.replace(stage / STUDY_FILES[key], final / STUDY_FILES[key])
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return final / STUDY_FILES["html"], [final / STUDY_FILES["rhc"], final / STUDY_FILES["fsat"]]
