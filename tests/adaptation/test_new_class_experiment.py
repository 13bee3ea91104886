"""The new-category experiment at a micro size, the detection picture, and the real-KITTI
benchmark's layout of odometry / object stereo as KITTI Raw drives."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from fleetmine.adaptation.engine import Detections
from fleetmine.samples import WORLD


def test_name_clusters_takes_majority_targets_above_the_share() -> None:
    from fleetmine.adaptation.newclass_experiment import name_clusters

    labels = {-1: ("traffic_cone", 0.9), 0: ("traffic_cone", 0.8), 1: ("car", 0.9), 2: ("potted_tree", 0.5),
              3: ("potted_tree", 0.7)}
    assert name_clusters(labels, ["traffic_cone", "potted_tree"], 0.6) == {0: "traffic_cone", 3: "potted_tree"}


def test_draw_detections_boxes_in_class_colours() -> None:
    from fleetmine.adaptation.data import DetectionSample
    from fleetmine.adaptation.drawing import draw_detections

    image = np.zeros((40, 60, 3), np.uint8)
    truth = DetectionSample(key="t", image=image, boxes=np.array([[30, 5, 50, 25]], np.float32), classes=("car",))
    dets = Detections(boxes=np.array([[5, 5, 20, 30], [2, 2, 8, 8]], np.float32),
                      scores=np.array([0.9, 0.1], np.float32), classes=("car", "car"))
    out = draw_detections(image, dets, classes=["car"], truth=truth, threshold=0.5)
    assert out.shape == image.shape and not image.any()  # a copy
    assert tuple(out[20, 5]) == (255, 80, 40)            # the detection's left edge, the first palette colour
    assert tuple(out[15, 30]) == (255, 255, 255)         # the ground-truth box in white
    assert not out[2, 2:8].any()                          # the 0.1 detection (top edge at row 2) is not drawn
    assert draw_detections(image, dets, classes=["car"], scale=2).shape == (80, 120, 3)


@pytest.mark.slow
def test_micro_new_class_experiment(tmp_path: Path) -> None:
    from dataclasses import replace

    from fleetmine.adaptation.model import build_detector, save_detector
    from fleetmine.adaptation.newclass_experiment import quick_new_class_config, run_new_class_experiment

    source = save_detector(build_detector(seed=0), tmp_path / "source.pt")
    config = replace(quick_new_class_config(), frames=8, train_seeds=(51,), steps=2, eval_every=1, threads=1)
    result = run_new_class_experiment(config, source, tmp_path / "work", tmp_path / "out", world=WORLD)
    data = json.loads(result.summary.read_text())
    assert result.names and set(data["named_clusters"]) == {str(k) for k in result.names}
    curve = data["setups"]["new_clusters"]["curve"]
    assert [p["step"] for p in curve] == [0, 1, 2] and set(curve[0]["ap"]) == set(result.names.values())
    assert data["setups"]["new_clusters"]["positives"] and result.figure.stat().st_size > 500
    assert result.detector is not None and (tmp_path / "out" / "ap_curves.png").is_file()


def test_real_stereo_laid_out_as_kitti_raw_ingests(real_data: Path, tmp_path: Path) -> None:
    from fleetmine.core.mcapio import RecordingReader
    from fleetmine.ingest import ingest_path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    try:
        import adaptation_real
    finally:
        sys.path.pop(0)
    odometry, demo = adaptation_real._drives(real_data, tmp_path)
    rec = tmp_path / "odo.mcap"
    ingest_path(demo, tmp_path / "demo.mcap")
    ingest_path(odometry, rec)
    with RecordingReader(rec) as reader:
        calibs = reader.calibrations()
        left, right = sorted(c for c in calibs if c.startswith("cam"))[:2]
        rig = reader.stereo_rig(left, right)
        frames = list(reader.stereo_frames(left, right))
    assert len(frames) == 20 and frames[0].left.to_array().shape[:2] == (376, 1241)
    assert rig.left.fx == pytest.approx(718.856) and rig.baseline == pytest.approx((45.38225 + 337.2877) / 718.856)
    times = [f.left.log_time_ns for f in frames]
    assert (times[1] - times[0]) == pytest.approx(0.1036117e9, abs=2000)  # times.txt spacing kept
