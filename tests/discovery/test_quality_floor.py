"""Quality floor of discovery on a small seeded synthetic GT collection (held-out seeds 3000-3003;
the packaged embedder was trained on seeds 0-23, known classes only). The floors sit 0.05 below
the values measured when they were set (FLOORS_MEASURED); a regression of the embedder, the
crops or the clustering that costs more than that fails here."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleetmine.discovery.compare import compare_methods
from fleetmine.discovery.crops import CropConfig, load_track_crops
from fleetmine.samples.collection import SyntheticCollectionConfig, make_gt_collection

pytestmark = pytest.mark.slow

SEEDS = (3000, 3001, 3002, 3003)
MARGIN = 0.05
FLOORS_MEASURED = {"homogeneity@0.3": 0.774, "ami@0.0": 0.651, "unseen_ami@0.3": 0.464}  # measured 2026-12-16


def test_triplet_hdbscan_keeps_its_quality(tmp_path: Path) -> None:
    coll = make_gt_collection(tmp_path, SyntheticCollectionConfig(seeds=SEEDS, frames=120, frame_stride=3))
    crops = load_track_crops(coll, CropConfig(size=64))
    assert len(crops) > 200 and len(set(crops.labels[~crops.known])) >= 6
    result = compare_methods(crops, unseen=~crops.known, fractions=(0.0, 0.3))
    got = {(p.method, p.subset, p.outlier_fraction): p for p in result.points}
    triplet = got[("triplet-hdbscan", "all", 0.3)]
    measured = {"homogeneity@0.3": triplet.homogeneity, "ami@0.0": got[("triplet-hdbscan", "all", 0.0)].ami,
                "unseen_ami@0.3": got[("triplet-hdbscan", "unseen", 0.3)].ami}
    for key, value in measured.items():
        assert value >= FLOORS_MEASURED[key] - MARGIN, (key, value, measured)
    # and the learnt embedding beats the weight-free colour histogram clearly
    assert triplet.homogeneity > got[("colour-hdbscan", "all", 0.3)].homogeneity + 0.1
