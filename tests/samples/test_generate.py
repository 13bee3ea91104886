"""The synthetic world: determinism, ground-truth consistency, stereo geometry, domains."""

from __future__ import annotations

import numpy as np
import pytest

from fleetmine.core import SamplesError
from fleetmine.samples import DOMAINS, KNOWN_CLASSES, UNKNOWN_CLASSES, generate


@pytest.fixture(scope="module")
def kitti_frames():
    drive = generate(kind="kitti", frames=6, seed=3, size="small")
    return drive, list(drive.frames())


def test_same_seed_gives_identical_frames(kitti_frames):
    drive, frames = kitti_frames
    again = generate(kind="kitti", frames=6, seed=3, size="small").frame(4)
    ref = frames[4]
    for name in ("left", "right", "depth_m", "disparity", "instance_ids", "pose"):
        np.testing.assert_array_equal(getattr(again, name), getattr(ref, name))
    assert again.objects == ref.objects
    assert again.timestamp_ns == ref.timestamp_ns


def test_other_seed_gives_other_frames(kitti_frames):
    _, frames = kitti_frames
    other = generate(kind="kitti", frames=6, seed=4, size="small").frame(4)
    assert not np.array_equal(other.left, frames[4].left)
    assert not np.array_equal(other.instance_ids, frames[4].instance_ids)


def test_sizes_and_timestamps(kitti_frames):
    drive, frames = kitti_frames
    assert frames[0].left.shape == (125, 414, 3) and frames[0].left.dtype == np.uint8
    assert frames[0].right.shape == (125, 414, 3)
    assert drive.camera_names == ("cam_left", "cam_right")
    assert drive.rig.baseline == pytest.approx(0.54)
    assert drive.calibration.fx == pytest.approx(721.5377 / 3, rel=1e-3)
    assert np.diff(drive.timestamps_ns).tolist() == [100_000_000] * 5
    assert drive.timestamps_ns[0] == 1_780_315_200_000_000_000  # 2026-06-01 12:00:00 UTC


def test_instance_ids_match_boxes(kitti_frames):
    _, frames = kitti_frames
    for f in frames:
        ids = f.instance_ids
        listed = {o.track_id for o in f.objects}
        assert listed <= set(np.unique(ids).tolist()) - {0}
        for o in f.objects:
            ys, xs = np.nonzero(ids == o.track_id)
            assert o.box2d == (xs.min(), ys.min(), xs.max(), ys.max())
            assert o.pixels == len(xs)
            assert 0 < o.visible_fraction <= 1 and o.occlusion in (0, 1, 2, 3) and 0 <= o.truncation <= 1


def test_disparity_is_focal_baseline_over_depth(kitti_frames):
    drive, frames = kitti_frames
    f = frames[0]
    valid = np.isfinite(f.depth_m)
    np.testing.assert_allclose(f.disparity[valid], drive.rig.focal_baseline / f.depth_m[valid], rtol=1e-5)
    assert np.all(f.disparity[~valid] == 0)
    assert valid.mean() > 0.5


def test_known_and_unknown_classes_and_moving_objects(kitti_frames):
    _, frames = kitti_frames
    objects = [o for f in frames for o in f.objects]
    assert {o.cls for o in objects if o.known} & set(KNOWN_CLASSES)
    assert len({o.cls for o in objects if not o.known} & set(UNKNOWN_CLASSES)) >= 3
    assert any(o.moving for o in objects) and any(not o.moving for o in objects)
    assert all(o.known == (o.cls in KNOWN_CLASSES) for o in objects)


def test_ego_pose_advances_at_road_speed(kitti_frames):
    _, frames = kitti_frames
    step = np.linalg.norm(frames[1].pose[:3, 3] - frames[0].pose[:3, 3])
    assert 0.7 < step < 1.3  # 7-13 m/s at 10 Hz
    assert frames[5].pose[2, 3] > frames[0].pose[2, 3]


def test_ground_plane_contains_ground_pixels(kitti_frames):
    drive, frames = kitti_frames
    f = frames[2]
    n, d = f.ground_plane
    assert n[1] < 0 and d == pytest.approx(1.65, abs=0.01)
    h, w = f.depth_m.shape
    v, u = h - 2, w // 2  # bottom centre pixel: the road in front of the car
    z = f.depth_m[v, u]
    c = drive.calibration
    p = np.array([(u - c.cx) / c.fx * z, (v - c.cy) / c.fy * z, z])
    assert abs(n @ p + d) < 1e-3


def test_right_view_warped_by_gt_disparity_matches_left():
    drive = generate(kind="kitti", frames=2, seed=5, size="small", domain=DOMAINS["clean"])
    f = drive.frame(1)
    left, right = f.left.astype(np.float32), f.right.astype(np.float32)
    h, w = f.disparity.shape
    v, u = np.mgrid[0:h, 0:w]
    ur = np.round(u - f.disparity).astype(int)
    ok = (f.disparity > 0) & (ur >= 0)
    # keep pixels whose right-image match is not occluded: disparity there agrees
    ok &= np.abs(f.disparity[v, np.clip(ur, 0, w - 1)] - f.disparity) < 0.5
    err = np.abs(left[ok] - right[v[ok], ur[ok]]).mean()
    shuffled = np.abs(left[ok] - right[v[ok], np.clip(ur[ok] + 7, 0, w - 1)]).mean()
    assert ok.mean() > 0.5
    assert err < 8.0 and err < shuffled / 2


def test_domains_differ_visibly():
    a = generate(kind="kitti", frames=1, seed=1, size="small", domain="default").frame(0)
    b = generate(kind="kitti", frames=1, seed=1, size="small", domain="dusk").frame(0)
    np.testing.assert_array_equal(a.instance_ids, b.instance_ids)
    diff = np.abs(a.left.astype(int) - b.left.astype(int)).mean(axis=(0, 1))
    assert diff.max() > 15
    assert abs(a.left.mean() - b.left.mean()) > 10


def test_rgbd_airport():
    drive = generate(kind="rgbd", frames=2, seed=0, size="small")
    f = drive.frame(1)
    assert drive.scene == "airport" and drive.rig is None and drive.camera_names == ("rgbd_front",)
    assert f.left.shape == (240, 320, 3) and f.right is None and f.disparity is None
    assert np.isfinite(f.depth_m).all()  # indoors: floor, walls and ceiling everywhere
    classes = {o.cls for o in f.objects}
    assert "person" in classes and classes & {"suitcase", "trolley", "screen", "bench", "christmas_tree"}


def test_robotcar_has_centre_view():
    drive = generate(kind="robotcar", frames=1, seed=0, size="small")
    f = drive.frame(0)
    assert f.left.shape == (240, 320, 3) and f.views["centre"].shape == (240, 320, 3)
    assert drive.rig.baseline == pytest.approx(0.24, abs=1e-3)
    assert drive.timestamps_ns == [drive.timestamps_ns[0]]


def test_bad_arguments_raise_samples_error():
    with pytest.raises(SamplesError, match="kind"):
        generate(kind="lidar")
    with pytest.raises(SamplesError, match="domain"):
        generate(domain="mars")
    with pytest.raises(SamplesError, match="frame"):
        generate(frames=0)


def test_visible_fraction_counts_occluded_pixels(kitti_frames):
    _, frames = kitti_frames
    objects = [o for f in frames for o in f.objects]
    assert any(o.occlusion >= 1 for o in objects) and any(o.occlusion == 0 for o in objects)
    for o in objects:
        expected = 0 if o.visible_fraction >= 0.9 else 1 if o.visible_fraction >= 0.6 else 2 \
            if o.visible_fraction >= 0.3 else 3
        assert o.occlusion == expected
        assert o.distance > 0 and len(o.dimensions) == 3 and -np.pi <= o.rotation_y < np.pi


def test_other_kinds_are_deterministic():
    for kind in ("robotcar", "rgbd"):
        a = generate(kind=kind, frames=2, seed=9, size="small").frame(1)
        b = generate(kind=kind, frames=2, seed=9, size="small").frame(1)
        np.testing.assert_array_equal(a.left, b.left)
        np.testing.assert_array_equal(a.depth_m, b.depth_m)
        assert a.objects == b.objects


def test_custom_domain_and_scene_choice():
    dark = DOMAINS["default"].with_(name="dark", exposure=0.4, noise_sigma=0.0)
    f = generate(kind="kitti", frames=1, seed=2, size="small", domain=dark, scene="airport").frame(0)
    g = generate(kind="kitti", frames=1, seed=2, size="small", scene="airport").frame(0)
    assert f.left.mean() < g.left.mean() - 20
    assert np.isfinite(f.depth_m).all()  # the airport has a ceiling, even for the stereo kinds
