"""Glued neighbours (issue 12): proposals whose top edge steps are also split into their two sides
(``ProposalConfig.split_step``, ``glued.top_step_column``, ``ObservationBuilder.build_many(split=...)``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from front_scene import (  # registered by tests/conftest.py
    best_proposal_iou,
    cloud_frame,
)

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import MiningError
from fleetmine.mining.config import load_config
from fleetmine.mining.frontend.frame import FrontEndConfig
from fleetmine.mining.frontend.glued import split_pixels, top_step_column
from fleetmine.mining.frontend.proposals import ProposalConfig
from fleetmine.mining.types import FrameData, Mask

W, H, F, CAM_H = 1242, 375, 721.5, 1.65
CALIB = CameraCalibration.pinhole(frame_id="cam_left", width=W, height=H, fx=F, cx=W / 2, cy=H * 0.46)


def test_the_step_between_a_low_and_a_tall_neighbour_is_found() -> None:
    """A car (top at row 30) beside a truck (top at row 5): the split is the column where the truck starts."""
    crop = np.zeros((60, 50), bool)
    crop[30:, :20] = True
    crop[5:, 20:] = True
    assert top_step_column(crop, 0.3, 4) == 20
    mirrored = crop[:, ::-1]
    assert top_step_column(mirrored, 0.3, 4) == 30
    cone_beside_cyclist = np.zeros((61, 47), bool)
    for col in range(20):  # the cone's flanks are no reason not to split it from the taller cyclist
        cone_beside_cyclist[int(25 + abs(col - 9.5) * 3):, col] = True
    cone_beside_cyclist[:, 20:] = True
    assert top_step_column(cone_beside_cyclist, 0.3, 5) == 20


def test_flat_gentle_and_narrow_tops_are_not_split() -> None:
    flat = np.ones((60, 50), bool)
    assert top_step_column(flat, 0.3, 4) is None
    gentle = np.zeros((60, 50), bool)
    gentle[12:, :25] = True  # a step of 12 / 60 = 0.2 of the height (a car's bonnet and cabin)
    gentle[:, 25:] = True
    assert top_step_column(gentle, 0.3, 4) is None
    assert top_step_column(gentle, 0.15, 4) == 25
    spike = np.zeros((60, 50), bool)
    spike[30:, :] = True
    spike[:, 22:26] = True  # a 4 px antenna: shorter than 15 % of the width on either side
    assert top_step_column(spike, 0.3, 4) is None
    assert top_step_column(np.zeros((60, 6), bool), 0.3, 4) is None
    cone = np.zeros((54, 44), bool)
    for col in range(44):  # a traffic cone: its flanks fall 2.5 px per column, as much within a run as between runs
        cone[int(abs(col - 21.5) * 54 / 22):, col] = True
    assert top_step_column(cone, 0.3, 4) is None
    assert top_step_column(cone, 0.3, 4, flatness=1.0) is not None
    assert top_step_column(crop_with_gap(), 0.3, 4) == 20  # empty columns take their neighbour's top


def crop_with_gap() -> np.ndarray:
    crop = np.zeros((60, 50), bool)
    crop[30:, :18] = True
    crop[5:, 20:] = True  # columns 18, 19 empty
    return crop


def test_pixels_are_split_at_the_column() -> None:
    mask = Mask(x0=100, y0=10, crop=np.ones((5, 10), bool), image_size=(H, W))
    pixels = np.array([20 * W + 100, 20 * W + 104, 20 * W + 105, 21 * W + 109])
    left, right = split_pixels(pixels, mask, 5, W)
    assert left.tolist() == [20 * W + 100, 20 * W + 104]
    assert right.tolist() == [20 * W + 105, 21 * W + 109]


def _car_beside_van(seed: int = 0) -> tuple[FrameData, np.ndarray, np.ndarray]:
    """A car (2.0 m wide, 1.5 m tall) beside a van (1.9 m wide, 2.6 m tall), both rear faces at 20 m,
    touching in the image, with the depth noise of a short-baseline rig (sigma 0.8 m; the frame's
    baseline is 0.24 m: stereo depth sigma 20^2 x 0.5 / (721.5 x 0.24) = 1.15 m): the van's points join
    the car's in the bird's-eye grid. Returns the frame and the car's and van's boxes (1 x 4)."""
    rng = np.random.default_rng(seed)
    z = 20.0
    cloud = np.full((H, W, 3), np.nan, np.float32)
    boxes = []
    for x0, x1, height in ((-2.2, -0.2, 1.5), (-0.2, 1.7, 2.6)):
        u0, u1 = int(np.ceil(F * x0 / z + CALIB.cx)), int(np.floor(F * x1 / z + CALIB.cx))
        v0, v1 = int(np.ceil(F * (CAM_H - height) / z + CALIB.cy)), int(np.floor(F * (CAM_H - 0.05) / z + CALIB.cy))
        vv, uu = np.mgrid[v0:v1 + 1, u0:u1 + 1]
        zz = z + rng.normal(0.0, 0.8, vv.shape)
        cloud[vv, uu, 0] = (uu - CALIB.cx) * zz / F
        cloud[vv, uu, 1] = (vv - CALIB.cy) * zz / F
        cloud[vv, uu, 2] = zz
        boxes.append(np.array([[u0, v0, u1 + 1, v1 + 1]], float))
    return dataclasses.replace(cloud_frame(cloud, CALIB, CAM_H), baseline=0.24), boxes[0], boxes[1]


@pytest.mark.parametrize("seed", [0, 1])
def test_the_shipped_proposals_recall_a_van_glued_to_a_car(seed: int) -> None:
    shipped = FrontEndConfig.from_mapping(load_config().frontend).proposals
    assert (shipped.split_step, shipped.split_min_px, shipped.split_score, shipped.split_depth,
            shipped.split_flatness, shipped.split_max_focal_baseline) == (0.3, 4, 1.0, 1, 2.0, 300.0)
    frame, car, van = _car_beside_van(seed)
    off = dataclasses.replace(shipped, split_step=0.0)
    assert best_proposal_iou(frame, van, off) < 0.5 <= best_proposal_iou(frame, van, shipped)
    assert best_proposal_iou(frame, car, shipped) >= 0.5


def test_precise_depth_is_not_split() -> None:
    """On a KITTI-like rig (0.54 m baseline: f b = 390 px m > split_max_focal_baseline) the proposals are
    those without the split (measured: there it lowered HOTA)."""
    shipped = FrontEndConfig.from_mapping(load_config().frontend).proposals
    frame, _, van = _car_beside_van()
    kitti = dataclasses.replace(frame, baseline=0.54)
    off = dataclasses.replace(shipped, split_step=0.0)
    assert best_proposal_iou(kitti, van, shipped) == pytest.approx(best_proposal_iou(kitti, van, off))
    assert best_proposal_iou(kitti, van, dataclasses.replace(shipped, split_max_focal_baseline=0.0)) >= 0.5


def test_sensor_depth_frames_are_not_split() -> None:
    shipped = FrontEndConfig.from_mapping(load_config().frontend).proposals
    frame, car, _ = _car_beside_van()
    rgbd = dataclasses.replace(frame, baseline=0.0)
    off = dataclasses.replace(shipped, split_step=0.0)
    assert best_proposal_iou(rgbd, car, shipped) == pytest.approx(best_proposal_iou(rgbd, car, off))


def test_bad_split_settings_are_refused() -> None:
    for bad in ({"split_step": -0.1}, {"split_step": 1.0}, {"split_min_px": 0}, {"split_score": 0.0},
                {"split_depth": 0}, {"split_flatness": -1.0}, {"split_max_focal_baseline": -1.0}):
        with pytest.raises(MiningError, match="split_step"):
            ProposalConfig(**bad)


def test_split_proposals_are_marked_glued() -> None:
    """The split proposal carries ``glued`` (selection lowers a tracklet made mostly of them); its sides
    and the proposals of a frame that is not split do not."""
    from fleetmine.core.geometry import box_iou_matrix
    from fleetmine.mining.frontend.proposals import GroundGridProposals

    shipped = FrontEndConfig.from_mapping(load_config().frontend).proposals
    frame, _, van = _car_beside_van()
    observations = GroundGridProposals(shipped).propose(frame)
    glued = [o for o in observations if o.glued]
    assert glued and len(glued) < len(observations)
    assert max(box_iou_matrix(van, np.array([o.box for o in glued], float).reshape(-1, 4))[0]) < 0.5
    unsplit = GroundGridProposals(dataclasses.replace(shipped, split_step=0.0)).propose(frame)
    assert not any(o.glued for o in unsplit)
