"""Far-range disparity-region proposals (fleetmine.mining.frontend.far_proposals) on hand-built
disparity images, whose expected regions follow from their construction, and on an exact-depth
ray-cast scene."""

from __future__ import annotations

import front_scene as fs  # registered by tests/conftest.py
import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.mining.frontend.depth import point_cloud
from fleetmine.mining.frontend.far_proposals import (
    FarProposalConfig,
    WithFarProposals,
    far_regions,
    row_band,
)
from fleetmine.mining.frontend.frame import FrontEnd, FrontEndConfig
from fleetmine.mining.types import FrameData, GroundPlane, Mask

FX = 721.5377
FB = FX * 0.54  # KITTI f b (px m): disparity 10 px is 38.96 m
H, W = 200, 400


def _regions(disparity, candidate=None, **config):
    cand = np.isfinite(disparity) if candidate is None else candidate
    return far_regions(disparity.astype(np.float32), cand, fx=FX, fy=FX, focal_baseline=FB,
                       config=FarProposalConfig(**config), top_row=20)


def _pixels(mask: np.ndarray) -> np.ndarray:
    return np.flatnonzero(mask.reshape(-1))


def _background() -> np.ndarray:
    """A facade at 6 px (65 m) filling the upper image, touching row 0 of the frame."""
    d = np.full((H, W), np.nan, np.float32)
    d[:150] = 6.0
    return d


def test_a_far_car_in_front_of_a_facade_is_exactly_its_block():
    d = _background()
    d[110:140, 100:180] = 10.0  # 30 x 80 px at 39 m: 1.6 m tall, 4.3 m wide
    regions = far_regions(d, np.isfinite(d), fx=FX, fy=FX, focal_baseline=FB, config=FarProposalConfig(), top_row=0)
    expected = np.zeros((H, W), bool)
    expected[110:140, 100:180] = True
    assert len(regions.pixels) == 1  # the facade touches the top image row: refused
    assert np.array_equal(np.sort(regions.pixels[0]), _pixels(expected))
    assert regions.disparity[0] == pytest.approx(10.0)
    assert regions.boxes[0].tolist() == [100, 110, 180, 140]


def test_smearing_within_the_tolerance_stays_one_region_and_a_jump_splits_it():
    rng = np.random.default_rng(0)
    d = np.full((H, W), np.nan, np.float32)
    d[100:150, 50:80] = 9.0 + np.linspace(0, 1.2, 30)[None, :]  # a ramp of 0.04 px per column: joined
    d[100:150, 80:110] = 11.0 + rng.uniform(-0.1, 0.1, (50, 30))  # 2 px nearer: its own region
    regions = _regions(d)
    assert len(regions.pixels) == 2
    boxes = sorted(b.tolist() for b in regions.boxes)
    # the nearer pedestrian keeps its edge column; the farther one loses the cut column at x = 79
    assert boxes == [[50, 100, 79, 150], [80, 100, 110, 150]]


def test_the_bins_cut_a_gradual_ramp_between_an_object_and_its_background():
    d = np.full((H, W), np.nan, np.float32)
    d[100:140, 20:380] = np.linspace(6.0, 12.0, 360)[None, :]  # a wall sloping away: 0.017 px per column
    assert len(_regions(d, bin_px=0.0).pixels) == 0  # 6 px .. 12 px of wall: too wide at any depth
    binned = _regions(d, bin_px=1.0)
    assert len(binned.pixels) > 0
    widths = binned.boxes[:, 2] - binned.boxes[:, 0]
    assert np.all(widths <= 61)  # one 1 px bin of the ramp = 60 columns


def test_size_fill_and_pixel_limits():
    d = np.full((H, W), np.nan, np.float32)
    d[20:190, 10:40] = 10.0   # 170 px = 9.2 m tall: refused
    d[100:104, 60:64] = 10.0  # 16 px: under min_pixels
    d[100:140, 100:140] = 10.0  # 2.2 x 2.2 m: kept
    ring = np.zeros((H, W), bool)
    ring[100:140, 200:240] = True
    ring[102:138, 202:238] = False  # a thin outline: fills 19 % of its box
    d[ring] = 10.0
    regions = _regions(d)
    assert [b.tolist() for b in regions.boxes] == [[100, 100, 140, 140]]
    assert len(_regions(d, min_fill=0.1).pixels) == 2
    nearer = d.copy()
    nearer[100:140, 100:140] = 20.0  # 19 m: nearer than min_depth_m
    assert len(_regions(nearer).pixels) == 0


def test_non_candidates_never_take_part():
    d = np.full((H, W), 10.0, np.float32)
    cand = np.zeros((H, W), bool)
    cand[50:80, 50:90] = True
    regions = _regions(d, cand)
    assert len(regions.pixels) == 1 and regions.boxes[0].tolist() == [50, 50, 90, 80]
    assert len(_regions(d, np.zeros((H, W), bool)).pixels) == 0


def test_mask_iou_used_for_deduplication():
    a = Mask(x0=10, y0=10, crop=np.ones((10, 10), bool), image_size=(100, 100))
    b = Mask(x0=15, y0=10, crop=np.ones((10, 10), bool), image_size=(100, 100))
    c = Mask(x0=50, y0=50, crop=np.ones((5, 5), bool), image_size=(100, 100))
    assert a.iou(b) == pytest.approx(50 / 150)
    assert a.iou(a) == 1.0 and a.iou(c) == 0.0


def test_config_is_checked():
    with pytest.raises(MiningError):
        FarProposalConfig(min_depth_m=70.0)
    with pytest.raises(MiningError):
        FarProposalConfig(height_m=(4.0, 0.4))
    with pytest.raises(MiningError):
        FrontEndConfig.from_mapping({"far_proposals": {"no_such_key": 1}})


# -- the generator on an exact-depth scene ----------------------------------------------------------

def _far_scene():
    rig = fs.rig(width=1242, height=375, f=FX)
    boxes = [fs.Box(x=2.0, z=40.0, w=1.8, h=1.5, l=4.0), fs.Box(x=-3.0, z=45.0, w=0.6, h=1.8, l=0.6)]
    _, _, depth, ids = fs.render(rig, boxes)
    depth = np.where(depth < 80, depth, np.nan).astype(np.float32)
    data = FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=rig.left, image=np.zeros((375, 1242, 3), np.uint8),
                     depth=depth, points=point_cloud(depth, rig.left),
                     ground=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=1.65), baseline=0.54)
    return data, ids


def test_far_objects_become_proposals_with_their_own_boxes():
    data, ids = _far_scene()
    r0, r1 = row_band(data, FarProposalConfig())
    assert r0 > 0 and r1 < 375 and r0 < data.calibration.cy < r1
    gen = WithFarProposals(fs.FixedProposals([]), FarProposalConfig(enabled=True))
    obs = gen.propose(data)
    assert len(obs) == 2
    for k in (1, 2):
        best = max(obs, key=lambda o: o.mask.iou(Mask.from_full(ids == k)))
        assert best.mask.iou(Mask.from_full(ids == k)) > 0.8
        assert best.footpoint[2] == pytest.approx(40.0 if k == 1 else 45.0, abs=2.5)
    # the base generator's proposal of the car is kept and the far copy of it dropped
    car = max(obs, key=lambda o: o.box[2] - o.box[0])
    merged = WithFarProposals(fs.FixedProposals([car]), FarProposalConfig(enabled=True)).propose(data)
    assert len(merged) == 2 and merged[0] is car
    # by objectness, at most the limit in all
    low = type(car)(**{**{f: getattr(car, f) for f in ("frame_index", "timestamp_ns", "mask", "points", "position",
                                                        "footpoint", "covariance", "extent")}, "score": 0.1})
    ranked = WithFarProposals(fs.FixedProposals([low]), FarProposalConfig(enabled=True)).propose(data)
    assert [o.score for o in ranked] == sorted((o.score for o in ranked), reverse=True) and ranked[-1] is low
    assert len(WithFarProposals(fs.FixedProposals([low]), FarProposalConfig(enabled=True), limit=1).propose(data)) == 1


def test_sensor_depth_frames_and_the_switch():
    data, _ = _far_scene()
    rgbd = FrameData(**{**{f: getattr(data, f) for f in ("index", "timestamp_ns", "camera", "calibration", "image",
                                                          "depth", "points", "ground")}, "baseline": 0.0})
    assert WithFarProposals(fs.FixedProposals([]), FarProposalConfig(enabled=True)).propose(rgbd) == []
    rig = fs.rig()
    on = FrontEnd(FrontEndConfig.from_mapping({"far_proposals": {"enabled": True}}), rig=rig)
    off = FrontEnd(FrontEndConfig.from_mapping({}), rig=rig)
    assert isinstance(on.generator, WithFarProposals) and not isinstance(off.generator, WithFarProposals)
