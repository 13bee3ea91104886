"""Ground / tall-structure and far masks on a synthetic frame with true depth, and the cyclist rule."""

from __future__ import annotations

import numpy as np

from fleetmine.adaptation.regions import RegionConfig, TrackBox, background_masks, merge_cyclists


def test_masks_from_true_depth_and_ground_plane() -> None:
    from fleetmine.samples import generate

    drive = generate(kind="kitti", frames=1, seed=2, size="small")
    frame = drive.frame(0)
    cal = drive.calibration
    n, d = frame.ground_plane
    neg, far = background_masks(frame.depth_m, n, d, fx=cal.fx, fy=cal.fy, cx=cal.cx, cy=cal.cy)
    ids = frame.instance_ids
    near_objects = [o for o in frame.objects if o.known and o.distance < 25 and o.pixels > 200]
    assert near_objects
    for o in near_objects:
        pix = ids == o.track_id
        assert neg[pix].mean() < 0.5, o.cls  # an object's pixels stand between 0.25 m and 2.5 m mostly
    h = neg.shape[0]
    assert neg[h - 5:].mean() > 0.9  # the road just in front of the car
    assert far[np.isinf(frame.depth_m)].all() and not far[frame.depth_m < 30].any()
    strict = background_masks(frame.depth_m, n, d, fx=cal.fx, fy=cal.fy, cx=cal.cx, cy=cal.cy,
                              config=RegionConfig(far_depth_m=10.0))[1]
    assert strict.sum() > far.sum()


def _tb(tid: int, label: str, box, pos) -> TrackBox:
    return TrackBox(track_id=tid, label=label, box=box, position=pos)


def test_cyclist_rule_merges_bicycle_and_person_within_one_metre() -> None:
    frames = {
        0: [_tb(1, "bicycle", (10, 20, 30, 40), (0, 0, 10)), _tb(2, "person", (12, 5, 28, 35), (0.3, 0, 10.2)),
            _tb(3, "person", (60, 5, 70, 35), (5, 0, 10)), _tb(4, "car", (80, 20, 120, 40), (8, 0, 12))],
        1: [_tb(1, "bicycle", (11, 20, 31, 40), (0.1, 0, 10)), _tb(2, "person", (13, 5, 29, 35), (0.4, 0, 10.3))],
    }
    out = merge_cyclists(frames)
    assert [(b.track_id, b.label, b.box) for b in out[0]] == [(1, "cyclist", (10, 5, 30, 40)), (3, "person", (60, 5, 70, 35)),
                                                               (4, "car", (80, 20, 120, 40))]
    assert [(b.track_id, b.label) for b in out[1]] == [(1, "cyclist")]


def test_cyclist_rule_needs_every_shared_frame_within_the_distance() -> None:
    frames = {0: [_tb(1, "bicycle", (0, 0, 5, 5), (0, 0, 10)), _tb(2, "person", (0, 0, 5, 9), (0.5, 0, 10))],
              1: [_tb(1, "bicycle", (0, 0, 5, 5), (0, 0, 10)), _tb(2, "person", (0, 0, 5, 9), (2.0, 0, 10))]}
    out = merge_cyclists(frames)
    assert sorted(b.label for b in out[0]) == ["bicycle", "person"]
