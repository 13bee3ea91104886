"""Tracking evaluation on one canonical per-sequence structure (TrackEval style).

Loaders (``fleetmine.mining.evaluation_io``) turn ground truth and predictions into a
``Sequence``; the metric code here never parses files. Similarity is 2D box IoU.

Figures:

* HOTA, DetA, AssA, DetRe, OWTA (``trackeval.metrics.HOTA``), MOTA (``CLEAR``), IDF1
  (``Identity``), all class-agnostic, driven with our own IoU matrices, over the *visible* GT
  boxes (synthetic: visible fraction >= 0.1 and box area >= 100 px²; KITTI: occlusion < 3 and
  box area >= 100 px²); invisible GT boxes and DontCare rows are ignore regions.
* **Track recall** (``track_recall``). For a group of GT frames (e.g. "known, < 30 m"), a GT track
  is *eligible* when it has at least ``min_frames`` (5) frames in the group in which it is visible;
  it is *recalled* when one predicted track has box IoU >= 0.5 with it in at least ``coverage``
  (50 %) of those eligible frames. Recall = recalled / eligible. Groups split by class
  (known = a class the classifier knows, unknown = the rest) and by the GT object's distance in
  that frame (< 30 m and >= 30 m; distance = Euclidean norm of the 3D location, camera frame).
* **Proposal recall** (``proposal_recall``): fraction of visible GT boxes that some proposal among
  the top-k by score covers with IoU >= 0.5, for several budgets k.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fleetmine.core.geometry import box_ioa_matrix
from fleetmine.mining.backend.association import box_iou_matrix

__all__ = ["FrameBoxes", "GroundTruthTrack", "Sequence", "TrackingReport", "clear_hota_identity",
           "evaluate_sequence", "proposal_recall", "track_recall"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
DISTANCE_SPLIT_M = 30.0


@dataclass(frozen=True, kw_only=True, eq=False)
class FrameBoxes:
    """One frame: ids (n,), boxes (n, 4) x1 y1 x2 y2 px, and per-box distance (m, NaN if unknown)."""

    ids: IntArray
    boxes: FloatArray
    distance: FloatArray | None = None
    visible: npt.NDArray[np.bool_] | None = None

    @classmethod
    def empty(cls) -> FrameBoxes:
        return cls(ids=np.zeros(0, np.int64), boxes=np.zeros((0, 4)), distance=np.zeros(0), visible=np.zeros(0, bool))


@dataclass(frozen=True, kw_only=True)
class GroundTruthTrack:
    track_id: int
    cls: str
    known: bool


@dataclass(frozen=True, kw_only=True, eq=False)
class Sequence:
    """GT and predictions of one sequence, frame-aligned (index = frame number).

    ``ignore`` holds per-frame "don't care" boxes: predictions inside them (intersection over the
    prediction's area > 0.5) that match no GT box are removed before scoring.
    """

    gt: list[FrameBoxes]
    pred: list[FrameBoxes]
    gt_tracks: Mapping[int, GroundTruthTrack]
    ignore: list[FloatArray] = field(default_factory=list)
    pred_known: Mapping[int, bool] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.gt)


def _visible_gt(seq: Sequence) -> tuple[list[FrameBoxes], list[FloatArray]]:
    """GT restricted to visible boxes; the invisible ones join the ignore regions."""
    gt_out, regions = [], []
    for t, gt in enumerate(seq.gt):
        ignore = seq.ignore[t] if t < len(seq.ignore) else np.zeros((0, 4))
        if gt.visible is None:
            gt_out.append(gt)
            regions.append(ignore)
            continue
        vis = np.asarray(gt.visible, bool)
        gt_out.append(FrameBoxes(ids=gt.ids[vis], boxes=gt.boxes[vis],
                                 distance=None if gt.distance is None else gt.distance[vis], visible=vis[vis]))
        regions.append(np.concatenate([ignore.reshape(-1, 4), gt.boxes[~vis]]))
    return gt_out, regions


def _drop_ignored(seq: Sequence, gt_frames: list[FrameBoxes], ignore: list[FloatArray]) -> list[FrameBoxes]:
    out = []
    for t, pred in enumerate(seq.pred):
        regions = ignore[t]
        if len(regions) == 0 or len(pred.ids) == 0:
            out.append(pred)
            continue
        p = pred.boxes
        inside = box_ioa_matrix(p, regions).max(axis=1) > 0.5
        matched = box_iou_matrix(p, gt_frames[t].boxes).max(axis=1, initial=0.0) >= 0.5
        keep = ~inside | matched
        out.append(FrameBoxes(ids=pred.ids[keep], boxes=pred.boxes[keep]))
    return out


def _trackeval_data(seq: Sequence) -> dict:
    """The plain dict that trackeval's metric classes take, with contiguous 0-based ids.

    Only visible GT boxes count; predictions that fall into invisible GT boxes or "don't care"
    regions without matching a visible GT box are dropped (neither TP nor FP).
    """
    gt_frames, ignore = _visible_gt(seq)
    preds = _drop_ignored(seq, gt_frames, ignore)
    gt_map = {int(i): k for k, i in enumerate(sorted({int(i) for f in gt_frames for i in f.ids}))}
    pr_map = {int(i): k for k, i in enumerate(sorted({int(i) for f in preds for i in f.ids}))}
    data: dict = {"num_timesteps": seq.num_frames, "num_gt_ids": len(gt_map), "num_tracker_ids": len(pr_map),
                  "num_gt_dets": sum(len(f.ids) for f in gt_frames), "num_tracker_dets": sum(len(f.ids) for f in preds),
                  "gt_ids": [], "tracker_ids": [], "similarity_scores": []}
    for gt, pred in zip(gt_frames, preds, strict=True):
        data["gt_ids"].append(np.array([gt_map[int(i)] for i in gt.ids], dtype=int))
        data["tracker_ids"].append(np.array([pr_map[int(i)] for i in pred.ids], dtype=int))
        data["similarity_scores"].append(box_iou_matrix(gt.boxes, pred.boxes))
    return data


def clear_hota_identity(seq: Sequence) -> dict[str, float]:
    """HOTA, DetA, AssA, DetRe, DetPr, AssRe, LocA, OWTA, MOTA, MOTP, IDSW, IDF1 (fractions, not %)."""
    from trackeval.metrics import CLEAR, HOTA, Identity

    data = _trackeval_data(seq)
    quiet = {"PRINT_CONFIG": False}
    hota = HOTA(quiet).eval_sequence(data)
    clear = CLEAR({**quiet, "THRESHOLD": 0.5}).eval_sequence(data)
    ident = Identity({**quiet, "THRESHOLD": 0.5}).eval_sequence(data)
    out = {k: float(np.mean(hota[k])) for k in ("HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "LocA", "OWTA")}
    out.update(MOTA=float(clear["MOTA"]), MOTP=float(clear["MOTP"]), IDSW=float(clear["IDSW"]),
               IDF1=float(ident["IDF1"]))
    return out


def _gt_frames_by_track(seq: Sequence) -> dict[int, list[tuple[int, int]]]:
    """GT track id -> [(frame, row in that frame)] for its visible frames."""
    out: dict[int, list[tuple[int, int]]] = {}
    for t, gt in enumerate(seq.gt):
        for row, tid in enumerate(gt.ids):
            if gt.visible is None or bool(gt.visible[row]):
                out.setdefault(int(tid), []).append((t, row))
    return out


def _covering_ids(seq: Sequence, iou: float) -> list[list[set[int]]]:
    """Per frame, per GT row: the predicted track ids with box IoU >= iou."""
    preds = seq.pred
    out = []
    for t, gt in enumerate(seq.gt):
        pred = preds[t] if t < len(preds) else FrameBoxes.empty()
        ious = box_iou_matrix(gt.boxes, pred.boxes)
        out.append([{int(pred.ids[j]) for j in np.flatnonzero(ious[r] >= iou)} for r in range(len(gt.ids))])
    return out


def _groups(seq: Sequence, t: int, row: int, track: GroundTruthTrack, split: float) -> list[str]:
    dist = seq.gt[t].distance
    d = float(dist[row]) if dist is not None else float("nan")
    cls = "known" if track.known else "unknown"
    names = ["all", cls]
    if np.isfinite(d):
        band = "near" if d < split else "far"
        names += [band, f"{cls}_{band}"]
    return names


def track_recall(seq: Sequence, *, iou: float = 0.5, min_frames: int = 5, coverage: float = 0.5,
                 distance_split: float = DISTANCE_SPLIT_M) -> dict[str, tuple[int, int]]:
    """Group -> (recalled, eligible) GT tracks; groups: all, known, unknown, near, far,
    known_near, known_far, unknown_near, unknown_far (see the module docstring)."""
    covering = _covering_ids(seq, iou)
    result: dict[str, list[int]] = {}
    for tid, frames in _gt_frames_by_track(seq).items():
        track = seq.gt_tracks.get(tid, GroundTruthTrack(track_id=tid, cls="unknown", known=False))
        per_group: dict[str, list[set[int]]] = {}
        for t, row in frames:
            for group in _groups(seq, t, row, track, distance_split):
                per_group.setdefault(group, []).append(covering[t][row])
        for group, covers in per_group.items():
            if len(covers) < min_frames:
                continue
            counts: dict[int, int] = {}
            for ids in covers:
                for pid in ids:
                    counts[pid] = counts.get(pid, 0) + 1
            recalled = bool(counts) and max(counts.values()) >= coverage * len(covers)
            entry = result.setdefault(group, [0, 0])
            entry[0] += int(recalled)
            entry[1] += 1
    return {k: (v[0], v[1]) for k, v in sorted(result.items())}


def proposal_recall(seq: Sequence, proposals: Mapping[int, FloatArray], *, budgets: Iterable[int] = (10, 20, 50, 100, 300),
                    iou: float = 0.5, max_distance: float | None = None) -> dict[str, dict[int, float]]:
    """Class group (all / known / unknown) -> budget -> fraction of visible GT boxes covered by one of
    the top-``budget`` proposals (rows of ``proposals[t]`` sorted by descending score)."""
    budgets = sorted(budgets)
    hits: dict[str, dict[int, int]] = {g: dict.fromkeys(budgets, 0) for g in ("all", "known", "unknown")}
    totals = dict.fromkeys(hits, 0)
    for t, gt in enumerate(seq.gt):
        boxes = np.asarray(proposals.get(t, np.zeros((0, 4))), dtype=np.float64).reshape(-1, 4)
        ious = box_iou_matrix(gt.boxes, boxes)
        for row, tid in enumerate(gt.ids):
            if gt.visible is not None and not gt.visible[row]:
                continue
            if max_distance is not None and gt.distance is not None and not gt.distance[row] < max_distance:
                continue
            track = seq.gt_tracks.get(int(tid))
            groups = ("all", "known" if track is not None and track.known else "unknown")
            hit_at = np.flatnonzero(ious[row] >= iou)
            first = int(hit_at[0]) if len(hit_at) else None
            for g in groups:
                totals[g] += 1
                for b in budgets:
                    hits[g][b] += int(first is not None and first < b)
    return {g: {b: (hits[g][b] / totals[g] if totals[g] else float("nan")) for b in budgets} for g in hits}


@dataclass(frozen=True, kw_only=True)
class TrackingReport:
    """All figures of one evaluation run."""

    metrics: dict[str, float]
    recall: dict[str, tuple[int, int]]
    proposal_recall: dict[str, dict[int, float]] = field(default_factory=dict)
    frames: int = 0
    gt_tracks: int = 0
    pred_tracks: int = 0

    def recall_of(self, group: str) -> float:
        hit, total = self.recall.get(group, (0, 0))
        return hit / total if total else float("nan")

    def __str__(self) -> str:
        m = self.metrics
        lines = [f"frames {self.frames}, GT tracks {self.gt_tracks}, predicted tracks {self.pred_tracks}",
                 "HOTA {HOTA:.3f}  DetA {DetA:.3f}  AssA {AssA:.3f}  DetRe {DetRe:.3f}  OWTA {OWTA:.3f}  "
                 "MOTA {MOTA:.3f}  IDF1 {IDF1:.3f}".format(**m)]
        for group, (hit, total) in self.recall.items():
            lines.append(f"track recall {group:<13} {hit:>4}/{total:<4} = {self.recall_of(group):.3f}")
        for group, by_budget in self.proposal_recall.items():
            lines.append(f"proposal recall {group:<7} " + "  ".join(f"@{b}: {v:.3f}" for b, v in by_budget.items()))
        return "\n".join(lines)


def evaluate_sequence(seq: Sequence, *, proposals: Mapping[int, FloatArray] | None = None) -> TrackingReport:
    """Every figure for one sequence."""
    return TrackingReport(
        metrics=clear_hota_identity(seq), recall=track_recall(seq),
        proposal_recall={} if proposals is None else proposal_recall(seq, proposals),
        frames=seq.num_frames, gt_tracks=len({int(i) for f in seq.gt for i in f.ids}),
        pred_tracks=len({int(i) for f in seq.pred for i in f.ids}))
