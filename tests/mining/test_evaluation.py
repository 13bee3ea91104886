"""Evaluation: metric values on hand-made sequences and the KITTI label_02 loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.mining.evaluation import (
    FrameBoxes,
    GroundTruthTrack,
    Sequence,
    clear_hota_identity,
    proposal_recall,
    track_recall,
)
from fleetmine.mining.evaluation_io import load_label_02

A = (0.0, 0.0, 10.0, 10.0)
B = (50.0, 0.0, 60.0, 10.0)


def frame(ids, boxes, distance=None) -> FrameBoxes:
    n = len(ids)
    return FrameBoxes(ids=np.array(ids, np.int64), boxes=np.array(boxes, np.float64).reshape(-1, 4),
                      distance=np.array(distance if distance is not None else [10.0] * n), visible=np.ones(n, bool))


def sequence(pred_ids: list[list[int]], n: int = 6) -> Sequence:
    gt = [frame([1, 2], [A, B], [10.0, 40.0]) for _ in range(n)]
    pred = [FrameBoxes(ids=np.array(ids, np.int64), boxes=np.array([A, B][: len(ids)], np.float64).reshape(-1, 4))
            for ids in pred_ids]
    tracks = {1: GroundTruthTrack(track_id=1, cls="car", known=True),
              2: GroundTruthTrack(track_id=2, cls="traffic_cone", known=False)}
    return Sequence(gt=gt, pred=pred, gt_tracks=tracks)


def test_perfect_tracking() -> None:
    m = clear_hota_identity(sequence([[7, 8]] * 6))
    assert m["HOTA"] == pytest.approx(1.0) and m["MOTA"] == 1.0 and m["IDF1"] == 1.0 and m["OWTA"] == pytest.approx(1.0)


def test_id_switch_and_misses() -> None:
    # GT 1 is tracked as 7 then 9 (one switch); GT 2 is never found
    m = clear_hota_identity(sequence([[7]] * 3 + [[9]] * 3))
    assert m["MOTA"] == pytest.approx(1 - (6 + 1) / 12)
    assert m["IDF1"] == pytest.approx(2 * 3 / (12 + 6))
    assert m["DetRe"] == pytest.approx(6 / 12)
    assert m["DetPr"] == pytest.approx(1.0)


def test_track_recall_groups() -> None:
    recall = track_recall(sequence([[7]] * 3 + [[9]] * 3))
    # GT 1: 7 covers 3 of 6 frames (50 %): recalled; GT 2 (far, unknown) is not
    assert recall["known"] == (1, 1) and recall["known_near"] == (1, 1)
    assert recall["unknown"] == (0, 1) and recall["unknown_far"] == (0, 1) and recall["all"] == (1, 2)
    recall = track_recall(sequence([[7]] * 2 + [[9]] * 4), coverage=0.7)
    assert recall["known"] == (0, 1)
    assert "known" not in track_recall(sequence([[7]] * 4, n=4))  # < 5 frames: not eligible


def test_proposal_recall_budget() -> None:
    seq = sequence([[]] * 2, n=2)
    proposals = {0: np.array([B, A]), 1: np.array([(100.0, 0, 110, 10), A])}
    recall = proposal_recall(seq, proposals, budgets=(1, 2))
    assert recall["known"] == {1: 0.0, 2: 1.0}
    assert recall["unknown"] == {1: 0.5, 2: 0.5}


LABELS = """\
0 1 Car 0 0 -1.5 10 10 50 40 1.5 1.6 3.9 1.0 1.6 12.0 0.0
0 -1 DontCare -1 -1 -10 100 100 120 120 -1 -1 -1 -1000 -1000 -1000 -10
1 1 Car 0 1 -1.5 12 10 52 40 1.5 1.6 3.9 1.0 1.6 11.0 0.0

1 2 Misc 0 3 -1.5 200 10 210 40 1.5 1.6 3.9 5.0 1.6 40.0 0.0
"""


def test_label_02_loader(tmp_path: Path) -> None:
    path = tmp_path / "0000.txt"
    path.write_text(LABELS)
    seq = load_label_02(path)
    assert seq.num_frames == 2
    assert seq.gt[1].ids.tolist() == [1, 2]
    assert seq.gt[1].visible.tolist() == [True, False]  # occluded 3 = unknown visibility
    assert seq.gt_tracks[1].known and not seq.gt_tracks[2].known
    assert seq.ignore[0].tolist() == [[100.0, 100.0, 120.0, 120.0]]
    assert seq.gt[0].distance[0] == pytest.approx(np.linalg.norm([1.0, 1.6, 12.0]))


def test_label_02_errors(tmp_path: Path) -> None:
    path = tmp_path / "bad.txt"
    path.write_text("0 1 Car 0 0\n")
    with pytest.raises(MiningError, match="line 1"):
        load_label_02(path)
