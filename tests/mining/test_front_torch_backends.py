"""Mask R-CNN proposals and Faster R-CNN classification with locally made weights (no downloads)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
detection = pytest.importorskip("torchvision.models.detection")

from fleetmine.core.errors import MiningError  # noqa: E402
from fleetmine.mining.frontend.classify import make_classifier  # noqa: E402
from fleetmine.mining.frontend.classify_detector import posteriors_from_detections  # noqa: E402
from fleetmine.mining.frontend.frame import FrontEnd, FrontEndConfig  # noqa: E402
from fleetmine.mining.frontend.proposals import make_proposal_generator  # noqa: E402

import front_scene as fs  # noqa: E402 - registered by tests/conftest.py


@pytest.fixture(scope="module")
def frame_data():
    rig = fs.rig(width=320, height=112, f=190.0)
    left, right, _, _ = fs.render(rig, [fs.Box(x=-1.0, z=8.0, w=1.8, h=1.5, l=4.0), fs.Box(x=0.0, z=30.0, w=40, h=6, l=1)])
    fe = FrontEnd(FrontEndConfig(egomotion="none", classifier="uniform"), rig=rig)
    data, _ = fe.process(fs.stereo_frame(rig, left, right), 0)
    return data


@pytest.fixture(scope="module")
def maskrcnn_weights(tmp_path_factory):
    torch.manual_seed(0)
    model = detection.maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=2)
    with torch.no_grad():  # make the random head confident so that masks come out: foreground, full masks
        model.roi_heads.box_predictor.cls_score.bias.copy_(torch.tensor([-4.0, 4.0]))
        model.roi_heads.mask_predictor.mask_fcn_logits.bias.fill_(6.0)
    path = tmp_path_factory.mktemp("w") / "maskrcnn.pt"
    torch.save(model.state_dict(), path)
    return path


def test_maskrcnn_proposals_end_to_end(frame_data, maskrcnn_weights):
    gen = make_proposal_generator("maskrcnn", weights=maskrcnn_weights, min_size=112, max_size=320, max_proposals=20)
    obs = gen.propose(frame_data)
    assert gen.name == "maskrcnn"
    assert 0 < len(obs) <= 20
    for o in obs:
        assert 0.0 <= o.score <= 1.0 and o.mask.image_size == frame_data.depth.shape
        assert np.isfinite(o.position).all() and o.points.shape[1] == 3


def test_maskrcnn_bad_checkpoints(tmp_path, maskrcnn_weights):
    with pytest.raises(MiningError, match="does not exist"):
        make_proposal_generator("maskrcnn", weights=tmp_path / "missing.pt")
    with pytest.raises(MiningError, match="needs a local checkpoint"):
        make_proposal_generator("maskrcnn")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(MiningError, match="could not be read"):
        make_proposal_generator("maskrcnn", weights=junk)
    state = torch.load(maskrcnn_weights, weights_only=True)
    del state["roi_heads.mask_predictor.mask_fcn_logits.weight"]
    broken = tmp_path / "broken.pt"
    torch.save(state, broken)
    with pytest.raises(MiningError, match="does not match"):
        make_proposal_generator("maskrcnn", weights=broken)
    with pytest.raises(MiningError, match="no option"):
        make_proposal_generator("maskrcnn", weights=maskrcnn_weights, colour="red")


@pytest.fixture(scope="module")
def fasterrcnn_weights(tmp_path_factory):
    torch.manual_seed(0)
    model = detection.fasterrcnn_mobilenet_v3_large_fpn(weights=None, weights_backbone=None, num_classes=91)
    path = tmp_path_factory.mktemp("w") / "frcnn.pt"
    torch.save({"model": model.state_dict()}, path)
    return path


def test_fasterrcnn_classifier_end_to_end(frame_data, fasterrcnn_weights):
    from fleetmine.mining.frontend.proposals import GroundGridProposals

    obs = GroundGridProposals().propose(frame_data)
    clf = make_classifier("fasterrcnn", fasterrcnn_weights, arch="fasterrcnn_mobilenet_v3_large_fpn",
                          min_size=112, max_size=320, score_threshold=0.0)
    assert clf.categories[3] == "car" and clf.label_to_class[2] == "cyclist"  # COCO names from torchvision
    post = clf.classify(frame_data, obs)
    assert post.shape == (len(obs), 7)
    np.testing.assert_allclose(post.sum(axis=1), 1.0)


def test_fasterrcnn_bad_checkpoints(tmp_path):
    with pytest.raises(MiningError, match="does not exist"):
        make_classifier("fasterrcnn", tmp_path / "none.pt")
    with pytest.raises(MiningError, match="needs a local checkpoint"):
        make_classifier("fasterrcnn")
    odd = tmp_path / "odd.pt"
    torch.save({"backbone.weight": torch.zeros(3)}, odd)
    with pytest.raises(MiningError, match="no detection state dict"):
        make_classifier("fasterrcnn", odd, arch="fasterrcnn_mobilenet_v3_large_fpn")


def test_posteriors_from_detections_match_by_iou():
    obs = np.array([[0, 0, 10, 10], [100, 100, 120, 140], [50, 50, 60, 60]], float)
    dets = np.array([[1, 0, 10, 10], [100, 102, 120, 140], [0, 0, 10, 9]])
    post = posteriors_from_detections(obs, dets, ["car", "person", None], np.array([0.9, 0.6, 0.99]))
    np.testing.assert_allclose(post[0], np.array([0.9, 0, 0, 0, 0, 0, 0.1]))
    np.testing.assert_allclose(post[1], np.array([0, 0, 0, 0, 0.6, 0, 0.4]) / 1.0)
    np.testing.assert_allclose(post[2], np.array([0, 0, 0, 0, 0, 0, 1.0]))
