"""Far-range sub-proposals (fleetmine.mining.frontend.far_split): column profiles whose segments
follow from their construction, and exact-depth ray-cast scenes where one proposal holds two
objects."""

from __future__ import annotations

import front_scene as fs  # registered by tests/conftest.py
import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import box_iou_matrix
from fleetmine.mining.frontend.depth import point_cloud
from fleetmine.mining.frontend.far_proposals import FarProposalConfig, WithFarProposals
from fleetmine.mining.frontend.far_split import FarSplitConfig, column_segments, split_far
from fleetmine.mining.frontend.frame import FrontEndConfig
from fleetmine.mining.frontend.observations import ObservationBuilder
from fleetmine.mining.types import FrameData, GroundPlane

FX = 721.5377
NAN = np.nan


def _segments(top, count, disparity, step_px=4.0, disparity_step_px=0.6, valley=0.5):
    return column_segments(np.array(top, float), np.array(count, float), np.array(disparity, float),
                           step_px=step_px, disparity_step_px=disparity_step_px, valley=valley)


def test_columns_are_cut_at_gaps_valleys_top_steps_and_disparity_steps():
    flat = [0.0] * 6
    d = [8.0] * 6
    assert _segments(flat, [20] * 6, d) == [(0, 6)]
    # an empty column between two objects, and a column far below both sides' fullest (a valley)
    assert _segments(flat, [20, 20, 0, 20, 20, 20], d) == [(0, 2), (3, 6)]
    assert _segments(flat, [20, 20, 5, 20, 20, 20], d) == [(0, 2), (3, 6)]
    assert _segments(flat, [20, 20, 5, 20, 20, 20], d, valley=0.0) == [(0, 6)]
    # the edges of one object are not valleys: nothing fuller lies beyond them
    assert _segments(flat, [4, 12, 20, 20, 12, 4], d) == [(0, 6)]
    # a pedestrian beside a bench: the top row steps by more than step_px
    assert _segments([0, 0, 0, 19, 19, 19], [30, 30, 30, 11, 11, 11], d) == [(0, 3), (3, 6)]
    assert _segments([0, 0, 0, 3, 3, 3], [30, 30, 30, 27, 27, 27], d) == [(0, 6)]
    # a nearer object before a facade at nearly its disparity: the column medians step
    assert _segments(flat, [20] * 6, [8.3, 8.3, 8.3, 7.1, 7.1, 7.1]) == [(0, 3), (3, 6)]
    assert _segments(flat, [20] * 6, [8.3, 8.3, 8.3, 8.0, 8.0, 8.0]) == [(0, 6)]
    assert _segments([], [], []) == []


def _scene(boxes):
    rig = fs.rig(width=1242, height=375, f=FX)
    _, _, depth, ids = fs.render(rig, boxes)
    depth = np.where(depth < 80, depth, np.nan).astype(np.float32)
    data = FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=rig.left,
                     image=np.zeros((375, 1242, 3), np.uint8), depth=depth, points=point_cloud(depth, rig.left),
                     ground=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=1.65), baseline=0.54)
    builder = ObservationBuilder()
    merged = builder.build_many(data, [np.flatnonzero(((ids == 1) | (ids == 2)).reshape(-1))], [0.6], close_px=2)
    assert len(merged) == 1
    return data, ids, merged[0], builder


def _box(ids, k):
    rows, cols = np.nonzero(ids == k)
    return np.array([[cols.min(), rows.min(), cols.max() + 1, rows.max() + 1]], float)


@pytest.mark.parametrize("boxes", [
    # two pedestrians walking side by side, 0.2 m (3 px) apart, at 45 m
    [fs.Box(x=-3.0, z=45.0, w=0.6, h=1.8, l=0.6), fs.Box(x=-2.2, z=45.0, w=0.6, h=1.6, l=0.6)],
    # a pedestrian touching a bench at its depth
    [fs.Box(x=-3.0, z=45.0, w=0.6, h=1.8, l=0.6), fs.Box(x=-2.1, z=45.0, w=1.2, h=0.6, l=0.6)],
])
def test_a_proposal_holding_two_far_objects_gets_a_piece_for_each(boxes):
    data, ids, merged, builder = _scene(boxes)
    assert all(box_iou_matrix(_box(ids, k), np.array([merged.box]))[0, 0] < 0.5 for k in (1, 2))
    pieces = split_far(data, [merged], FarSplitConfig(enabled=True), builder)
    assert 2 <= len(pieces) <= FarSplitConfig().max_pieces
    for k in (1, 2):
        best = box_iou_matrix(_box(ids, k), np.array([p.box for p in pieces]))[0].max()
        assert best >= 0.8
    for p in pieces:  # each piece is its own observation: its points at its depth, its score below the parent's
        assert p.footpoint[2] == pytest.approx(45.0, abs=1.5)
        assert p.score == pytest.approx(0.6 * FarSplitConfig().score_factor)
        assert merged.mask.to_full()[p.mask.to_full()].all()


def test_switches_limits_and_what_is_left_alone():
    boxes = [fs.Box(x=-3.0, z=45.0, w=0.6, h=1.8, l=0.6), fs.Box(x=-2.2, z=45.0, w=0.6, h=1.6, l=0.6)]
    data, _, merged, builder = _scene(boxes)
    on = FarSplitConfig(enabled=True)
    assert split_far(data, [merged], FarSplitConfig(), builder) == []            # off by default
    assert len(split_far(data, [merged], FarSplitConfig(enabled=True, max_per_frame=1), builder)) == 1
    assert split_far(data, [merged], FarSplitConfig(enabled=True, min_depth_m=50.0), builder) == []  # nearer
    assert split_far(data, [merged], FarSplitConfig(enabled=True, min_width_m=2.0), builder) == []   # narrow enough
    rgbd = FrameData(**{**{f: getattr(data, f) for f in ("index", "timestamp_ns", "camera", "calibration", "image",
                                                          "depth", "points", "ground")}, "baseline": 0.0})
    assert split_far(rgbd, [merged], on, builder) == []
    # a piece equal to a proposal already there is not added twice
    pieces = split_far(data, [merged], on, builder)
    again = split_far(data, [merged, *pieces], on, builder)
    assert all(box_iou_matrix(np.array([p.box]), np.array([q.box for q in pieces]))[0].max() <= on.dedupe_iou
               for p in again)


def test_the_far_generator_adds_the_pieces_only_when_enabled():
    boxes = [fs.Box(x=-3.0, z=45.0, w=0.6, h=1.8, l=0.6), fs.Box(x=-2.2, z=45.0, w=0.6, h=1.6, l=0.6)]
    data, _, merged, _ = _scene(boxes)
    far = FarProposalConfig(enabled=True, max_proposals=0)  # no far regions: the base proposal alone
    assert WithFarProposals(fs.FixedProposals([merged]), far).propose(data) == [merged]
    assert WithFarProposals(fs.FixedProposals([merged]), far, split=FarSplitConfig()).propose(data) == [merged]
    out = WithFarProposals(fs.FixedProposals([merged]), far, split=FarSplitConfig(enabled=True)).propose(data)
    assert out[0] is merged and len(out) >= 3
    scores = [o.score for o in out]
    assert scores == sorted(scores, reverse=True)  # by objectness, as a generator gives them
    # the pieces come on top of the generator's limit, at most max_per_frame of them
    two = FarSplitConfig(enabled=True, max_per_frame=2)
    limited = WithFarProposals(fs.FixedProposals([merged]), far, split=two, limit=1).propose(data)
    assert len(limited) == 3 and limited[0] is merged and all(o is not merged for o in limited[1:])
    assert FrontEndConfig.from_mapping({"far_split": {"enabled": True, "min_width_m": 1.0}}).far_split.min_width_m == 1.0
    assert not FrontEndConfig.from_mapping({}).far_split.enabled


@pytest.mark.parametrize("options", [{"min_depth_m": 70.0}, {"piece_width_m": (1.0, 0.5)}, {"step_m": 0.0},
                                     {"valley": 1.0}, {"max_pieces": -1}])
def test_config_is_checked(options):
    with pytest.raises(MiningError):
        FarSplitConfig(**options)
