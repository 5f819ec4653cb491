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
