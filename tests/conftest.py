"""Shared fixtures. Real recordings live in ../shared/data/real beside the repository; tests that
use them skip cleanly when the folder is absent (nothing of them is copied into the repository)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests are seeded: the same cases on every run (CI included), no wall-clock deadline.
settings.register_profile("fleetmine", derandomize=True, deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "fleetmine"))

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = Path(os.environ.get("FLEETMINE_REAL_DATA", REPO.parent / "shared" / "data" / "real"))


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The folder of real sample recordings; skips the test when it is absent."""
    if not REAL_DATA.is_dir():
        pytest.skip(f"real sample data not present at {REAL_DATA}")
    return REAL_DATA
