"""The exports: CSV files and an XLSX workbook of the store's tables, checked against the store itself."""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd
import pytest

from afmpipe.cli import main as afmpipe_main
from afmpipe.core.store import GROUPS, read_group
from afmpipe.export import TABLES, export, export_tables


@pytest.fixture(scope="module")
def store(fit_store):
    return fit_store


def test_csv_tables_hold_the_stores_numbers(store, fit_session, tmp_path):
    written = export(store, csv=tmp_path / "csv")
    assert [p.name for p in written["csv"]] == [f"{t}.csv" for t in TABLES]
    curves = pd.read_csv(tmp_path / "csv" / "curves.csv")
    stored = read_group(store, GROUPS["curves"])
    law = read_group(store, GROUPS["rh_law"])
    assert len(curves) == stored.sizes["curve"]
    np.testing.assert_allclose(curves["f_crit_N"], stored["f_crit"].values, rtol=1e-12, equal_nan=True)
    assert (curves["used_in_fit"].astype(bool) == law["used"].values.astype(bool)).all()
    assert (curves.loc[~curves["used_in_fit"], "why_not_used"].fillna("") != "").all()
    # the plateau table against a groupby of the curves' own table
    plateaus = pd.read_csv(tmp_path / "csv" / "plateaus.csv")
    by = curves[curves["used_in_fit"]].groupby("plateau")["f_crit_N"]
    for _, row in plateaus[plateaus["n_used"] > 1].iterrows():
        assert row["f_mean_N"] == pytest.approx(by.mean()[row["plateau"]], rel=1e-12)
        assert row["f_sem_N"] == pytest.approx(by.sem()[row["plateau"]], rel=1e-12)
    assert plateaus["n_curves"].sum() == len(curves)
    # the law: the stored parameters, the critical RH's interval beside its value
    table = pd.read_csv(tmp_path / "csv" / "law.csv").set_index("quantity")
    from afmpipe.humidity import MODELS

    for p in MODELS[str(law["model"].values)].params:
        name = "rh_c_fit" if p == "rh_c" else p
        assert table.loc[p, "value"] == pytest.approx(float(law[name]))
        assert table.loc[p, "stderr"] == pytest.approx(float(law[name + "_stderr"]))
    assert table.loc["rh_c", "ci_low"] == pytest.approx(float(law["rh_c_ci_low"]))
    assert table.loc["redchi", "value"] == pytest.approx(float(law["redchi"]))
    # provenance: an input's sha256 is that of the file on disk
    prov = pd.read_csv(tmp_path / "csv" / "provenance.csv")
    f = sorted((fit_session.path / "curves").iterdir())[0]
    key = f"input sha256: curves/{f.name}"
    assert hashlib.sha256(f.read_bytes()).hexdigest() in set(prov.loc[prov["key"] == key, "value"])
    verdicts = pd.read_csv(tmp_path / "csv" / "verdicts.csv")
    assert {"kelvin", "saturation", "rh_log_overlap"} <= set(verdicts["verdict"])


def test_xlsx_workbook_has_one_sheet_per_table(store, tmp_path, capsys):
    openpyxl = pytest.importorskip("openpyxl")
    out = tmp_path / "book.xlsx"
    assert afmpipe_main(["export", str(store), "--xlsx", str(out), "--csv", str(tmp_path / "c")]) == 0
    assert str(out) in capsys.readouterr().out
    book = openpyxl.load_workbook(out, read_only=True)
    assert book.sheetnames == list(TABLES)
    header = [c.value for c in next(book["curves"].iter_rows(max_row=1))]
    assert header[:5] == ["session", "file", "index_in_file", "acquired_utc", "rh_percent"]
    assert "why_not_used" in header
    sheets = pd.read_excel(out, sheet_name=None)
    csv = pd.read_csv(tmp_path / "c" / "curves.csv")
    np.testing.assert_allclose(sheets["curves"]["f_crit_N"], csv["f_crit_N"], rtol=1e-12, equal_nan=True)
    assert afmpipe_main(["export", str(store)]) == 2  # nothing asked for: one line, exit 2
    assert "--csv" in capsys.readouterr().err


def test_tables_from_partial_groups():
    tables = export_tables({})
    assert set(tables) == set(TABLES) and all(t.empty for t in tables.values())
