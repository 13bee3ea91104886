"""Detection AP: COCO-style with pycocotools (a maintained implementation) and a KITTI-style
2-D evaluator (easy / moderate / hard, R40 and R11) following the official devkit's rules.

Metric code sees canonical payloads only (CONVENTIONS.md 3): per image a ``DetectionSample``
(ground truth: boxes, classes, occlusion, truncation, dontcare) and a ``Detections``.
Boxes are (x1, y1, x2, y2) px with x2/y2 exclusive; heights are y2 - y1.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleetmine.adaptation.data import DetectionSample
from fleetmine.adaptation.engine import Detections
from fleetmine.core.errors import AdaptationError
from fleetmine.core.geometry import box_ioa_matrix, box_iou_matrix

__all__ = ["DIFFICULTIES", "KittiDifficulty", "coco_ap", "iou_for", "kitti_ap"]

DEFAULT_IOU: Mapping[str, float] = {"car": 0.7, "default": 0.5}


def iou_for(cls: str, table: Mapping[str, float] = DEFAULT_IOU) -> float:
    return float(table.get(cls, table.get("default", 0.5)))


def _check(gt: Sequence[DetectionSample], dets: Sequence[Detections]) -> None:
    if len(gt) != len(dets):
        raise AdaptationError(f"evaluation needs one detection list per image: {len(gt)} images, {len(dets)} lists.")


def _xywh(b: npt.NDArray[np.float32]) -> list[float]:
    return [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])]


def coco_ap(gt: Sequence[DetectionSample], dets: Sequence[Detections], classes: Sequence[str], *,
            iou: Mapping[str, float] = DEFAULT_IOU) -> dict[str, float]:
    """AP per class at the class's IoU threshold (pycocotools COCOeval, 101-point interpolation,
    one area range, up to 100 detections per image); ``dontcare`` boxes are COCO crowd regions
    (detections inside are neither TP nor FP). NaN for a class without ground truth."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    _check(gt, dets)
    cat = {c: i + 1 for i, c in enumerate(classes)}
    images, anns, results = [], [], []
    for img_id, (sample, det) in enumerate(zip(gt, dets), start=1):
        h, w = sample.size
        images.append({"id": img_id, "height": h, "width": w})
        for box, cls in zip(sample.boxes, sample.classes):
            if cls in cat:
                anns.append({"image_id": img_id, "category_id": cat[cls], "bbox": _xywh(box),
                             "area": float((box[2] - box[0]) * (box[3] - box[1])), "iscrowd": 0})
        for box in sample.dontcare:
            for c in cat.values():
                anns.append({"image_id": img_id, "category_id": c, "bbox": _xywh(box),
                             "area": float((box[2] - box[0]) * (box[3] - box[1])), "iscrowd": 1})
        for box, score, cls in zip(det.boxes, det.scores, det.classes):
            if cls in cat:
                results.append({"image_id": img_id, "category_id": cat[cls], "bbox": _xywh(box), "score": float(score)})
    for i, a in enumerate(anns, start=1):
        a["id"] = i
    out: dict[str, float] = {}
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = {"images": images, "annotations": anns,
                        "categories": [{"id": i, "name": c} for c, i in cat.items()]}
        coco.createIndex()
        coco_dt = coco.loadRes(results) if results else None
        for cls, cid in cat.items():
            if not any(a["category_id"] == cid and not a["iscrowd"] for a in anns):
                out[cls] = float("nan")
                continue
            if coco_dt is None:
                out[cls] = 0.0
                continue
            ev = COCOeval(coco, coco_dt, "bbox")
            ev.params.catIds = [cid]
            ev.params.iouThrs = np.array([iou_for(cls, iou)])
            ev.params.areaRng, ev.params.areaRngLbl, ev.params.maxDets = [[0, 1e10]], ["all"], [100]
            ev.evaluate()
            ev.accumulate()
            prec = ev.eval["precision"][0, :, 0, 0, 0]
            out[cls] = float(np.mean(np.where(prec > -1, prec, 0.0)))
    return out


@dataclass(frozen=True, kw_only=True)
class KittiDifficulty:
    """KITTI difficulty: min box height (px at 375 px image height), max occlusion, max truncation."""

    name: str
    min_height: float
    max_occlusion: int
    max_truncation: float


DIFFICULTIES = (KittiDifficulty(name="easy", min_height=40, max_occlusion=0, max_truncation=0.15),
                KittiDifficulty(name="moderate", min_height=25, max_occlusion=1, max_truncation=0.30),
                KittiDifficulty(name="hard", min_height=25, max_occlusion=2, max_truncation=0.50))


@dataclass(frozen=True, kw_only=True, eq=False)
class _Image:
    gt: npt.NDArray[np.float64]          # boxes of the class
    gt_ignored: npt.NDArray[np.bool_]    # outside the difficulty
    det: npt.NDArray[np.float64]
    det_ignored: npt.NDArray[np.bool_]   # shorter than the min height
    scores: npt.NDArray[np.float64]
    dontcare: npt.NDArray[np.float64]


def _prepare(sample: DetectionSample, det: Detections, cls: str, diff: KittiDifficulty, scale: float) -> _Image:
    sel = np.array([c == cls for c in sample.classes], bool)
    gt = np.asarray(sample.boxes, np.float64).reshape(-1, 4)[sel]
    occ = np.asarray(sample.occlusion if len(sample.occlusion) == len(sample.boxes) else np.zeros(len(sample.boxes)))[sel]
    trunc = np.asarray(sample.truncation if len(sample.truncation) == len(sample.boxes) else np.zeros(len(sample.boxes)))[sel]
    height = gt[:, 3] - gt[:, 1]
    ignored = (height < diff.min_height * scale) | (occ > diff.max_occlusion) | (trunc > diff.max_truncation)
    dsel = np.array([c == cls for c in det.classes], bool)
    boxes = np.asarray(det.boxes, np.float64).reshape(-1, 4)[dsel]
    return _Image(gt=gt, gt_ignored=ignored, det=boxes, det_ignored=(boxes[:, 3] - boxes[:, 1]) < diff.min_height * scale,
                  scores=np.asarray(det.scores, np.float64)[dsel], dontcare=np.asarray(sample.dontcare, np.float64).reshape(-1, 4))


def _statistics(im: _Image, thr: float, min_overlap: float, *, compute_fp: bool) -> tuple[int, int, int, list[float]]:
    """(tp, fp, fn, scores of the TPs) of one image at score threshold ``thr`` (devkit semantics)."""
    overlaps = box_iou_matrix(im.det, im.gt) if len(im.det) and len(im.gt) else np.zeros((len(im.det), len(im.gt)))
    below = im.scores < thr
    assigned = np.zeros(len(im.det), bool)
    tp = fn = 0
    tp_scores: list[float] = []
    for i in range(len(im.gt)):
        best, best_score, best_overlap, on_ignored = -1, -np.inf, 0.0, False
        for j in range(len(im.det)):
            if assigned[j] or below[j] or overlaps[j, i] <= min_overlap:
                continue
            if not compute_fp:
                if im.scores[j] > best_score:
                    best, best_score = j, im.scores[j]
            elif not im.det_ignored[j] and (overlaps[j, i] > best_overlap or on_ignored):
                best, best_overlap, on_ignored = j, overlaps[j, i], False
            elif best < 0 and im.det_ignored[j]:
                best, on_ignored = j, True
        if best < 0:
            fn += int(not im.gt_ignored[i])
        elif im.gt_ignored[i] or im.det_ignored[best]:
            assigned[best] = True
        else:
            tp += 1
            tp_scores.append(float(im.scores[best]))
            assigned[best] = True
    fp = 0
    if compute_fp:
        free = ~(assigned | im.det_ignored | below)
        if len(im.dontcare) and free.any():
            inside = (box_ioa_matrix(im.det, im.dontcare) > min_overlap).any(axis=1)
            free &= ~inside
        fp = int(free.sum())
    return tp, fp, fn, tp_scores


def _interpolated_ap(recall: npt.NDArray[np.float64], precision: npt.NDArray[np.float64], points: int) -> float:
    """Mean over the recall points of the best precision at a recall >= the point: R40 samples
    1/40 .. 1 (recall 0 excluded), R11 samples 0, 0.1 .. 1."""
    grid = np.linspace(1.0 / 40.0, 1.0, 40) if points == 40 else np.linspace(0.0, 1.0, 11)
    best = [precision[recall >= r - 1e-9].max() if (recall >= r - 1e-9).any() else 0.0 for r in grid]
    return float(np.mean(best))


def kitti_ap(gt: Sequence[DetectionSample], dets: Sequence[Detections], cls: str, *, iou: float | None = None,
             difficulties: Sequence[KittiDifficulty] = DIFFICULTIES, recall_points: int = 40) -> dict[str, float]:
    """KITTI 2-D AP (0..1) of ``cls`` per difficulty, R40 (the official metric since 2019) or R11.

    Matching, difficulty, ignored boxes (GT outside the difficulty, detections shorter than the
    min height) and DontCare (an unmatched detection whose intersection / own area with a dontcare
    box exceeds the IoU threshold is no FP) follow the devkit. Precision is evaluated at every
    TP score and interpolated at the recall points by definition; the devkit samples 41 score
    thresholds instead, which agrees when a class has >= 40 boxes and misreads smaller sets.
    Min heights scale with the image height (heights are defined at 375 px)."""
    _check(gt, dets)
    if recall_points not in (40, 11):
        raise AdaptationError(f"KITTI AP uses 40 or 11 recall points, not {recall_points}.")
    min_overlap = iou_for(cls) if iou is None else iou
    scale = gt[0].size[0] / 375.0 if gt else 1.0
    out: dict[str, float] = {}
    for diff in difficulties:
        images = [_prepare(s, d, cls, diff, scale) for s, d in zip(gt, dets)]
        num_gt = int(sum((~im.gt_ignored).sum() for im in images))
        if num_gt == 0:
            out[diff.name] = float("nan")
            continue
        scores = sorted({s for im in images for s in _statistics(im, -np.inf, min_overlap, compute_fp=False)[3]},
                        reverse=True)
        recall, precision = [], []
        for thr in scores:
            tp = fp = 0
            for im in images:
                t, f, _, _ = _statistics(im, thr, min_overlap, compute_fp=True)
                tp, fp = tp + t, fp + f
            recall.append(tp / num_gt)
            precision.append(tp / (tp + fp) if tp + fp else 0.0)
        out[diff.name] = _interpolated_ap(np.array(recall), np.array(precision), recall_points)
    return out
