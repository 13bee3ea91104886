"""Ground-grid proposals: recall on the synthetic street (fleetmine.samples), registry, configuration."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.core.frames import Image, StereoFrame
from fleetmine.mining.config import load_config
from fleetmine.mining.frontend.frame import FrontEnd, FrontEndConfig
from fleetmine.mining.frontend.ground import plane_angle_deg
from fleetmine.mining.proposal_eval import RecallCounter
from fleetmine.mining.frontend.proposals import PROPOSAL_GENERATORS, GroundGridProposals, make_proposal_generator

samples = pytest.importorskip("fleetmine.samples")

# The floors hold the configuration `fleetmine mine` runs: fleetmine/mining/default.toml as load_config()
# reads it (100 proposals, no quick-shift modes on stereo frames, blur scales (0.25, 1)), not the
# dataclass defaults (300, quick-shift, three scales). Measured 2026-12-16 on these frames (frames 0, 10, 20
# of the seed-11 and seed-12 drives, GT visible >= 50 %, < 30 m): known 33 / 37 = 0.892, unknown 19 / 27
# = 0.704; RGB-D airport seed 1, 3 frames: 43 / 50 = 0.86. Each floor = measured - MARGIN (0.05, about
# two objects here). The dataclass defaults gave 0.838 / 0.815 / 0.94 at 300; the old floor 0.8 on them
# is not met by the shipped configuration's unknown recall (0.704), which is what `mine` runs.
MARGIN = 0.05
MEASURED = {"known": 33 / 37, "unknown": 19 / 27, "rgbd": 43 / 50}
RECALL_FLOOR = {name: round(value - MARGIN, 3) for name, value in MEASURED.items()}


def _shipped() -> FrontEndConfig:
    """default.toml's front end, as `fleetmine mine` builds it; frames 1 s apart, so no ego-motion, and
    the classifier does not change proposals."""
    config = FrontEndConfig.from_mapping(load_config().frontend)
    return dataclasses.replace(config, egomotion="none", classifier="uniform")


def test_the_shipped_front_end_is_what_the_floors_were_measured_on():
    config = _shipped()
    assert config.proposals.max_proposals == 100 and config.proposals.quickshift is False
    assert tuple(config.proposals.scales) == (0.25, 1.0)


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
            fe = FrontEnd(_shipped(), rig=drive.rig)
            data, obs = fe.process(_stereo(f, drive.rig, f.timestamp_ns), k)
            out.append((f, data, obs))
    return out


def test_recall_known_and_unknown_within_30_m(street_results):
    budget = _shipped().proposals.max_proposals
    rc = RecallCounter(budgets=(budget,))
    for f, _, obs in street_results:
        boxes = np.array([o.box for o in obs], float).reshape(-1, 4)
        for known in (True, False):
            gt = [o.box2d for o in f.objects if o.known == known and o.visible_fraction >= 0.5 and o.distance < 30]
            rc.add("known" if known else "unknown", gt, boxes)
    for name in ("known", "unknown"):
        assert rc.totals[name] >= 15
        assert rc.recall(name)[budget] >= RECALL_FLOOR[name], (name, rc.recall(name), rc.totals[name])


def test_ground_plane_on_the_synthetic_street(street_results):
    for f, data, _ in street_results:
        normal, offset = f.ground_plane
        assert plane_angle_deg(data.ground.normal, np.asarray(normal)) < 2.0
        assert abs(data.ground.offset - offset) < 0.05


def test_observations_are_consistent(street_results):
    for _, data, obs in street_results:
        assert 0 < len(obs) <= _shipped().proposals.max_proposals + _shipped().far_split.max_per_frame  # far pieces on top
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
    fe = FrontEnd(_shipped(), calibration=drive.calibration)
    rc = RecallCounter(budgets=(50, 100))
    for i, f in enumerate(drive.frames()):
        t = f.timestamp_ns
        frame = RGBDFrame(log_time_ns=t, calibration=drive.calibration,
                          color=Image.from_array(f.left, camera="rgbd_front", log_time_ns=t, encoding="rgb8"),
                          depth=Image.from_array(f.depth_m, camera="rgbd_front", log_time_ns=t, encoding="32FC1"))
        _, obs = fe.process(frame, i)
        rc.add("all", [o.box2d for o in f.objects if o.visible_fraction >= 0.5],
               np.array([o.box for o in obs], float).reshape(-1, 4))
    assert rc.totals["all"] >= 30
    assert rc.recall("all")[100] >= RECALL_FLOOR["rgbd"], rc.recall("all")
