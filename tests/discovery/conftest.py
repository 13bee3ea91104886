"""A tiny ground-truth collection rendered once per test run (two short seeded synthetic drives)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from fleetmine.samples.collection import SyntheticCollectionConfig, make_gt_collection

TINY = SyntheticCollectionConfig(seeds=(7, 8), frames=30, frame_stride=3, min_length=2)


@pytest.fixture(scope="session")
def tiny_source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tiny")
    return make_gt_collection(out, TINY).parent


@pytest.fixture
def tiny(tiny_source: Path, tmp_path: Path) -> Path:
    """A fresh copy (recordings + collection, no crop cache) that a test may modify."""
    dst = tmp_path / "tiny"
    shutil.copytree(tiny_source, dst, ignore=shutil.ignore_patterns(".cache"))
    return dst / "collection"
