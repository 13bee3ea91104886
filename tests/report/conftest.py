"""A small mined synthetic drive laid out as ``fleetmine demo`` lays it out, mined through the CLI.

    <root>/drive.mcap            unified recording (KITTI Raw ingest)
    <root>/ground_truth/         synthetic ground truth (label_02.txt, objects.parquet, ...)
    <root>/mined/                drive.tracks.mcap, drive.mining.json, collection/, drive.report.html
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image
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


# -- stage summaries and a fleet ledger, written as the discovery / adaptation / fleet stages would --
def _png(path: Path, seed: int, size: tuple[int, int] = (320, 64)) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    Image.fromarray(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)).save(path)
    return path.name


def _discovery(folder: Path) -> dict:
    data = {
        "fleetmine": "discovery", "version": 1, "collection": "../mined/collection", "embedder": "triplet-small",
        "method": "hdbscan", "min_cluster_size": 14, "min_samples": 14, "tracks": 120, "clusters": 3, "noise": 20,
        "outlier_share": 20 / 120, "cluster_sizes": {"0": 50, "1": 30, "2": 20},
        "cluster_labels": {"0": {"label": "car", "share": 0.9}, "1": {"label": "pedestrian", "share": 0.7}},
        "evaluation": [{"method": "triplet-hdbscan", "outlier_fraction": f, "ami": 0.4 + f, "homogeneity": 0.6 + f,
                        "completeness": 0.5, "subset": "all"} for f in (0.0, 0.1, 0.2)],
        "galleries": {"0": "galleries/cluster_000.png", "1": "galleries/cluster_001.png",
                      "2": "galleries/cluster_002.png"},
        "embedding_map": "embedding_map.png", "seconds": {"crops": 1.2, "embed": 3.4, "cluster": 0.5},
        "a_key_from_the_future": {"ignored": True},
    }
    for k in ("0", "1"):  # cluster 2's gallery is missing on purpose
        _png(folder / data["galleries"][k], int(k))
    _png(folder / "embedding_map.png", 7, (200, 200))
    (folder / "discovery.json").write_text(json.dumps(data))
    return data


def _adaptation(folder: Path) -> dict:
    curve = lambda base: [{"step": s, "ap": {"car": base + s / 1000, "pedestrian": base / 2 + s / 2000},  # noqa: E731
                           "map": 0.75 * base + s / 1333} for s in (0, 100, 200)]
    data = {"fleetmine": "adaptation", "version": 1, "classes": ["car", "pedestrian"],
            "iou": {"car": 0.7, "default": 0.5},
            "setups": {"source_only": {"description": "no adaptation", "curve": curve(0.3)},
                       "tracks_subselection": {"description": "mined tracks, anchor subselection", "curve": curve(0.4)}},
            "plot": "ap_curves.png", "seconds": 42.0}
    (folder / "adaptation.json").write_text(json.dumps(data))
    return data


def _ledger(tmp_path: Path) -> str:
    from fleetmine.fleet.ledger import open_ledger
    from fleetmine.fleet.model import Announcement

    url = f"sqlite:///{tmp_path / 'ledger.db'}"
    ledger = open_ledger(url)
    try:
        for k in range(5):
            ledger.add_job(Announcement(log_id=f"{k:064x}", uri=f"logs/{k}.mcap", sha256=f"{k:064x}", vehicle="car7"))
        for k, worker in enumerate(["w1", "w1", "w2", "w2"]):
            claim = ledger.claim(f"{k:064x}", worker, 30.0)
            assert claim is not None
            if k < 3:
                assert ledger.commit(claim, f"results/{k}")
            else:
                assert ledger.fail(claim, "IngestError: '/x/3.mcap' is truncated at byte 17")
        ledger.heartbeat("w1", "host-a", None, 2)
    finally:
        ledger.close()
    return url



@pytest.fixture(scope="session")
def stage_writers() -> SimpleNamespace:
    """``discovery(folder)``, ``adaptation(folder)``, ``ledger(folder)``: write those outputs into a folder."""
    return SimpleNamespace(discovery=_discovery, adaptation=_adaptation, ledger=_ledger)
