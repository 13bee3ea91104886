"""Shared fixtures. Real recordings live in ../shared/data/real beside the repository; tests that
use them skip cleanly when the folder is absent (nothing of them is copied into the repository)."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests are seeded: the same cases on every run (CI included), no wall-clock deadline.
settings.register_profile("fleetmine", derandomize=True, deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "fleetmine"))

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent

# Helper modules of the test folders. pytest's importlib mode puts no test folder on sys.path,
# so they are registered here once under these names (``import ingest_builders`` ...).
HELPER_MODULES = {
    "helpers_ts": "helpers_ts.py",
    "ingest_builders": "ingest/builders.py",
    "rosbuild": "ingest/rosbuild.py",
    "fleet_helpers": "fleet/fleet_helpers.py",
    "fleet_plugins": "fleet/fleet_plugins.py",
    "mining_synth": "mining/synth.py",
    "front_scene": "mining/front_scene.py",
    "fuzz_harness": "fuzz/fuzz_harness.py",
    "fuzz_targets": "fuzz/fuzz_targets.py",
}


def _register(name: str, path: Path) -> None:
    if name in sys.modules or not path.is_file():
        return
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load test helper {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)


for _name, _relative in HELPER_MODULES.items():
    _register(_name, TESTS / _relative)

REAL_DATA = Path(os.environ.get("FLEETMINE_REAL_DATA", REPO.parent / "shared" / "data" / "real"))


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The folder of real sample recordings; skips the test when it is absent."""
    if not REAL_DATA.is_dir():
        pytest.skip(f"real sample data not present at {REAL_DATA}")
    return REAL_DATA
