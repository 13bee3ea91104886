"""A small mined synthetic drive laid out as ``fleetmine demo`` lays it out, mined through the CLI.

    <root>/drive.mcap            unified recording (KITTI Raw ingest)
    <root>/ground_truth/         synthetic ground truth (label_02.txt, objects.parquet, ...)
    <root>/mined/                drive.tracks.mcap, drive.mining.json, collection/, drive.report.html
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

FRAMES, SEED = 14, 5


@dataclass(frozen=True)
class MinedDrive:
    root: Path
    recording: Path
    ground_truth: Path
    mined: Path
    mine_output: str

    def copy(self, dst: Path) -> MinedDrive:
        shutil.copytree(self.root, dst)
        return MinedDrive(root=dst, recording=dst / "drive.mcap", ground_truth=dst / "ground_truth",
                          mined=dst / "mined", mine_output=self.mine_output)


@pytest.fixture(scope="session")
def mined_drive(tmp_path_factory: pytest.TempPathFactory) -> MinedDrive:
    from fleetmine.cli import app
    from fleetmine.ingest import ingest_path
    from fleetmine.samples import GroundTruthSink, KittiRawSink, feed, generate

    root = tmp_path_factory.mktemp("mined_drive")
    drive = generate(kind="kitti", frames=FRAMES, seed=SEED, size="small")
    drive_dir, gt_dir = feed(drive, [KittiRawSink(drive, root / "kitti_raw"), GroundTruthSink(drive, root / "ground_truth")])
    ingest_path(drive_dir, root / "drive.mcap", vehicle="test-car")
    shutil.rmtree(root / "kitti_raw")
    result = CliRunner().invoke(app, ["mine", str(root / "drive.mcap"), "-o", str(root / "mined")],
                                env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    return MinedDrive(root=root, recording=root / "drive.mcap", ground_truth=Path(gt_dir), mined=root / "mined",
                      mine_output=result.output)
