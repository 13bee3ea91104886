"""Issue 12 far range: the colour-edge pass of the far regions and the ground extension of far
masks (fleetmine.mining.frontend.far_proposals / far_refine), on hand-built images whose expected
regions and rows follow from their construction, and on an exact-depth ray-cast scene."""

from __future__ import annotations

import front_scene as fs  # registered by tests/conftest.py
import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import box_iou_matrix
from fleetmine.mining.frontend.depth import point_cloud
from fleetmine.mining.frontend.far_proposals import (
    FarProposalConfig,
    WithFarProposals,
    colour_edges,
    far_regions,
)
from fleetmine.mining.frontend.far_refine import (
    FarRefineConfig,
    extend_to_ground,
    ground_row,
)
from fleetmine.mining.types import FrameData, GroundPlane, Mask

FX = 721.5377
FB = FX * 0.54
H, W = 120, 200


def _two_pedestrians():
    """Two 10 x 28 px pedestrians side by side at 47 m (disparity 8.3 px, as one region: SGBM
    cannot tell them apart) with a 3 px facade gap between them filled by stereo fattening, in
    different shirt colours before a grey facade."""
    d = np.full((H, W), np.nan, np.float32)
    d[40:68, 60:83] = 8.3                      # both pedestrians and the fattened gap: one disparity block
    image = np.full((H, W, 3), 128, np.uint8)  # facade grey
    image[40:68, 60:70] = (30, 110, 40)        # green shirt, columns 60-69
    image[40:68, 73:83] = (200, 190, 40)       # yellow shirt, columns 73-82
    return d, image


def _regions(d, image, **config):
    return far_regions(d, np.isfinite(d), fx=FX, fy=FX, focal_baseline=FB,
                       config=FarProposalConfig(min_depth_m=20.0, **config), top_row=100, image=image)


def test_colour_edges_split_what_disparity_joins():
    d, image = _two_pedestrians()
    truth = np.array([[60, 40, 70, 68], [73, 40, 83, 68]], float)
    off = _regions(d, image)
    assert len(off.pixels) == 1 and off.boxes[0].tolist() == [60, 40, 83, 68]
    assert box_iou_matrix(truth, off.boxes).max() < 0.5  # neither pedestrian has a proposal of its own
    on = _regions(d, image, colour_tol=45.0)
    iou = box_iou_matrix(truth, on.boxes)
    assert iou.max(axis=1).tolist() == [1.0, 1.0]  # each is exactly its block
    assert on.boxes[0].tolist() == [60, 40, 83, 68]  # the disparity region stays (the colour pass only adds)
    assert len(_regions(d, None, colour_tol=45.0).pixels) == 1  # no image: no colour pass


def test_colour_edges_are_sums_of_channel_differences():
    image = np.zeros((1, 4, 3), np.uint8)
    image[0, 1] = (20, 20, 5)     # 45 from its left neighbour: not over 45
    image[0, 2] = (20, 20, 51)    # 46 more
    image[0, 3] = (255, 20, 51)
    assert colour_edges(image, 45.0).tolist() == [[False, True, True]]


def _flat_frame(depth=None):
    rig = fs.rig(width=400, height=200, f=FX)
    if depth is None:
        depth = np.full((200, 400), np.nan, np.float32)
    return FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=rig.left,
                     image=np.zeros((200, 400, 3), np.uint8), depth=depth, points=point_cloud(depth, rig.left),
                     ground=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=1.65), baseline=0.54)


def _observation(frame, mask, position):
    from fleetmine.mining.types import Observation

    return Observation(frame_index=0, timestamp_ns=0, mask=mask, points=np.zeros((1, 3), np.float32),
                       position=np.asarray(position, float), footpoint=np.asarray(position, float),
                       covariance=np.eye(3), extent=np.ones(3), score=0.6)


def test_a_far_mask_grows_down_to_its_ground_row_and_no_further():
    frame = _flat_frame()
    cy = frame.calibration.cy
    z = 45.0
    row = cy + FX * 1.65 / z  # the camera is 1.65 m above flat ground
    assert ground_row(frame, np.array([0.0, 0.8, z])) == pytest.approx(row)
    crop = np.zeros((20, 9), bool)
    crop[:, 2:7] = True
    crop[-1, 1:8] = True     # the lowest row is wider: its columns are repeated
    top = int(np.floor(row)) + 1 - 24  # the mask ends 4 rows (0.25 m at 45 m) above the ground row
    mask = Mask(x0=100, y0=top, crop=crop, image_size=(200, 400))
    obs = _observation(frame, mask, [0.0, 0.8, z])
    grown = extend_to_ground(frame, obs, FarRefineConfig(max_gap_m=0.3))
    assert grown.box == (100.0, float(top), 109.0, float(np.floor(row)) + 1)
    assert np.array_equal(grown.mask.crop[:20], crop) and grown.mask.crop[20:, 1:8].all()
    assert not grown.mask.crop[20:, [0, 8]].any()
    assert grown.points is obs.points and np.array_equal(grown.position, obs.position)
    assert extend_to_ground(frame, obs, FarRefineConfig(max_gap_m=0.2)) is obs  # 4 rows = 0.25 m > 0.2 m
    assert extend_to_ground(frame, obs, FarRefineConfig(max_gap_m=0.0)) is obs  # off
    near = _observation(frame, mask, [0.0, 0.8, 20.0])
    assert extend_to_ground(frame, near, FarRefineConfig(max_gap_m=0.3)) is near  # nearer than min_depth_m
    low = Mask(x0=100, y0=top + 10, crop=crop, image_size=(200, 400))  # already reaches past the ground row
    assert extend_to_ground(frame, _observation(frame, low, [0.0, 0.8, z]), FarRefineConfig(max_gap_m=0.3)).mask is low
    with pytest.raises(MiningError):
        FarRefineConfig(max_gap_m=-1.0)
    with pytest.raises(MiningError):
        FarRefineConfig(min_depth_m=-1.0)


def test_with_no_depth_bound_a_near_mask_grows_down_to_its_ground_row_too():
    """The packaged configuration refines proposals at every depth (``refine_min_depth_m = 0``): a
    traffic cone's base plate and a pedestrian's feet lie below the proposals' 0.1 m height band at
    14 m as well. The gap is in metres at the object's depth, so it allows more rows near by."""
    frame = _flat_frame()
    z = 14.0
    row = frame.calibration.cy + FX * 1.65 / z
    crop = np.zeros((30, 12), bool)
    crop[:, 3:9] = True
    gap = 10  # rows: 10 / FX * 14 m = 0.19 m above the ground row
    top = int(np.floor(row)) + 1 - 30 - gap
    obs = _observation(frame, Mask(x0=50, y0=top, crop=crop, image_size=(200, 400)), [0.0, 1.5, z])
    assert extend_to_ground(frame, obs, FarRefineConfig(max_gap_m=0.3)) is obs  # default: from 25 m on
    grown = extend_to_ground(frame, obs, FarRefineConfig(min_depth_m=0.0, max_gap_m=0.3))
    assert grown.box == (50.0, float(top), 62.0, float(np.floor(row)) + 1)
    assert grown.mask.crop[30:, 3:9].all() and not grown.mask.crop[30:, :3].any()
    assert extend_to_ground(frame, obs, FarRefineConfig(min_depth_m=0.0, max_gap_m=0.1)) is obs  # 0.19 m > 0.1 m


def test_a_far_pedestrian_proposal_reaches_its_feet_only_with_the_ground_extension():
    """Ray-cast pedestrian at 45 m (9 x 29 px): the far regions keep pixels from 0.25 m above the
    ground, so without the extension its proposal ends rows above its feet; grown to the ground row
    it ends where its visible pixels do, and its box IoU rises."""
    rig = fs.rig(width=1242, height=375, f=FX)
    _, _, depth, ids = fs.render(rig, [fs.Box(x=-3.0, z=45.0, w=0.5, h=1.75, l=0.5)])
    depth = np.where(depth < 80, depth, np.nan).astype(np.float32)
    truth = np.array([Mask.from_full(ids == 1).box])
    data = FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=rig.left,
                     image=np.zeros((375, 1242, 3), np.uint8), depth=depth, points=point_cloud(depth, rig.left),
                     ground=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=1.65), baseline=0.54)

    class _Empty:
        name = "none"

        def propose(self, frame):
            return []

    def best(config):
        obs = WithFarProposals(_Empty(), config).propose(data)
        assert len(obs) == 1
        return obs[0].box, box_iou_matrix(truth, np.array([obs[0].box]))[0, 0]

    (_, _, _, off_bottom), off = best(FarProposalConfig(enabled=True, min_depth_m=20.0))
    (_, _, _, on_bottom), on = best(FarProposalConfig(enabled=True, min_depth_m=20.0, ground_gap_m=0.3))
    assert off_bottom <= truth[0, 3] - 2
    assert abs(on_bottom - truth[0, 3]) <= 1
    assert on > off + 0.05


def test_the_colour_pass_needs_a_long_enough_focal_length_and_a_valid_tolerance(monkeypatch):
    """WithFarProposals hands the image to the colour pass only at f >= colour_min_fx (at KITTI's
    small size a far object is 3-4 px wide and colour edges only fragment it)."""
    d, image = _two_pedestrians()
    seen = []

    def spy(*args, image=None, **kwargs):
        seen.append(image is not None)
        return far_regions(*args, image=image, **kwargs)

    import fleetmine.mining.frontend.far_proposals as fp

    for f, expected in ((FX, True), (FX / 3, False)):
        rig = fs.rig(width=W, height=H, f=f)
        depth = np.where(np.isfinite(d), FB / d, np.nan).astype(np.float32)
        frame = FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=rig.left, image=image, depth=depth,
                          points=point_cloud(depth, rig.left),
                          ground=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=1.65), baseline=0.54)
        gen = WithFarProposals(type("E", (), {"name": "e", "propose": lambda self, fr: []})(),
                               FarProposalConfig(enabled=True, min_depth_m=20.0, colour_tol=45.0))
        monkeypatch.setattr(fp, "far_regions", spy)
        gen.far(frame)
        monkeypatch.undo()
        assert seen[-1] is expected
    with pytest.raises(MiningError):
        FarProposalConfig(colour_tol=300.0)


@pytest.mark.slow
def test_refining_near_proposals_too_recovers_an_unknown_object_on_a_kitti_tuning_drive(tmp_path) -> None:
    """KITTI-like tuning seed 6 (20 full-size frames): with the ground extension at every depth
    (``refine_min_depth_m = 0``, the packaged configuration) one more unknown object < 30 m is
    recalled than with it from 25 m only (4 -> 5 of 6; default.toml says what it measured)."""
    from tests.mining.drives import recall_on_and_off

    recall = recall_on_and_off(tmp_path, kind="kitti", seed=6, frames=20,
                               off_toml="[frontend.far_proposals]\nrefine_min_depth_m = 25.0\n", distance_split=30.0)
    assert recall["off"]["unknown_near"] == (4, 6) and recall["on"]["unknown_near"] == (5, 6)
