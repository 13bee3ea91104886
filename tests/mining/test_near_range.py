"""Near-range thin objects (issue 12): proposal masks without the stray rows beside them
(``ProposalConfig.stray_row_radius`` / ``stray_max_px``, ``observations.trim_stray_rows``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from front_scene import (  # registered by tests/conftest.py
    best_proposal_iou,
    cloud_frame,
)

from fleetmine.core.camera import CameraCalibration
from fleetmine.mining.config import load_config
from fleetmine.mining.frontend.frame import FrontEndConfig
from fleetmine.mining.frontend.observations import trim_stray_rows
from fleetmine.mining.frontend.proposals import ProposalConfig
from fleetmine.mining.types import FrameData, Mask

W, H, F, CAM_H = 1242, 375, 721.5, 1.65
CALIB = CameraCalibration.pinhole(frame_id="cam_left", width=W, height=H, fx=F, cx=W / 2, cy=H * 0.46)


def _mask(crop: np.ndarray) -> Mask:
    return Mask(x0=100, y0=50, crop=crop.astype(bool), image_size=(H, W))


def test_stray_rows_beside_a_bollard_are_trimmed() -> None:
    """A 10 px wide bollard mask whose three bottom rows spread 4 px / 3 px beside it (ground points
    at its base): the box comes back to the bollard's columns."""
    crop = np.zeros((43, 17), bool)
    crop[:, 4:14] = True
    crop[38:41, :] = True
    out = trim_stray_rows(_mask(crop), 3, 5)
    assert out.box == (104.0, 50.0, 114.0, 93.0)
    assert out.crop.all()  # only the bollard's columns remain, all rows kept
    assert _mask(crop).box == (100.0, 50.0, 117.0, 93.0)


def test_a_cone_keeps_most_of_its_base() -> None:
    """A triangle (a cone, widening row by row towards its base) keeps its width within a pixel per
    side, where a per-column pixel-count rule (columns < 25 % of the fullest) halves it and a 10 %
    quantile of the rows' ends cuts 13 %."""
    crop = np.zeros((30, 31), bool)
    for r in range(30):
        crop[r, 15 - r // 2:16 + r // 2] = True
    out = trim_stray_rows(_mask(crop), 3, 5)
    width = out.box[2] - out.box[0]
    assert width >= 31 - 2 - 2, out.box  # the triangle spans columns 1..29 of its 31


def test_zero_fraction_and_plain_rectangles_are_unchanged() -> None:
    crop = np.ones((20, 8), bool)
    m = _mask(crop)
    assert trim_stray_rows(m, 3, 5) is m
    ragged = np.zeros((20, 8), bool)
    ragged[10:, :] = True
    ragged[:10, 3:5] = True
    assert trim_stray_rows(_mask(ragged), 0).box == _mask(ragged).box
    assert trim_stray_rows(_mask(ragged), 3, 5).box == _mask(ragged).box  # 10 wide rows in a row are no strays


def _pole_scene() -> tuple[FrameData, np.ndarray]:
    """A 0.12 m wide, 3 m tall pole at 14 m in front of empty background, and stereo bleeding: in
    three rows near its base and three rows higher up the pixels up to 5 px beside it carry its depth."""
    rng = np.random.default_rng(0)
    x0, x1, z = 3.0, 3.12, 14.0
    u0, u1 = int(np.ceil(F * x0 / z + CALIB.cx)), int(np.floor(F * x1 / z + CALIB.cx))
    v_top = int(np.ceil(F * (CAM_H - 3.0) / z + CALIB.cy))
    v_foot = int(np.floor(F * CAM_H / z + CALIB.cy))
    cloud = np.full((H, W, 3), np.nan, np.float32)
    rows = np.arange(v_top, v_foot + 1)
    for v in rows:
        bleed = 5 if v_foot - 12 <= v < v_foot - 9 or v_top + 40 <= v < v_top + 43 else 0
        for u in range(u0 - bleed, u1 + 1 + bleed):
            zz = z * (1 + rng.normal(0.0, 0.005))
            cloud[v, u] = ((u - CALIB.cx) * zz / F, (v - CALIB.cy) * zz / F, zz)
    box = np.array([[u0, v_top, u1 + 1, v_foot + 1]], float)
    frame = cloud_frame(cloud, CALIB, CAM_H)
    return frame, box




def test_the_shipped_proposals_recall_a_pole_with_bled_base() -> None:
    shipped = FrontEndConfig.from_mapping(load_config().frontend).proposals
    assert (shipped.stray_row_radius, shipped.stray_max_px) == (3, 5)
    frame, box = _pole_scene()
    without = best_proposal_iou(frame, box, dataclasses.replace(shipped, stray_row_radius=0))
    with_trim = best_proposal_iou(frame, box, shipped)
    assert without < 0.5 <= with_trim, (without, with_trim)


def test_the_cut_per_side_is_capped() -> None:
    """Stray rows are trimmed by at most ``max_px`` columns per side."""
    crop = np.zeros((40, 30), bool)
    crop[:, 10:20] = True
    crop[20:22, :] = True
    assert trim_stray_rows(_mask(crop), 3, 5).box == (105.0, 50.0, 125.0, 90.0)
    assert trim_stray_rows(_mask(crop), 3, None).box == (110.0, 50.0, 120.0, 90.0)


def test_sensor_depth_frames_are_left_as_they_were() -> None:
    """The trim was measured on stereo drives only; RGB-D (baseline 0) masks are not trimmed."""
    shipped = FrontEndConfig.from_mapping(load_config().frontend).proposals
    frame, box = _pole_scene()
    rgbd = dataclasses.replace(frame, baseline=0.0)
    assert best_proposal_iou(rgbd, box, shipped) == pytest.approx(best_proposal_iou(rgbd, box, dataclasses.replace(shipped, stray_row_radius=0)))


def test_negative_settings_are_refused() -> None:
    from fleetmine.core.errors import MiningError

    with pytest.raises(MiningError, match="stray_row_radius"):
        ProposalConfig(stray_row_radius=-1)
    with pytest.raises(MiningError, match="stray_max_px"):
        ProposalConfig(stray_max_px=-2)
