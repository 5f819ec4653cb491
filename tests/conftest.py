"""Shared fixtures: where the real data lives, and small helpers."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = REPO.parent / "shared" / "real_data"


@pytest.fixture(scope="session")
def real_data() -> Path:
    """``../shared/real_data``; tests that need it skip cleanly where it is absent."""
    if not REAL_DATA.is_dir():
        pytest.skip("../shared/real_data is not present on this machine")
    return REAL_DATA
