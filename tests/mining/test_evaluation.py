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


# -- hand-computed figures with fractional IoUs and ignore regions ------------------------------
# HOTA averages over alpha = 0.05, 0.10, ..., 0.95 (19 thresholds); a match with IoU s counts as a
# true positive for every alpha <= s. With IoU 0.62 in every frame, 12 of the 19 thresholds
# (0.05 ... 0.60) see the matches and 7 see none.
ALPHAS_BELOW_062 = 12 / 19
SHORT = (0.0, 0.0, 10.0, 6.2)  # IoU with A = 62 / 100


def one_track(pred_ids: list[int], pred_box=SHORT, n: int = 10, **kw) -> Sequence:
    gt = [frame([1], [A]) for _ in range(n)]
    pred = [FrameBoxes(ids=np.array([i], np.int64), boxes=np.array([pred_box], np.float64)) for i in pred_ids]
    return Sequence(gt=gt, pred=pred, gt_tracks={1: GroundTruthTrack(track_id=1, cls="car", known=True)}, **kw)


def test_hota_is_the_mean_over_the_iou_thresholds() -> None:
    m = clear_hota_identity(one_track([7] * 10))
    assert m["DetA"] == pytest.approx(ALPHAS_BELOW_062)
    assert m["AssA"] == pytest.approx(ALPHAS_BELOW_062)
    assert m["HOTA"] == pytest.approx(ALPHAS_BELOW_062)
    # LocA is the mean IoU of the true positives, and 1 by TrackEval's convention where there are none
    assert m["LocA"] == pytest.approx((12 * 0.62 + 7 * 1.0) / 19)
    assert m["MOTA"] == 1.0 and m["IDF1"] == 1.0  # CLEAR and Identity match at IoU >= 0.5


def test_hota_association_of_a_track_split_in_two() -> None:
    # GT 1 is covered by 7 in frames 0-4 and by 8 in frames 5-9: each TP's association IoU is
    # TPA / (TPA + FNA + FPA) = 5 / (5 + 5 + 0)
    m = clear_hota_identity(one_track([7] * 5 + [8] * 5))
    assert m["DetA"] == pytest.approx(ALPHAS_BELOW_062)
    assert m["AssA"] == pytest.approx(ALPHAS_BELOW_062 * 0.5)
    assert m["HOTA"] == pytest.approx(ALPHAS_BELOW_062 * np.sqrt(0.5))
    assert m["OWTA"] == pytest.approx(ALPHAS_BELOW_062 * np.sqrt(0.5))  # DetRe = DetA here: no false positives
    assert m["IDSW"] == 1.0


def ignore_case(extra_box, *, region=(30.0, 0.0, 50.0, 10.0), visible_second: bool = True) -> Sequence:
    """GT 1 at A (matched exactly by 7) and a second prediction 9 at ``extra_box``; an ignore region,
    and optionally an invisible GT 2 at (60, 0, 70, 10)."""
    gt, pred, ignore = [], [], []
    for _ in range(4):
        gt.append(FrameBoxes(ids=np.array([1, 2], np.int64), boxes=np.array([A, (60.0, 0.0, 70.0, 10.0)]),
                             distance=np.array([10.0, 10.0]), visible=np.array([True, visible_second])))
        pred.append(FrameBoxes(ids=np.array([7, 9], np.int64), boxes=np.array([A, extra_box], np.float64)))
        ignore.append(np.array([region]))
    tracks = {1: GroundTruthTrack(track_id=1, cls="car", known=True),
              2: GroundTruthTrack(track_id=2, cls="car", known=True)}
    return Sequence(gt=gt, pred=pred, gt_tracks=tracks, ignore=ignore)


def test_predictions_in_ignore_regions_are_neither_true_nor_false_positives() -> None:
    # 9 lies 60 % inside the region (intersection over its own area > 0.5): removed; GT 2 is missed
    inside = clear_hota_identity(ignore_case((36.0, 0.0, 46.0, 10.0)))
    assert inside["DetPr"] == pytest.approx(1.0) and inside["DetRe"] == pytest.approx(0.5)
    assert inside["MOTA"] == pytest.approx(1 - 4 / 8)  # 4 misses of GT 2, no false positive
    # 40 % inside: kept, a false positive in each frame
    outside = clear_hota_identity(ignore_case((24.0, 0.0, 34.0, 10.0)))
    assert outside["DetPr"] == pytest.approx(0.5)
    assert outside["MOTA"] == pytest.approx(1 - (4 + 4) / 8)


def test_an_invisible_gt_box_is_an_ignore_region_and_no_miss() -> None:
    # GT 2 invisible: not counted; 9 sits on it: dropped, not a false positive
    m = clear_hota_identity(ignore_case((60.0, 0.0, 70.0, 10.0), visible_second=False))
    assert m["DetRe"] == pytest.approx(1.0) and m["DetPr"] == pytest.approx(1.0) and m["MOTA"] == 1.0
    # a prediction that matches a visible GT box inside a region is kept: GT 2 visible and inside the region
    m = clear_hota_identity(ignore_case((60.0, 0.0, 70.0, 10.0), region=(55.0, 0.0, 75.0, 10.0)))
    assert m["DetRe"] == pytest.approx(1.0) and m["MOTA"] == 1.0


@pytest.mark.parametrize(("pred_box", "recalled"), [((0.0, 0.0, 10.0, 5.0), True),     # IoU 0.5
                                                    ((0.0, 0.0, 10.0, 4.0), False)])   # IoU 0.4
def test_track_recall_needs_box_iou_of_one_half(pred_box, recalled: bool) -> None:
    assert track_recall(one_track([7] * 10, pred_box=pred_box))["known"] == (int(recalled), 1)
