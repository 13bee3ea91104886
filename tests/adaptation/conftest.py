"""Fixtures of the adaptation tests: one small seeded synthetic drive, written as a unified MCAP
with its ground truth and mined with fleetmine.mining (real components, built once per session)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass(frozen=True)
class MinedDrive:
    recording: Path
    gt_dir: Path
    collection: Path


@pytest.fixture(scope="session")
def mined_drive(tmp_path_factory: pytest.TempPathFactory) -> MinedDrive:
    import torch

    from fleetmine.mining import mine_recording
    from fleetmine.samples import GroundTruthSink, McapSink, feed, generate

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("adapt_drive")
    drive = generate(kind="kitti", frames=6, seed=5, size="small", domain="dusk")
    rec, gt = root / "drive.mcap", root / "gt"
    feed(drive, [McapSink(drive, rec), GroundTruthSink(drive, gt)])
    result = mine_recording(rec, root / "mined")
    return MinedDrive(recording=rec, gt_dir=gt, collection=result.collection)


@pytest.fixture(scope="session")
def gt_samples(mined_drive: MinedDrive):
    from fleetmine.adaptation.labelled import ground_truth_samples

    return ground_truth_samples(mined_drive.recording, mined_drive.gt_dir)
