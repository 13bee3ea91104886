"""The ground-truth section: HOTA / OWTA / recall tables and recall by distance, via fleetmine.mining.

Recall by distance applies the mining stage's track-recall definition (``track_recall``: a GT
track counts in a band when it is visible in >= 5 frames there; recalled when one predicted
track covers >= 50 % of those frames with IoU >= 0.5) to each distance band in turn.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from fleetmine.core.errors import FleetmineError
from fleetmine.report import plots
from fleetmine.report.model import Section, Table

__all__ = ["BANDS_M", "evaluation_section", "ground_truth_mismatch"]

BANDS_M = ((0.0, 10.0), (10.0, 20.0), (20.0, 30.0), (30.0, 45.0), (45.0, float("inf")))
_METRICS = ("HOTA", "DetA", "AssA", "DetRe", "DetPr", "OWTA", "MOTA", "IDF1", "IDSW")


def _band(seq, low: float, high: float):
    from fleetmine.mining.evaluation import FrameBoxes

    frames = []
    for gt in seq.gt:
        dist = gt.distance if gt.distance is not None else np.full(len(gt.ids), np.nan)
        vis = (gt.visible if gt.visible is not None else np.ones(len(gt.ids), bool)) & (dist >= low) & (dist < high)
        frames.append(FrameBoxes(ids=gt.ids, boxes=gt.boxes, distance=dist, visible=vis))
    return dataclasses.replace(seq, gt=frames)


def _recall_by_distance(seq) -> tuple[dict[str, list[float]], list[list[str]]]:
    from fleetmine.mining.evaluation import track_recall

    curves: dict[str, list[float]] = {"all": [], "known": [], "unknown": []}
    rows = []
    for low, high in BANDS_M:
        recall = track_recall(_band(seq, low, high))
        row = [f"{low:.0f}-{high:.0f} m" if np.isfinite(high) else f">= {low:.0f} m"]
        for group in curves:
            hit, total = recall.get(group, (0, 0))
            curves[group].append(hit / total if total else float("nan"))
            row.append(f"{hit}/{total}" if total else "-")
        rows.append(row)
    return curves, rows


def _gt_frames(gt: Path) -> tuple[int, str]:
    """Frames the ground truth covers: the lines of a synthetic GT folder's timestamps.txt, else at
    least the last frame index + 1 of its label_02 rows (a lower bound: trailing empty frames have no row)."""
    stamps = gt / "timestamps.txt"
    if gt.is_dir() and stamps.is_file():
        return sum(1 for line in stamps.read_text().splitlines() if line.strip()), "exact"
    label = gt / "label_02.txt" if gt.is_dir() else gt
    last = -1
    with open(label) as fh:
        for line in fh:
            head = line.split(maxsplit=1)
            if head and head[0].lstrip("-").isdigit():
                last = max(last, int(head[0]))
    return last + 1, "at least"


def ground_truth_mismatch(gt: Path, frames: int | None) -> str | None:
    """Why ``gt`` cannot be the ground truth of a recording of ``frames`` frames, or None."""
    if frames is None:
        return None
    try:
        n, kind = _gt_frames(gt)
    except OSError as err:
        return f"the ground truth {str(gt)!r} cannot be read: {err}"
    if (kind == "exact" and n != frames) or (kind == "at least" and n > frames):
        return (f"the ground truth {str(gt)!r} covers {n} frames, the recording {frames}: it belongs to another "
                "drive, so nothing was evaluated")
    return None


def evaluation_section(pred: Path, gt: Path, *, recording: str | None = None, section_id: str = "evaluation") -> Section:
    """Every tracking figure of ``pred`` (sidecar or collection) against ``gt``."""
    from fleetmine.mining.evaluation import evaluate_sequence
    from fleetmine.mining.evaluation_io import load_sequence

    try:
        seq = load_sequence(pred, gt, recording=recording)
        report = evaluate_sequence(seq)
    except (FleetmineError, OSError, ValueError) as err:
        return Section(id=section_id, title="Evaluation against ground truth", facts=(("ground truth", str(gt)),),
                       notes=(f"evaluation failed: {err}",))
    metrics = Table(caption="tracking metrics (class-agnostic, box IoU; fractions)", header=("metric", "value"),
                    rows=tuple((k, f"{report.metrics[k]:.0f}" if k == "IDSW" else f"{report.metrics[k]:.3f}")
                               for k in _METRICS if k in report.metrics))
    recall = Table(caption="track recall (IoU >= 0.5 in >= 50 % of >= 5 visible frames)",
                   header=("group", "recalled", "eligible", "recall"),
                   rows=tuple((g, str(h), str(n), f"{report.recall_of(g):.3f}") for g, (h, n) in report.recall.items()))
    curves, band_rows = _recall_by_distance(seq)
    labels = [r[0] for r in band_rows]
    figure = plots.lines({g: (range(len(labels)), v) for g, v in curves.items()}, caption="track recall by distance",
                         xlabel="distance to the camera", ylabel="recall", ylim=(0.0, 1.05), xticks=labels)
    bands = Table(caption="track recall by distance band (recalled / eligible)", header=("distance", *curves),
                  rows=tuple(tuple(r) for r in band_rows))
    return Section(id=section_id, title="Evaluation against ground truth",
                   facts=(("ground truth", str(gt)), ("predictions", str(pred)),
                          ("frames / GT tracks / predicted tracks", f"{report.frames} / {report.gt_tracks} / "
                                                                    f"{report.pred_tracks}")),
                   tables=(metrics, recall, bands), figures=(figure,))
