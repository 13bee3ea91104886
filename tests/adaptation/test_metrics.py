"""KITTI-style AP against a hand-computed case, and pycocotools AP on exact cases."""

from __future__ import annotations

import math

import numpy as np

from fleetmine.adaptation.data import DetectionSample
from fleetmine.adaptation.engine import Detections
from fleetmine.adaptation.metrics import coco_ap, kitti_ap


def _gt(boxes, classes, occlusion, truncation, dontcare=()) -> DetectionSample:
    return DetectionSample(key="t", image=np.zeros((375, 1242, 3), np.uint8), boxes=np.array(boxes, np.float32),
                           classes=tuple(classes), occlusion=np.array(occlusion), truncation=np.array(truncation, np.float32),
                           dontcare=np.array(dontcare, np.float32).reshape(-1, 4))


def _det(boxes, scores, classes) -> Detections:
    return Detections(boxes=np.array(boxes, np.float32).reshape(-1, 4), scores=np.array(scores, np.float32),
                      classes=tuple(classes))


# g1: 50 px tall, fully visible (easy); g2: 30 px tall, occlusion 1 (moderate/hard only)
GT = _gt([(0, 0, 100, 50), (200, 0, 300, 30)], ["car", "car"], [0, 1], [0.0, 0.0], dontcare=[(590, 0, 650, 50)])
DETS = _det([(0, 0, 100, 50),      # d1 = g1, 0.9: TP
             (400, 0, 500, 50),    # d2, 0.8: FP
             (200, 0, 300, 30),    # d3 = g2, 0.7: TP in moderate/hard, matched-but-ignored in easy
             (600, 0, 640, 40),    # d4, 0.95: inside the DontCare box: not an FP
             (700, 0, 740, 20),    # d5, 0.99: 20 px tall < 25: ignored
             (0, 0, 100, 50)],     # d6, 0.5: a pedestrian: another class
            [0.9, 0.8, 0.7, 0.95, 0.99, 0.5], ["car"] * 5 + ["pedestrian"])


def test_kitti_r40_hand_computed() -> None:
    ap = kitti_ap([GT], [DETS], "car")
    # easy: 1 GT; at threshold 0.9 recall 1, precision 1 (d2 0.8 and d3 below) -> every recall point 1
    assert ap["easy"] == 1.0
    # moderate: 2 GT; threshold 0.9 -> recall 1/2, precision 1; 0.7 -> recall 1, precision 2/3 (d2 FP)
    # R40: 20 points at p 1, 20 at p 2/3
    assert math.isclose(ap["moderate"], (20 * 1 + 20 * 2 / 3) / 40)
    assert math.isclose(ap["hard"], (20 * 1 + 20 * 2 / 3) / 40)


def test_kitti_r11_hand_computed() -> None:
    ap = kitti_ap([GT], [DETS], "car", recall_points=11)
    assert math.isclose(ap["moderate"], (6 * 1 + 5 * 2 / 3) / 11)


def test_kitti_iou_threshold_decides_a_match() -> None:
    shifted = _det([(20, 0, 120, 50)], [0.9], ["car"])  # IoU 80/120 = 0.667 with g1
    gt = _gt([(0, 0, 100, 50)], ["car"], [0], [0.0])
    assert kitti_ap([gt], [shifted], "car")["easy"] == 0.0           # car: 0.7
    assert kitti_ap([gt], [shifted], "car", iou=0.5)["easy"] == 1.0


def test_kitti_without_ground_truth_is_nan_and_truncation_counts() -> None:
    gt = _gt([(0, 0, 100, 50)], ["car"], [0], [0.4])  # truncation 0.4: hard only
    ap = kitti_ap([gt], [_det([(0, 0, 100, 50)], [0.9], ["car"])], "car")
    assert math.isnan(ap["easy"]) and math.isnan(ap["moderate"]) and ap["hard"] == 1.0


def test_coco_ap_exact_cases() -> None:
    gt = _gt([(0, 0, 100, 50), (200, 0, 300, 30)], ["car", "pedestrian"], [0, 0], [0, 0], dontcare=[(590, 0, 650, 50)])
    dets = _det([(0, 0, 100, 50), (600, 0, 640, 40), (200, 0, 300, 30), (400, 0, 420, 30)], [0.9, 0.95, 0.8, 0.85],
                ["car", "car", "pedestrian", "pedestrian"])
    ap = coco_ap([gt], [dets], ["car", "pedestrian", "cyclist"])
    assert math.isclose(ap["car"], 1.0)  # the 0.95 detection lies in the crowd (dontcare) region
    # pedestrian: the FP scores above the TP: precision 1/2 at recall 1 -> 101-point AP 0.5
    assert math.isclose(ap["pedestrian"], 0.5)
    assert math.isnan(ap["cyclist"])
