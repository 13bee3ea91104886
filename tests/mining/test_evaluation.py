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
    assert m["MOTP"] == pytest.approx(0.62) and m["IDSW"] == 0.0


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


def test_proposal_recall_edges() -> None:
    # frame 0: proposals as a plain list, IoU exactly 0.5 counts; frame 1 has no proposals at all;
    # frame 2: the first proposal has IoU 0.4 (no hit), the second 1.0 (hit at rank 2)
    gt = [frame([1], [A], [29.0]), frame([1], [A], [10.0]), frame([1], [A], [30.0])]
    seq = Sequence(gt=gt, pred=[FrameBoxes.empty()] * 3, gt_tracks={1: GroundTruthTrack(track_id=1, cls="car", known=True)})
    proposals = {0: [[0.0, 0.0, 10.0, 5.0]], 2: np.array([(0.0, 0.0, 10.0, 4.0), A])}
    recall = proposal_recall(seq, proposals, budgets=(2, 1))
    assert recall["known"] == {1: pytest.approx(1 / 3), 2: pytest.approx(2 / 3)}
    assert recall["all"] == recall["known"]
    assert np.isnan(recall["unknown"][1]) and np.isnan(recall["unknown"][2])  # no unknown GT box at all
    # max_distance: 29 m and 10 m count, 30 m is not < 30
    near = proposal_recall(seq, proposals, budgets=(1,), max_distance=30.0)
    assert near["known"] == {1: pytest.approx(1 / 2)}
    # an invisible GT box is not counted
    hidden = Sequence(gt=[FrameBoxes(ids=np.array([1]), boxes=np.array([A]), distance=np.array([5.0]),
                                     visible=np.array([False]))], pred=[FrameBoxes.empty()], gt_tracks={})
    assert np.isnan(proposal_recall(hidden, {0: np.array([A])}, budgets=(1,))["all"][1])
    # a GT id without a track entry is unknown
    stranger = Sequence(gt=[frame([5], [A])], pred=[FrameBoxes.empty()], gt_tracks={})
    assert proposal_recall(stranger, {0: np.array([A])}, budgets=(1,))["unknown"] == {1: 1.0}


def test_track_recall_eligibility_and_coverage_boundaries() -> None:
    # exactly 5 visible frames: eligible; covered in exactly half of 6 frames: recalled
    assert track_recall(one_track([7] * 5, n=5, pred_box=A))["known"] == (1, 1)
    assert track_recall(one_track([7] * 3 + [8] * 3, n=6, pred_box=A))["known"] == (1, 1)
    # 7 covers 2 of 6 and 8 covers 4 of 6: recalled through 8 with coverage 0.6, not with 0.7
    seq = one_track([7] * 2 + [8] * 4, n=6, pred_box=A)
    assert track_recall(seq, coverage=0.6)["known"] == (1, 1) and track_recall(seq, coverage=0.7)["known"] == (0, 1)
    # distance bands: 30 m is "far"; without distances only all / known are reported
    far = Sequence(gt=[frame([1], [A], [30.0]) for _ in range(5)],
                   pred=[FrameBoxes(ids=np.array([7]), boxes=np.array([A])) for _ in range(5)],
                   gt_tracks={1: GroundTruthTrack(track_id=1, cls="car", known=True)})
    assert track_recall(far) == {"all": (1, 1), "far": (1, 1), "known": (1, 1), "known_far": (1, 1)}
    nodist = Sequence(gt=[FrameBoxes(ids=np.array([1]), boxes=np.array([A])) for _ in range(5)],
                      pred=[FrameBoxes(ids=np.array([7]), boxes=np.array([A])) for _ in range(5)], gt_tracks={})
    assert track_recall(nodist) == {"all": (1, 1), "unknown": (1, 1)}
    # fewer prediction frames than GT frames: the missing ones cover nothing
    short = Sequence(gt=[frame([1], [A]) for _ in range(6)], pred=[FrameBoxes(ids=np.array([7]), boxes=np.array([A]))] * 2,
                     gt_tracks={1: GroundTruthTrack(track_id=1, cls="car", known=True)})
    assert track_recall(short)["known"] == (0, 1)


def test_report_counts_and_text() -> None:
    from fleetmine.mining.evaluation import TrackingReport, evaluate_sequence

    seq = one_track([7] * 5 + [8] * 5, pred_box=A)
    report = evaluate_sequence(seq, proposals={t: np.array([A]) for t in range(10)})
    assert (report.frames, report.gt_tracks, report.pred_tracks) == (10, 1, 2)
    assert report.recall["known"] == (1, 1) and report.recall_of("known") == 1.0
    assert np.isnan(report.recall_of("unknown"))
    assert report.proposal_recall["known"][10] == 1.0
    assert report.metrics["HOTA"] == pytest.approx(np.sqrt(0.5))
    text = str(report).splitlines()
    assert text[0] == "frames 10, GT tracks 1, predicted tracks 2"
    assert text[1].startswith("HOTA 0.707  DetA 1.000  AssA 0.500")
    assert "track recall known            1/1    = 1.000" in text
    assert evaluate_sequence(seq).proposal_recall == {}
    empty = FrameBoxes.empty()
    assert empty.boxes.shape == (0, 4) and empty.ids.dtype == np.int64 and len(empty.distance) == 0
    assert np.isnan(TrackingReport(metrics={}, recall={}).recall_of("all"))  # no such group: NaN


def ignore_frames(preds: list[tuple[float, float, float, float]], region, gt_boxes=((0.0, 20.0, 10.0, 30.0),),
                  visible=True) -> Sequence:
    """2 frames; GT 1 (visible unless told) at ``gt_boxes``; predictions 7, 8, ... at ``preds``."""
    gt = [FrameBoxes(ids=np.arange(1, len(gt_boxes) + 1), boxes=np.array(gt_boxes, float).reshape(-1, 4),
                     distance=np.full(len(gt_boxes), 10.0), visible=None if visible is None else np.full(len(gt_boxes), visible))
          for _ in range(2)]
    pred = [FrameBoxes(ids=np.arange(7, 7 + len(preds)), boxes=np.array(preds, float).reshape(-1, 4)) for _ in range(2)]
    return Sequence(gt=gt, pred=pred, gt_tracks={}, ignore=[np.array([region], float)] * 2)


def false_positives(seq: Sequence) -> float:
    m = clear_hota_identity(seq)
    return round((1 - m["MOTA"]) * sum(len(f.ids) for f in seq.gt) - (sum(len(f.ids) for f in seq.gt) * (1 - m["DetRe"])))


REGION = (100.0, 50.0, 140.0, 90.0)


@pytest.mark.parametrize(("box", "ignored"), [
    ((110.0, 60.0, 120.0, 70.0), True),        # wholly inside
    ((130.0, 60.0, 140.0, 70.0), True),        # inside, touching the region's right edge
    ((135.0, 60.0, 145.0, 70.0), False),       # exactly half inside: not more than half
    ((134.0, 60.0, 144.0, 70.0), True),        # 60 % inside
    ((110.0, 85.0, 120.0, 95.0), False),       # half inside vertically
    ((110.0, 84.0, 120.0, 94.0), True),        # 60 % inside vertically
    ((80.0, 30.0, 90.0, 40.0), False),         # beside the region, diagonally: no overlap at all
    ((140.0, 60.0, 141.0, 70.0), False),       # a 1 px sliver touching the edge from outside
    ((110.0, 90.0, 120.0, 91.0), False),       # ... and one touching the bottom edge
    ((110.2, 60.2, 110.7, 60.7), True),        # a sub-pixel box wholly inside
])
def test_ignore_region_rule_on_single_predictions(box, ignored: bool) -> None:
    # one prediction per frame (no GT match): it is a false positive unless more than half of its
    # area lies inside the region
    assert false_positives(ignore_frames([box], REGION)) == (0 if ignored else 2)


def test_ignore_regions_judge_each_prediction_on_its_own() -> None:
    inside, outside = (110.0, 60.0, 120.0, 70.0), (200.0, 60.0, 210.0, 70.0)
    assert false_positives(ignore_frames([inside, outside], REGION)) == 2
    # a prediction inside the region that matches a GT box with IoU exactly 0.5 stays (a true positive)
    seq = ignore_frames([(110.0, 60.0, 120.0, 70.0)], REGION, gt_boxes=((110.0, 60.0, 120.0, 80.0),))
    m = clear_hota_identity(seq)
    assert m["DetRe"] == pytest.approx(ALPHAS_BELOW_050) and m["MOTA"] == 1.0
    # a frame with a region but no GT box at all
    empty_gt = Sequence(gt=[FrameBoxes.empty(), FrameBoxes.empty()],
                        pred=[FrameBoxes(ids=np.array([7, 8]), boxes=np.array([inside, outside]))] * 2,
                        gt_tracks={}, ignore=[np.array([REGION])] * 2)
    assert clear_hota_identity(empty_gt)["DetPr"] == 0.0
    data = __import__("fleetmine.mining.evaluation", fromlist=["_trackeval_data"])._trackeval_data(empty_gt)
    assert data["num_tracker_dets"] == 2 and data["gt_ids"][0].dtype.kind == "i"


ALPHAS_BELOW_050 = 10 / 19  # IoU exactly 0.5: alpha 0.05 ... 0.50


def test_gt_without_visibility_flags_and_fewer_ignore_lists_than_frames() -> None:
    # visible = None: every GT box counts; the ignore list covers frame 0 only
    seq = ignore_frames([(110.0, 60.0, 120.0, 70.0)], REGION, visible=None)
    seq = Sequence(gt=seq.gt, pred=seq.pred, gt_tracks={}, ignore=seq.ignore[:1])
    m = clear_hota_identity(seq)
    assert m["DetRe"] == 0.0 and false_positives(seq) == 1  # dropped in frame 0 only
    assert m["MOTA"] == pytest.approx(1 - (2 + 1) / 2)


def test_an_empty_gt_frame_and_a_misaligned_sequence() -> None:
    gt = [frame([1], [A]), FrameBoxes(ids=np.zeros(0, np.int64), boxes=np.zeros((0, 4)), distance=np.zeros(0),
                                      visible=np.zeros(0, bool)), frame([1], [A])]
    pred = [FrameBoxes(ids=np.array([7]), boxes=np.array([A]))] * 3
    m = clear_hota_identity(Sequence(gt=gt, pred=pred, gt_tracks={}))
    assert m["DetPr"] == pytest.approx(2 / 3) and m["DetRe"] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        clear_hota_identity(Sequence(gt=gt, pred=pred[:2], gt_tracks={}))


def test_a_group_too_short_does_not_hide_the_later_groups() -> None:
    # 3 frames near (< 5: the near groups are not eligible), then 6 far
    dist = [10.0] * 3 + [40.0] * 6
    seq = Sequence(gt=[frame([1], [A], [d]) for d in dist],
                   pred=[FrameBoxes(ids=np.array([7]), boxes=np.array([A]))] * 9,
                   gt_tracks={1: GroundTruthTrack(track_id=1, cls="car", known=True)})
    recall = track_recall(seq)
    assert recall == {"all": (1, 1), "far": (1, 1), "known": (1, 1), "known_far": (1, 1)}


def test_proposal_recall_looks_at_every_row_of_a_frame() -> None:
    # row 0 is invisible (skipped), row 1 visible; with max_distance, row 0 is far (skipped), row 1 near
    gt = [FrameBoxes(ids=np.array([1, 2]), boxes=np.array([B, A]), distance=np.array([50.0, 10.0]),
                     visible=np.array([False, True]))]
    seq = Sequence(gt=gt, pred=[FrameBoxes.empty()], gt_tracks={})
    assert proposal_recall(seq, {0: np.array([A])}, budgets=(1,))["all"] == {1: 1.0}
    gt = [FrameBoxes(ids=np.array([1, 2]), boxes=np.array([B, A]), distance=np.array([50.0, 10.0]),
                     visible=np.array([True, True]))]
    seq = Sequence(gt=gt, pred=[FrameBoxes.empty()], gt_tracks={})
    assert proposal_recall(seq, {0: np.array([A])}, budgets=(1,), max_distance=30.0)["all"] == {1: 1.0}


def test_report_recall_fraction_and_every_line_of_its_text() -> None:
    from fleetmine.mining.evaluation import TrackingReport

    metrics = {"HOTA": 0.5, "DetA": 0.25, "AssA": 1.0, "DetRe": 0.125, "OWTA": 0.75, "MOTA": -0.5, "IDF1": 0.0625}
    report = TrackingReport(metrics=metrics, recall={"known": (1, 2)}, proposal_recall={"all": {10: 0.5, 20: 0.75}},
                            frames=3, gt_tracks=2, pred_tracks=1)
    assert report.recall_of("known") == 0.5
    assert str(report).splitlines() == [
        "frames 3, GT tracks 2, predicted tracks 1",
        "HOTA 0.500  DetA 0.250  AssA 1.000  DetRe 0.125  OWTA 0.750  MOTA -0.500  IDF1 0.062",
        "track recall known            1/2    = 0.500",
        "proposal recall all     @10: 0.500  @20: 0.750",
    ]
    empty = FrameBoxes.empty()
    assert len(empty.ids) == 0 and empty.visible is not None and empty.visible.dtype == bool and len(empty.visible) == 0


def test_visibility_flags_given_as_integers_and_nan_in_the_report_text() -> None:
    from fleetmine.mining.evaluation import TrackingReport

    gt = [FrameBoxes(ids=np.array([1, 2]), boxes=np.array([A, B]), distance=np.array([10.0, 10.0]),
                     visible=np.array([1, 0])) for _ in range(3)]
    pred = [FrameBoxes(ids=np.array([7]), boxes=np.array([A]))] * 3
    m = clear_hota_identity(Sequence(gt=gt, pred=pred, gt_tracks={}))
    assert m["DetRe"] == pytest.approx(1.0) and m["MOTA"] == 1.0  # GT 2 (flag 0) is invisible, not a miss
    nan = dict.fromkeys(("HOTA", "DetA", "AssA", "DetRe", "OWTA", "MOTA", "IDF1"), float("nan"))
    assert str(TrackingReport(metrics=nan, recall={})).splitlines()[1] == (
        "HOTA nan  DetA nan  AssA nan  DetRe nan  OWTA nan  MOTA nan  IDF1 nan")
