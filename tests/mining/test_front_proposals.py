"""Ground-grid proposals: recall on the synthetic street (fleetmine.samples), registry, configuration."""

from __future__ import annotations

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.core.frames import Image, StereoFrame
from fleetmine.mining.frontend import FrontEnd, FrontEndConfig
from fleetmine.mining.ground import plane_angle_deg
from fleetmine.mining.proposal_eval import RecallCounter
from fleetmine.mining.proposals import PROPOSAL_GENERATORS, GroundGridProposals, make_proposal_generator

samples = pytest.importorskip("fleetmine.samples")

# Floors are a little below the figures measured when they were set: known 0.89, unknown 0.82 at 300
# proposals on the 30-frame seed-0 drive of benchmarks/mining_frontend.py (0.84 / 0.83 on 26 frames of
# seeds 1-6); here 6 frames of 2 other drives.
RECALL_FLOOR = {"known": 0.8, "unknown": 0.8}


def _stereo(f, rig, t):
    return StereoFrame(log_time_ns=t, rig=rig,
                       left=Image.from_array(f.left, camera="cam_left", log_time_ns=t, encoding="rgb8"),
                       right=Image.from_array(f.right, camera="cam_right", log_time_ns=t, encoding="rgb8"))


@pytest.fixture(scope="module")
def street_results():
    """Front end over frames 0, 10, 20 of two full-size synthetic drives: (frame GT, FrameData, observations)."""
    out = []
    for seed in (11, 12):
        drive = samples.generate(kind="kitti", frames=21, seed=seed, size="full")
        for k, index in enumerate((0, 10, 20)):
            f = drive.frame(index)
            fe = FrontEnd(FrontEndConfig(egomotion="none", classifier="uniform"), rig=drive.rig)  # frames 1 s apart
            data, obs = fe.process(_stereo(f, drive.rig, f.timestamp_ns), k)
            out.append((f, data, obs))
    return out


def test_recall_known_and_unknown_within_30_m(street_results):
    rc = RecallCounter(budgets=(300,))
    for f, _, obs in street_results:
        boxes = np.array([o.box for o in obs], float).reshape(-1, 4)
        for known in (True, False):
            gt = [o.box2d for o in f.objects if o.known == known and o.visible_fraction >= 0.5 and o.distance < 30]
            rc.add("known" if known else "unknown", gt, boxes)
    for name, floor in RECALL_FLOOR.items():
        assert rc.totals[name] >= 15
        assert rc.recall(name)[300] >= floor, (name, rc.recall(name), rc.totals[name])


def test_ground_plane_on_the_synthetic_street(street_results):
    for f, data, _ in street_results:
        normal, offset = f.ground_plane
        assert plane_angle_deg(data.ground.normal, np.asarray(normal)) < 2.0
        assert abs(data.ground.offset - offset) < 0.05


def test_observations_are_consistent(street_results):
    for _, data, obs in street_results:
        assert 0 < len(obs) <= 300
        scores = np.array([o.score for o in obs])
        assert np.all(np.diff(scores) <= 1e-12) and scores.min() >= 0 and scores.max() <= 1
        for o in obs[:50]:
            assert abs(float(data.ground.distance(o.footpoint))) < 1e-6
            x0, y0, x1, y1 = o.box
            assert 0 <= x0 < x1 <= data.image.shape[1] and 0 <= y0 < y1 <= data.image.shape[0]
            np.testing.assert_allclose(o.position, np.median(o.points, axis=0), atol=0.5)


def test_registry_and_options():
    assert {"ground_grid", "maskrcnn"} <= set(PROPOSAL_GENERATORS)
    gen = make_proposal_generator("ground_grid", scales=[1.0], max_proposals=7, geometry={"max_depth_m": 30.0})
    assert isinstance(gen, GroundGridProposals) and gen.config.scales == (1.0,) and gen.config.max_proposals == 7
    assert gen.builder.geometry.max_depth_m == 30.0 and len(gen.passes()) == 3
    with pytest.raises(MiningError, match="unknown"):
        make_proposal_generator("sharpmask")
    with pytest.raises(MiningError, match="no option"):
        make_proposal_generator("ground_grid", radius=3)
    with pytest.raises(MiningError, match="height band"):
        make_proposal_generator("ground_grid", height_band=(2.0, 1.0))


def test_recall_on_the_rgbd_airport():
    from fleetmine.core.frames import RGBDFrame

    drive = samples.generate(kind="rgbd", frames=3, seed=1, size="full")
    fe = FrontEnd(FrontEndConfig(egomotion="none", classifier="uniform"), calibration=drive.calibration)
    rc = RecallCounter(budgets=(50, 300))
    for i, f in enumerate(drive.frames()):
        t = f.timestamp_ns
        frame = RGBDFrame(log_time_ns=t, calibration=drive.calibration,
                          color=Image.from_array(f.left, camera="rgbd_front", log_time_ns=t, encoding="rgb8"),
                          depth=Image.from_array(f.depth_m, camera="rgbd_front", log_time_ns=t, encoding="32FC1"))
        _, obs = fe.process(frame, i)
        rc.add("all", [o.box2d for o in f.objects if o.visible_fraction >= 0.5],
               np.array([o.box for o in obs], float).reshape(-1, 4))
    assert rc.totals["all"] >= 30
    assert rc.recall("all")[300] >= 0.85  # measured 0.94 (0.86 at 50 proposals) with the indoor height band
