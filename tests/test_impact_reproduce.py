"""The paper-reproduction workflow writes its figures and table (slow: a coarse sweep of 48 impacts)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

WORKFLOW = Path(__file__).resolve().parents[1] / "workflows" / "reproduce_paper.py"


@pytest.mark.slow
def test_reproduce_paper_quick(tmp_path):
    spec = importlib.util.spec_from_file_location("reproduce_paper", WORKFLOW)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--quick", "--out", str(tmp_path)]) == 0
    for name in ("fig4_de_wet_vs_v0.png", "fig5_collapse.png", "de_wet_at_1ms.md", "de_wet_at_1ms.csv"):
        assert (tmp_path / name).stat().st_size > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["fit"]) >= {"a", "b", "c"}
    assert summary["max_closure_rel"] < 1e-6
    rows = (tmp_path / "de_wet_at_1ms.csv").read_text().splitlines()
    assert len(rows) == 1 + len(mod.DELTAS)
    # against the paper's published numbers (section 4): "about 20 uJ" in M5 at 1 m/s (the dissipated
    # work is the analogue, docs/impact_model.md) and M5's loss "nearly one third" of M50's
    table = [dict(zip(rows[0].split(","), map(float, row.split(",")), strict=True)) for row in rows[1:]]
    for row in table:
        assert 15.0 <= row["M5_de_dissipated_uJ"] <= 25.0, row
        assert 0.25 <= row["ratio_M5_M50"] <= 0.5, row
    assert summary["fit"]["n"] == summary["outcomes"]["rebound"]
