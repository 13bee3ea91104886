"""Sparse matches detached above an object (issue 12): proposal masks without them
(``ProposalConfig.detached_gap_px`` / ``detached_max_share`` / ``detached_max_fill``,
``observations.trim_detached_rows``)."""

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
from fleetmine.mining.frontend.observations import DetachedRule, trim_detached_columns, trim_detached_rows
from fleetmine.mining.types import Mask

W, H, F, CAM_H = 1280, 960, 983.0, 1.5
CALIB = CameraCalibration.pinhole(frame_id="cam_left", width=W, height=H, fx=F, fy=F, cx=W / 2, cy=H / 2)


def _mask(crop: np.ndarray) -> Mask:
    return Mask(x0=100, y0=50, crop=crop.astype(bool), image_size=(H, W))


def _bus_crop() -> np.ndarray:
    """A 130 px wide, 150 row body; 12 rows of 1-16 px (sky matches) 100 empty rows above it."""
    crop = np.zeros((262, 140), bool)
    rng = np.random.default_rng(3)
    for r in range(12):
        cols = rng.choice(140, size=int(rng.integers(1, 17)), replace=False)
        crop[r, cols] = True
    crop[112:, 5:135] = True
    return crop


def test_sparse_rows_detached_above_are_dropped() -> None:
    out = trim_detached_rows(_mask(_bus_crop()), 11, 0.1, 0.2)
    assert out.box == (105.0, 162.0, 235.0, 312.0)
    assert out.crop.sum() == 130 * 150  # the body is all kept


def test_runs_below_and_dense_runs_above_are_kept() -> None:
    """The feet beyond a gap in a pedestrian's depth stay; so does a road sign's plate above a gap
    in its pole (the pole is the main run; the plate is no small share, and its rows are wider than
    the pole's); gap 0 turns the trim off."""
    legs = np.zeros((120, 30), bool)
    legs[:80, 5:25] = True
    legs[100:, 8:12] = True  # sparse rows below the body: kept
    assert trim_detached_rows(_mask(legs), 11, 0.1, 0.2).box == _mask(legs).box
    sign = np.zeros((225, 30), bool)
    sign[:25, :] = True       # the plate, 750 px, 30 px per row
    sign[45:, 13:18] = True   # the pole, 900 px, 5 px per row: the main run
    assert trim_detached_rows(_mask(sign), 11, 0.1, 0.2).box == _mask(sign).box
    bus = _mask(_bus_crop())
    assert trim_detached_rows(bus, 0, 0.1, 0.2) is bus
    assert trim_detached_rows(bus, 120, 0.1, 0.2) is bus  # the gap is 100 rows: no detached run


def test_a_run_below_stays_when_the_sky_above_goes() -> None:
    """The bus's wheels and shadow, 20 rows of 30 px beyond a 15-row gap below it, stay."""
    crop = np.zeros((297, 140), bool)
    crop[:262] = _bus_crop()
    crop[277:, 20:50] = True
    out = trim_detached_rows(_mask(crop), 11, 0.1, 0.2)
    assert out.box == (105.0, 162.0, 235.0, 347.0)


def test_the_gap_scales_with_the_focal_length() -> None:
    """``detached_gap_px`` is set at KITTI's focal length (721.5 px): 8 rows there, 11 at RobotCar's 983."""
    from fleetmine.mining.frontend.proposals import GroundGridProposals, ProposalConfig

    frame, _ = _bus_scene()
    proposals = GroundGridProposals(ProposalConfig(detached_gap_px=8))
    assert proposals._detached(frame) == DetachedRule(gap=11, max_share=0.1, max_fill=0.2)
    kitti = dataclasses.replace(frame, calibration=CameraCalibration.pinhole(
        frame_id="cam_left", width=1242, height=375, fx=721.5, cx=621.0, cy=172.5))
    assert proposals._detached(kitti) == DetachedRule(gap=8, max_share=0.1, max_fill=0.2)
    assert GroundGridProposals(ProposalConfig())._detached(frame) is None


def test_each_condition_is_needed() -> None:
    """A detached run is dropped only while it is both a small share of the mask and sparse."""
    crop = np.zeros((80, 40), bool)
    crop[:10, :] = True        # dense (40 px per row) but small: 400 of 2000 px
    crop[30:, :32] = True      # the body: 50 rows x 32 px
    assert trim_detached_rows(_mask(crop), 11, 0.25, 0.2).box == _mask(crop).box    # not sparse
    assert trim_detached_rows(_mask(crop), 11, 0.25, 1.5).box == (100.0, 80.0, 132.0, 130.0)
    assert trim_detached_rows(_mask(crop), 11, 0.1, 1.5).box == _mask(crop).box    # not a small share


def test_sparse_columns_detached_beside_are_dropped_on_either_side() -> None:
    """A 20 px wide pedestrian (60 rows) with 3 columns of 2-4 stray pixels 15 columns to its left
    and a 2-column sliver of 5 pixels 12 columns to its right: both go, the body stays."""
    crop = np.zeros((60, 56), bool)
    crop[10:14, 0] = True
    crop[30:32, 1] = True
    crop[50:53, 2] = True
    crop[:, 18:38] = True
    crop[20:25, 51] = True
    crop[40:45, 52] = True
    out = trim_detached_columns(_mask(crop), 11, 0.1, 0.2)
    assert out.box == (118.0, 50.0, 138.0, 110.0)
    assert out.crop.all()


def test_dense_columns_beside_are_kept() -> None:
    """A cyclist's wheel beyond a gap in its depth: 4 columns of 30 px beside a 20 x 60 body, a small
    share (9 %) but not sparse (0.5x the body's column height), stays; a sparse sliver goes, unless
    the gap or the share is 0 (off)."""
    crop = np.zeros((60, 50), bool)
    crop[:, :20] = True
    crop[30:, 38:42] = True
    assert trim_detached_columns(_mask(crop), 11, 0.1, 0.2).box == _mask(crop).box
    sparse = np.zeros((60, 50), bool)
    sparse[:, :20] = True
    sparse[30:33, 45] = True
    assert trim_detached_columns(_mask(sparse), 11, 0.1, 0.2).box == (100.0, 50.0, 120.0, 110.0)
    assert trim_detached_columns(_mask(sparse), 0, 0.1, 0.2).box == _mask(sparse).box
    assert trim_detached_columns(_mask(sparse), 11, 0.0, 0.2).box == _mask(sparse).box  # share 0: nothing is small


def _bus_scene(beside: bool = False) -> tuple[object, np.ndarray]:
    """A 2.5 m wide, 3 m tall bus back at 18 m, and 150 scattered sky pixels of its depth 100-115
    rows above its roof (a cloudy sky matched at the bus's disparity, RobotCar seed 38)."""
    rng = np.random.default_rng(1)
    x0, x1, z = -1.0, 1.5, 18.0
    u0, u1 = int(np.ceil(F * x0 / z + CALIB.cx)), int(np.floor(F * x1 / z + CALIB.cx))
    v_top = int(np.ceil(F * (CAM_H - 3.0) / z + CALIB.cy))
    v_foot = int(np.floor(F * CAM_H / z + CALIB.cy))
    cloud = np.full((H, W, 3), np.nan, np.float32)
    for v in range(v_top, v_foot + 1):
        for u in range(u0, u1 + 1):
            for zz in (z, z + 0.5, z + 1.0):  # the bus's back and a little of its depth
                if rng.random() < 0.34:
                    cloud[v, u] = ((u - CALIB.cx) * zz / F, (v - CALIB.cy) * zz / F, zz)
                    break
    for _ in range(150):
        v, u = int(rng.integers(v_top - 115, v_top - 100)), int(rng.integers(u0, u1 + 1))
        zz = z + 0.5 * int(rng.integers(0, 3))  # matched at the bus's own disparities
        cloud[v, u] = ((u - CALIB.cx) * zz / F, (v - CALIB.cy) * zz / F, zz)
    if beside:  # 120 stray matches of its depth 25-45 columns left of its side
        for _ in range(120):
            v, u = int(rng.integers(v_top, v_foot - 20)), int(rng.integers(u0 - 45, u0 - 25))
            zz = z + 0.5 * int(rng.integers(0, 3))
            cloud[v, u] = ((u - CALIB.cx) * zz / F, (v - CALIB.cy) * zz / F, zz)
    box = np.array([[u0, v_top, u1 + 1, v_foot + 1]], float)
    return cloud_frame(cloud, CALIB, CAM_H), box


def test_the_shipped_proposals_recall_a_bus_under_a_matched_sky() -> None:
    shipped = FrontEndConfig.from_mapping(load_config().frontend).proposals
    assert (shipped.detached_gap_px, shipped.detached_max_share, shipped.detached_max_fill) == (8, 0.1, 0.2)
    assert shipped.detached_sides
    frame, box = _bus_scene()
    without = best_proposal_iou(frame, box, dataclasses.replace(shipped, detached_gap_px=0))
    with_trim = best_proposal_iou(frame, box, shipped)
    assert without < 0.6 and with_trim > 0.9, (without, with_trim)


def test_the_shipped_proposals_drop_stray_matches_beside_a_bus() -> None:
    shipped = FrontEndConfig.from_mapping(load_config().frontend).proposals
    frame, box = _bus_scene(beside=True)
    without = best_proposal_iou(frame, box, dataclasses.replace(shipped, detached_sides=False))
    with_trim = best_proposal_iou(frame, box, shipped)
    assert without < 0.85 and with_trim > 0.9, (without, with_trim)


def test_sensor_depth_frames_are_left_as_they_were() -> None:
    """The trim was measured on stereo drives only; RGB-D (baseline 0) masks are not trimmed."""
    shipped = FrontEndConfig.from_mapping(load_config().frontend).proposals
    frame, box = _bus_scene()
    rgbd = dataclasses.replace(frame, baseline=0.0)
    assert best_proposal_iou(rgbd, box, shipped) == pytest.approx(
        best_proposal_iou(rgbd, box, dataclasses.replace(shipped, detached_gap_px=0)))


def test_invalid_settings_are_refused() -> None:
    from fleetmine.core.errors import MiningError
    from fleetmine.mining.frontend.proposals import ProposalConfig

    with pytest.raises(MiningError, match="detached_gap_px"):
        ProposalConfig(detached_gap_px=-1)
    with pytest.raises(MiningError, match="detached_max_share"):
        ProposalConfig(detached_max_share=1.5)
