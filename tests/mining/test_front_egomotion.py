"""Ego-motion: stereo visual odometry against known motion, and poses from /tf chains."""

from __future__ import annotations


import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import Transform
from fleetmine.mining.frontend.depth import StereoDepth, to_grey
from fleetmine.mining.frontend.egomotion import TfPoseSource, VisualOdometry, poses_from_matrices


import front_scene as fs  # registered by tests/conftest.py
BOXES = fs.STREET + [fs.Box(x=0.0, z=60.0, w=80.0, h=10.0, l=1.0), fs.Box(x=-9.0, z=30.0, w=1.0, h=6.0, l=40.0),
                     fs.Box(x=9.0, z=30.0, w=1.0, h=6.0, l=40.0)]


def test_stereo_vo_follows_known_motion():
    rig = fs.rig()
    sgbm = StereoDepth()
    vo = VisualOdometry(rig.left)
    steps = 8
    truth = [np.array([0.05 * k, 0.0, 0.8 * k]) for k in range(steps + 1)]  # forward 0.8 m, drift right 5 cm
    poses = []
    for t in truth:
        left, right, _, _ = fs.render(rig, BOXES, origin_x=float(t[0]), origin_z=float(t[2]))
        depth, _ = sgbm.compute(fs.stereo_frame(rig, left, right))
        poses.append(vo.update(to_grey(left), depth))
    errors = [np.linalg.norm(p[:3, 3] - t) for p, t in zip(poses, truth)]
    travelled = np.linalg.norm(truth[-1])
    assert vo.failures == 0
    assert errors[-1] / travelled < 0.03, errors  # < 3 % translational drift over 6.4 m
    angle = np.degrees(np.arccos(np.clip((np.trace(poses[-1][:3, :3]) - 1) / 2, -1, 1)))
    assert angle < 1.0


def _m(t, yaw=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[:3, 3] = t
    return m


def test_tf_chain_relative_to_the_first_frame():
    # world (z up) -> base_link moves 1 m/s along x; base_link -> cam_left is a static KITTI-axis camera
    cam_in_base = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.65], [0, 0, 0, 1]], float)
    times = [0, 1_000_000_000, 2_000_000_000]
    dynamic = poses_from_matrices([_m([k, 0, 0]) for k in range(3)], parent="world", child="base_link", times=times)
    static = [Transform.from_matrix(parent="base_link", child="cam_left", timestamp_ns=0, matrix=cam_in_base)]
    src = TfPoseSource(dynamic, static=static, camera_frame="cam_left")
    assert src.has_motion
    np.testing.assert_allclose(src.pose(0), np.eye(4), atol=1e-9)
    np.testing.assert_allclose(src.pose(1_500_000_000)[:3, 3], [0, 0, 1.5], atol=1e-9)  # forward = camera +z
    np.testing.assert_allclose(src.pose(5_000_000_000)[:3, 3], [0, 0, 2.0], atol=1e-9)  # clamped at the end
    with pytest.raises(MiningError, match="no frame"):
        TfPoseSource(dynamic, static=static, camera_frame="cam_right")
    with pytest.raises(MiningError, match="no transform chain"):
        TfPoseSource(dynamic, static=static, camera_frame="cam_left", world_frame="map").pose(0)
