"""Front end: FrontEnd.process end to end on a rendered street, configuration from a mapping."""

from __future__ import annotations


import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.mining.frontend.frame import FrontEnd, FrontEndConfig
from fleetmine.mining.types import FrameData, Observation


import front_scene as fs  # registered by tests/conftest.py


@pytest.fixture(scope="module")
def street():
    rig = fs.rig()
    boxes = fs.STREET + [fs.Box(x=0.0, z=45.0, w=60.0, h=8.0, l=1.0)]
    left, right, depth, ids = fs.render(rig, boxes)
    return rig, fs.stereo_frame(rig, left, right, t_ns=1000), ids


def test_process_gives_frame_data_and_classified_observations(street):
    rig, frame, ids = street
    fe = FrontEnd(FrontEndConfig.from_mapping({"egomotion": {"source": "none"}, "ground": {"vdisparity_check": True}}),
                  rig=rig)
    data, observations = fe.process(frame, 0)
    assert isinstance(data, FrameData) and data.index == 0 and data.timestamp_ns == 1000
    assert data.ground is not None and data.baseline == pytest.approx(0.54)
    assert data.points.shape == (rig.left.height, rig.left.width, 3)
    assert 0 < len(observations) <= 300
    for obs in observations:
        assert isinstance(obs, Observation)
        assert 0.0 <= obs.score <= 1.0
        assert obs.class_posterior is not None and obs.class_posterior.sum() == pytest.approx(1.0)
        assert np.all(np.linalg.eigvalsh(obs.covariance) > 0)
        assert obs.points.shape[1] == 3 and len(obs.points) <= 2000
    for step in ("depth", "ground", "proposals", "classify"):
        assert fe.timings[step] > 0
    # boxes 1..3 are matched by a proposal at IoU >= 0.5 (box 4 lies in SGBM's unmatched left band)
    for k in range(1, 4):
        ys, xs = np.nonzero(ids == k)
        gt = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
        best = max(_iou(gt, np.array(o.box)) for o in observations)
        assert best >= 0.5, (k, best)


def _iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_config_from_mapping():
    cfg = FrontEndConfig.from_mapping({
        "depth": {"half_resolution": True}, "ground": {"camera_height_m": 1.2},
        "proposals": {"scales": [1.0, 2.0], "max_proposals": 50},
        "classifier": {"name": "uniform"}, "egomotion": {"source": "vo", "max_corners": 500}})
    assert cfg.depth.half_resolution and cfg.ground.camera_height_m == 1.2
    assert cfg.proposals.scales == (1.0, 2.0) and cfg.proposals.max_proposals == 50
    assert cfg.classifier == "uniform" and cfg.egomotion == "vo" and cfg.odometry.max_corners == 500
    with pytest.raises(MiningError, match="no option"):
        FrontEndConfig.from_mapping({"depth": {"num_disp": 3}})
    with pytest.raises(MiningError, match="unknown section"):
        FrontEndConfig.from_mapping({"depht": {}})
    with pytest.raises(MiningError, match="egomotion source"):
        FrontEndConfig(egomotion="galileo")
    with pytest.raises(MiningError, match="needs a pose source"):
        FrontEnd(FrontEndConfig(egomotion="tf"))
    with pytest.raises(MiningError, match="needs a pose source .*/gps"):
        FrontEnd(FrontEndConfig(egomotion="gps"))


def test_rgbd_frames_from_the_synthetic_airport():
    samples = pytest.importorskip("fleetmine.samples")
    from fleetmine.core.frames import Image, RGBDFrame

    drive = samples.generate(kind="rgbd", frames=2, seed=3, size="small")
    fe = FrontEnd(FrontEndConfig(egomotion="vo", classifier="uniform"), calibration=drive.calibration)
    for i, f in enumerate(drive.frames()):
        t = f.timestamp_ns
        frame = RGBDFrame(log_time_ns=t, calibration=drive.calibration,
                          color=Image.from_array(f.left, camera="rgbd_front", log_time_ns=t, encoding="rgb8"),
                          depth=Image.from_array(f.depth_m, camera="rgbd_front", log_time_ns=t, encoding="32FC1"))
        data, obs = fe.process(frame, i)
        normal, offset = f.ground_plane
        assert data.baseline == 0.0 and data.disparity_sigma_px == 0.0
        assert data.ground is not None and abs(data.ground.offset - offset) < 0.05
        assert len(obs) > 0 and all(np.isfinite(o.covariance).all() for o in obs)
    assert np.linalg.norm(data.pose[:3, 3]) < 1.0  # a walking-speed camera moves centimetres per frame


def test_grey_stereo_images_become_rgb(street):
    from fleetmine.core.frames import Image, StereoFrame

    rig, frame, _ = street
    grey = {side: getattr(frame, side).to_array()[..., 1] for side in ("left", "right")}
    mono = StereoFrame(log_time_ns=5, rig=rig,
                       left=Image.from_array(grey["left"], camera="cam_left", log_time_ns=5, encoding="mono8"),
                       right=Image.from_array(grey["right"], camera="cam_right", log_time_ns=5, encoding="mono8"))
    data, obs = FrontEnd(FrontEndConfig(egomotion="none"), rig=rig).process(mono, 0)
    assert data.image.shape == (rig.left.height, rig.left.width, 3) and len(obs) > 0
    assert all(o.class_posterior is not None for o in obs)
