"""Near boxes of the learned head (``far_head.py``, ``far_proposals.near_boxes``): a head box nearer
than the far range becomes a proposal where the ground grid glued its object to a neighbour at the
same depth, and only there."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import box_iou_matrix
from fleetmine.mining.frontend.depth import point_cloud
from fleetmine.mining.frontend.far_head import FarHead, FarHeadConfig
from fleetmine.mining.frontend.far_proposals import FarProposalConfig, WithFarProposals
from fleetmine.mining.frontend.observations import ObservationBuilder
from fleetmine.mining.types import FrameData, GroundPlane, Mask

NEAR = FarHeadConfig(enabled=True, mask="box-depth", min_depth_m=30.0, near_min_depth_m=8.0, near_dedupe_iou=0.4)


class _Head(FarHead):
    """The head's box-to-proposal path with fixed boxes and scores instead of the network's."""

    def __init__(self, config: FarHeadConfig, boxes, scores=None) -> None:
        self.config = config
        self._boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
        self._scores = np.full(len(self._boxes), 0.6, np.float32) if scores is None else np.asarray(scores, np.float32)

    def boxes(self, frame):
        return self._boxes, self._scores


class _Glued:
    """A base generator whose one proposal holds the wall and the pedestrian together (what the
    ground grid gives where both stand at one depth)."""

    name = "glued"

    def __init__(self, pixels: np.ndarray) -> None:
        self.pixels = pixels

    def propose(self, frame):
        return ObservationBuilder(None).build_many(frame, [self.pixels], [0.9])


def _scene():
    """A pedestrian (0.6 m wide) beside a 3 m wall at 15 m on a level street, KITTI's focal length:
    (frame, the pedestrian's box, the glued proposal's pixels)."""
    import front_scene as fs  # registered by tests/conftest.py

    rig = fs.rig(width=1242, height=375, f=721.5377)
    _, _, depth, ids = fs.render(rig, [fs.Box(x=-2.3, z=15.2, w=3.0, h=2.4, l=0.4),
                                       fs.Box(x=-0.45, z=15.25, w=0.6, h=1.75, l=0.5)])
    depth = np.where(depth < 80, depth, np.nan).astype(np.float32)
    frame = FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=rig.left,
                      image=np.zeros((375, 1242, 3), np.uint8), depth=depth, points=point_cloud(depth, rig.left),
                      ground=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=1.65), baseline=0.54)
    person = Mask.from_full(ids == 2).box
    return frame, np.array(person, np.float32), np.flatnonzero((ids == 1) | (ids == 2))


def _proposals(head: _Head, frame: FrameData, glued: np.ndarray):
    gen = WithFarProposals(_Glued(glued), FarProposalConfig(enabled=True, max_proposals=0))
    gen.head = head
    return gen.propose(frame)


def _best_iou(observations, box) -> float:
    return float(box_iou_matrix(np.asarray([box], float), np.array([o.box for o in observations], float)).max())


def test_a_head_box_beside_a_glued_neighbour_becomes_a_proposal():
    frame, person, glued = _scene()
    base = _proposals(_Head(replace(NEAR, near_min_depth_m=0.0), [person]), frame, glued)
    assert len(base) == 1 and _best_iou(base, person) < 0.3  # the glued proposal: wall and pedestrian
    out = _proposals(_Head(NEAR, [person]), frame, glued)
    assert len(out) == 2 and _best_iou(out, person) > 0.9
    extra = max(out, key=lambda o: _best_iou([o], person))
    assert abs(float(extra.position[2]) - 15.0) < 1.0 and extra.score == pytest.approx(0.6)


def test_near_boxes_are_off_by_default():
    frame, person, glued = _scene()
    assert FarHeadConfig().near_min_depth_m == 0.0
    off = _Head(FarHeadConfig(enabled=True, mask="box-depth"), [person])
    assert off.pixel_sets(frame, off._boxes)[2] == []  # 15 m is nearer than min_depth_m
    assert len(_proposals(off, frame, glued)) == 1
    on = _Head(NEAR, [person])
    assert on.pixel_sets(frame, on._boxes)[2] == [0]


def test_a_box_inside_a_proposal_the_head_sees_whole_is_a_part_not_an_object():
    frame, person, glued = _scene()
    whole = np.array(_proposals(_Head(replace(NEAR, near_min_depth_m=0.0), []), frame, glued)[0].box, np.float32)
    confirm = replace(NEAR, near_confirm_iou=0.5)
    # the head's box over the whole proposal (and a far-range score) says it is one object: the smaller box is dropped
    assert len(_proposals(_Head(confirm, [person, whole]), frame, glued)) == 1
    # without such a box the pedestrian's box stays
    assert _best_iou(_proposals(_Head(confirm, [person]), frame, glued), person) > 0.9
    # the confirmation counts only with near_confirm_iou > 0
    assert _best_iou(_proposals(_Head(NEAR, [person, whole]), frame, glued), person) > 0.9


def test_width_score_and_overlap_limits():
    frame, person, glued = _scene()
    assert len(_proposals(_Head(replace(NEAR, near_max_width_m=0.4), [person]), frame, glued)) == 1  # 0.6 m wide
    assert len(_proposals(_Head(replace(NEAR, near_max_width_m=1.2), [person]), frame, glued)) == 2
    assert len(_proposals(_Head(replace(NEAR, near_min_score=0.7), [person], [0.6]), frame, glued)) == 1
    assert len(_proposals(_Head(replace(NEAR, near_min_score=0.5), [person], [0.6]), frame, glued)) == 2
    whole = np.array(_proposals(_Head(replace(NEAR, near_min_depth_m=0.0), []), frame, glued)[0].box, np.float32)
    assert len(_proposals(_Head(NEAR, [whole]), frame, glued)) == 1  # covered: mask IoU > near_dedupe_iou
    assert len(_proposals(_Head(replace(NEAR, near_dedupe_iou=0.0), [person]), frame, glued)) == 1  # any overlap: covered
    assert len(_proposals(_Head(replace(NEAR, near_min_depth_m=16.0), [person]), frame, glued)) == 1  # nearer than 16 m


def test_far_boxes_keep_their_own_dedupe():
    """A far box (>= min_depth_m) is judged by dedupe_iou as before, whatever the near settings."""
    frame, person, glued = _scene()
    far_cfg = replace(NEAR, min_depth_m=10.0, near_min_depth_m=8.0, near_dedupe_iou=0.0, near_min_score=0.99)
    assert _best_iou(_proposals(_Head(far_cfg, [person]), frame, glued), person) > 0.9  # 15 m is far here


def test_invalid_near_settings_are_refused():
    with pytest.raises(MiningError, match="near_min_depth_m"):
        FarHeadConfig(min_depth_m=30.0, near_min_depth_m=35.0)
    with pytest.raises(MiningError, match="near_min_depth_m"):
        FarHeadConfig(near_min_depth_m=-1.0)
    with pytest.raises(MiningError, match="near_confirm_iou"):
        FarHeadConfig(near_confirm_iou=1.5)
    with pytest.raises(MiningError, match="near_max_width_m"):
        FarHeadConfig(near_max_width_m=-0.1)
