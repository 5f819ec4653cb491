"""The store's results as tables for a spreadsheet: CSV files or one XLSX workbook.

:func:`export_tables` turns the quasi-static groups into tables (never opening the store);
:func:`export` reads a store and writes them (``afmpipe export STORE --csv DIR --xlsx FILE``).

=============  ======================================================================================
table          rows
=============  ======================================================================================
``curves``     one per curve: file, index in file, time, RH, T, plateau, F_crit and its error, the
               detachment height, baseline, S/N, events, flags, whether usable/used and why not,
               the fit's residual and weight
``plateaus``   one per RH plateau: RH, curves, used, excluded, mean, sd and sem of F_crit
``law``        the law's parameters with errors and intervals, the Kelvin and pi gamma d
               predictions, the fit's statistics, and the model chosen
``verdicts``   the report's verdicts (:mod:`afmpipe.reporting.verdicts`)
``provenance`` per group: software version, git commit, time written, settings and the inputs'
               sha256
=============  ======================================================================================

Every table's first column is ``session``: :func:`export` writes one session of the store, or all of
them one below the other (the default for a store of several sessions).

SI units throughout (RH in percent, temperature in degC), named in each column's header. The XLSX
needs ``openpyxl`` (``pip install afmpipe[export]``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

__all__ = ["TABLES", "export_tables", "export", "write_csv", "write_xlsx"]

#: The tables, in the order of the workbook's sheets.
TABLES = ("curves", "plateaus", "law", "verdicts", "provenance")


def _curves(curves: xr.Dataset | None, law: xr.Dataset | None) -> pd.DataFrame:
    from .reporting.curvedata import curve_table

    if curves is None or not curves.sizes.get("curve"):
        return pd.DataFrame()
    t = curve_table(curves, law)
    n = t.n

    def from_law(name):
        ok = law is not None and name in law and law[name].size == n
        return law[name].values.astype(float) if ok else np.full(n, np.nan)

    used = (
        law["used"].values.astype(bool)
        if law is not None and "used" in law and law["used"].size == n
        else None
    )
    return pd.DataFrame(
        {
            "file": t.file.astype(str),
            "index_in_file": t.index_in_file,
            "acquired_utc": pd.to_datetime(t.time),
            "rh_percent": t.rh,
            "temperature_degC": t.temperature - 273.15,
            "plateau": t.plateau,
            "f_crit_N": t.f_crit,
            "f_crit_err_N": t.f_crit_err,
            "detach_height_m": t.detach_height,
            "baseline_N": t.baseline,
            "snr": t.snr,
            "n_events": t.n_events,
            "quality_bits": t.quality,
            "flags": [", ".join(t.flags(i)) for i in range(n)],
            "usable": t.usable,
            "used_in_fit": used if used is not None else np.full(n, pd.NA),
            "why_not_used": t.reason.astype(str),
            "residual_N": from_law("residual"),
            "sigma_N": from_law("sigma"),
        }
    )


def _plateaus(summary: Mapping[str, Any] | None) -> pd.DataFrame:
    rows = (summary or {}).get("plateaus", [])
    return pd.DataFrame(
        [
            {
                "plateau": r["plateau"],
                "rh_percent": r["rh"],
                "n_curves": r["n"],
                "n_used": r["n_used"],
                "n_excluded": r["n"] - r["n_used"],
                "f_mean_N": r["f_mean_N"],
                "f_sd_N": r["f_sd_N"],
                "f_sem_N": r["f_sem_N"],
            }
            for r in rows
        ]
    )


def _law(s: Mapping[str, Any] | None) -> pd.DataFrame:
    """The law's parameters and the numbers beside them, one per row."""
    if s is None:
        return pd.DataFrame()
    rows = []
    for p, v in s["parameters"].items():
        lo, hi = (s.get("rh_c_ci_low"), s.get("rh_c_ci_high")) if p == "rh_c" else (None, None)
        rows.append([p, v["value"], v["stderr"], lo, hi, v["units"], "fitted" if v["vary"] else "fixed"])
    extra = [
        ("rh_c_kelvin", s.get("rh_c_kelvin"), "percent", "Kelvin prediction from the roughness (factor 2)"),
        ("rh_c_kelvin_no_factor2", s.get("rh_c_kelvin_no_factor2"), "percent", "cylindrical meniscus"),
        ("roughness", s.get("roughness_m"), "m", "manifest"),
        ("roughness_effective", s.get("roughness_effective_m"), "m", "from the fitted critical RH"),
        ("f_sat_pi_gamma_d", s.get("f_sat_pi_gamma_d_N"), "N", "pi gamma d"),
        ("surface_tension", s.get("surface_tension_N_per_m"), "N/m", s.get("liquid_properties", "")),
        ("molar_volume", s.get("molar_volume_m3_per_mol"), "m^3/mol", s.get("liquid", "")),
        ("temperature", s.get("temperature_K"), "K", s.get("temperature_source", "")),
        ("chisqr", s.get("chisqr"), "1", f"loss {s.get('loss')}"),
        ("redchi", s.get("redchi"), "1", f"n = {s.get('n_used')}, varied parameters {s.get('n_varys')}"),
    ]
    rows += [[k, v, None, None, None, u, note] for k, v, u, note in extra]
    rows.append(
        ["model", None, None, None, None, "", f"{s['model']}: {s.get('model_equation', '')} ({s['reason']})"]
    )
    cols = ["quantity", "value", "stderr", "ci_low", "ci_high", "units", "note"]
    return pd.DataFrame(rows, columns=cols)


def _verdicts(groups: Mapping[str, Any], summary: Mapping[str, Any] | None) -> pd.DataFrame:
    from .reporting.verdicts import verdicts

    rows = verdicts(summary, groups.get("curves"), groups.get("rh_log"))
    return pd.DataFrame([{"verdict": v["key"], "status": v["status"], "text": v["text"]} for v in rows])


def _provenance(groups: Mapping[str, Any]) -> pd.DataFrame:
    from .core.store import GROUPS, parse_provenance

    rows = []
    for short, path in GROUPS.items():
        ds = groups.get(short)
        if ds is None:
            continue
        prov = parse_provenance(ds.attrs)
        for key in ("software_version", "git_commit", "written_utc"):
            if key in ds.attrs:
                rows.append([path, key, str(ds.attrs[key])])
        for k, v in (prov.get("parameters") or {}).items():
            rows.append([path, f"parameter: {k}", json.dumps(v) if not isinstance(v, str) else v])
        for f, sha in (prov.get("inputs_sha256") or {}).items():
            rows.append([path, f"input sha256: {f}", sha])
    return pd.DataFrame(rows, columns=["group", "key", "value"])


def export_tables(groups: Mapping[str, xr.Dataset | None]) -> dict[str, pd.DataFrame]:
    """The tables of :data:`TABLES` from the quasi-static groups (short names or paths -> Dataset).

    Never opens the store; an absent group leaves its tables empty.
    """
    from .humidity.summary import summary_from_dataset
    from .reporting import load_report_inputs

    inp = load_report_inputs(groups)
    law = inp["rh_law"]
    summary = None if law is None else summary_from_dataset(law)
    return {
        "curves": _curves(inp["curves"], law),
        "plateaus": _plateaus(summary),
        "law": _law(summary),
        "verdicts": _verdicts(inp, summary),
        "provenance": _provenance(inp),
    }


def write_csv(tables: Mapping[str, pd.DataFrame], out_dir: str | os.PathLike[str]) -> list[Path]:
    """One ``<table>.csv`` per table into ``out_dir`` (created); UTF-8, ISO times."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, df in tables.items():
        path = out / f"{name}.csv"
        df.to_csv(path, index=False, date_format="%Y-%m-%dT%H:%M:%S.%fZ")
        paths.append(path)
    return paths


def write_xlsx(tables: Mapping[str, pd.DataFrame], path: str | os.PathLike[str]) -> Path:
    """One workbook, a sheet per table (needs ``openpyxl``: ``pip install afmpipe[export]``)."""
    try:
        import openpyxl  # noqa: F401 -- pandas' engine
    except ImportError as exc:
        raise ImportError("--xlsx needs openpyxl: pip install 'afmpipe[export]'") from exc
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with pd.ExcelWriter(path, engine="openpyxl") as xl:
        for name, df in tables.items():
            frame = df.copy()
            for col in frame.columns:  # Excel holds no time zones
                if isinstance(frame[col].dtype, pd.DatetimeTZDtype):
                    frame[col] = frame[col].dt.tz_localize(None)
            frame.to_excel(xl, sheet_name=name, index=False)
    return path


def export(
    store: str | os.PathLike[str],
    *,
    csv: str | os.PathLike[str] | None = None,
    xlsx: str | os.PathLike[str] | None = None,
    session: str | None = None,
) -> dict[str, Any]:
    """Read the store's quasi-static groups and write their tables as CSV files and/or a workbook.

    Parameters
    ----------
    store
        The store.
    csv, xlsx
        The folder for the CSV files, the workbook.
    session
        The session to export (default: every session of the store, one below the other).

    Returns
    -------
    dict
        ``{"csv": [paths], "xlsx": path}`` for what was written.
    """
    from .core.store import GROUPS, read_groups, resolve_session
    from .study import session_names

    names = [resolve_session(store, session)[0]] if session is not None else session_names(store)
    parts = ("curves", "rh_log", "rh_law", "rejected")
    per_session = [(name, export_tables(read_groups(store, [GROUPS[g] for g in parts], session=name)))
                   for name in names]
    tables = {t: pd.concat([tab[t].assign(session=name)[["session", *tab[t].columns]]
                            for name, tab in per_session], ignore_index=True)
              for t in TABLES} if per_session else {t: pd.DataFrame() for t in TABLES}
    out: dict[str, Any] = {}
    if csv is not None:
        out["csv"] = write_csv(tables, csv)
    if xlsx is not None:
        out["xlsx"] = write_xlsx(tables, xlsx)
    return out
