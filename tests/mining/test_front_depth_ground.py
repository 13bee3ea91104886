"""Front end: SGBM depth vs ground truth, point clouds, RGB-D depth, RANSAC ground plane."""

from __future__ import annotations


import numpy as np
import pytest

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import MiningError
from fleetmine.core.frames import Image, RGBDFrame
from fleetmine.mining.frontend.depth import DepthConfig, StereoDepth, depth_from_rgbd, point_cloud
from fleetmine.mining.frontend.ground import GroundConfig, GroundEstimator, plane_angle_deg, vdisparity_pitch_height


import front_scene as fs  # registered by tests/conftest.py


@pytest.fixture(scope="module")
def street():
    rig = fs.rig()
    left, right, depth, ids = fs.render(rig, fs.STREET + [fs.Box(x=0.0, z=45.0, w=60.0, h=8.0, l=1.0)])
    return rig, fs.stereo_frame(rig, left, right), depth, ids


@pytest.mark.parametrize("half", [False, True])
def test_sgbm_depth_matches_ground_truth(street, half):
    rig, frame, gt, _ = street
    depth, disparity = StereoDepth(DepthConfig(half_resolution=half)).compute(frame)
    assert depth.shape == gt.shape and depth.dtype == np.float32 and disparity.dtype == np.float32
    near = np.isfinite(gt) & (gt < 30)
    ok = near & np.isfinite(depth)
    assert ok.sum() / near.sum() > 0.6  # SGBM leaves occlusions and the left border unmatched
    rel = np.abs(depth[ok] - gt[ok]) / gt[ok]
    assert np.median(rel) < (0.03 if half else 0.02)
    assert np.mean(rel < 0.1) > 0.85
    assert np.nanmin(depth) > 0.1 and np.nanmax(depth) < 60.0


def test_depth_config_rejects_bad_values():
    with pytest.raises(MiningError, match="multiple of 16"):
        DepthConfig(num_disparities=100)
    with pytest.raises(MiningError, match="odd"):
        DepthConfig(block_size=4)


def test_point_cloud_back_projects_pixels():
    cal = CameraCalibration.pinhole(frame_id="c", width=4, height=3, fx=2.0, cx=1.0, cy=1.0)
    depth = np.full((3, 4), 2.0, np.float32)
    depth[0, 0] = np.nan
    cloud = point_cloud(depth, cal)
    np.testing.assert_allclose(cloud[2, 3], [(3 - 1) * 2 / 2, (2 - 1) * 2 / 2, 2.0])
    assert np.isnan(cloud[0, 0]).all()


def test_rgbd_depth_in_metres_and_invalid_as_nan():
    cal = CameraCalibration.pinhole(frame_id="rgbd", width=3, height=2, fx=500.0, cx=1.5, cy=1.0)
    mm = np.array([[0, 1000, 2500], [65000, 50, 3000]], np.uint16)
    frame = RGBDFrame(log_time_ns=5, calibration=cal,
                      color=Image.from_array(np.zeros((2, 3, 3), np.uint8), camera="rgbd", log_time_ns=5, encoding="rgb8"),
                      depth=Image.from_array(mm, camera="rgbd", log_time_ns=5, encoding="16UC1"))
    depth = depth_from_rgbd(frame)
    np.testing.assert_allclose(depth[0, 1:], [1.0, 2.5])
    assert np.isnan(depth[0, 0]) and np.isnan(depth[1, 0]) and np.isnan(depth[1, 1])  # 0, > 60 m, < 0.1 m


def test_ground_plane_recovered_on_the_street(street):
    rig, frame, _, _ = street
    depth, _ = StereoDepth().compute(frame)
    plane = GroundEstimator().update(point_cloud(depth, rig.left))
    assert plane is not None
    assert plane_angle_deg(plane.normal, np.array([0.0, -1.0, 0.0])) < 2.0
    assert abs(plane.offset - 1.65) < 0.05
    assert plane.normal[1] < 0


def test_ground_falls_back_to_previous_plane(street):
    rig, frame, _, _ = street
    depth, _ = StereoDepth().compute(frame)
    cloud = point_cloud(depth, rig.left)
    est = GroundEstimator(GroundConfig(seed=3))
    first = est.update(cloud)
    assert est.update(np.full_like(cloud, np.nan)) is first  # no candidates: keep the plane
    tilted = cloud.copy()
    angle = np.radians(12.0)  # a 12 deg roll jump is rejected (> 5 deg)
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]], np.float32)
    tilted = (cloud.reshape(-1, 3) @ rot.T).reshape(cloud.shape)
    assert est.update(tilted) is first


def test_ground_for_an_indoor_rgbd_height():
    rng = np.random.default_rng(0)
    x, z = rng.uniform(-3, 3, 5000), rng.uniform(0.5, 6, 5000)
    floor = np.stack([x, np.full_like(x, 1.1) + rng.normal(0, 0.01, x.size), z], axis=1)
    plane = GroundEstimator(GroundConfig(camera_height_m=1.1)).update(floor.astype(np.float32).reshape(50, 100, 3))
    assert plane is not None and abs(plane.offset - 1.1) < 0.02


def test_vdisparity_gives_camera_height(street):
    rig, frame, _, _ = street
    _, disparity = StereoDepth().compute(frame)
    pitch, height = vdisparity_pitch_height(disparity, fy=rig.left.fy, cy=rig.left.cy, baseline=rig.baseline)
    assert abs(height - 1.65) < 0.15 and abs(pitch) < np.radians(2)


def test_vdisparity_check_rejects_a_disagreeing_plane(street):
    rig, frame, _, _ = street
    depth, _ = StereoDepth().compute(frame)
    est = GroundEstimator(GroundConfig(vdisparity_check=True))
    assert est.update(point_cloud(depth, rig.left), reference_height_m=1.0) is None  # 1.65 m fit vs 1.0 m
    assert est.update(point_cloud(depth, rig.left), reference_height_m=1.62) is not None
