"""Training engine: the loss falls, an interrupted run resumes to the same weights, bad input."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fleetmine.adaptation.data import DetectionSample, JointSampler, augment
from fleetmine.adaptation.engine import Progress, TrainConfig, train
from fleetmine.adaptation.model import build_detector
from fleetmine.core.errors import AdaptationError


def _weights(det) -> list[np.ndarray]:
    return [v.detach().numpy().copy() for v in det.model.state_dict().values()]


def test_interrupted_run_resumes_to_the_uninterrupted_weights(gt_samples, tmp_path: Path) -> None:
    config = TrainConfig(steps=6, lr=1e-3, seed=1, checkpoint_every=2, checkpoint_dir=tmp_path / "a", threads=1)
    straight = build_detector(seed=0)
    train(straight, [gt_samples], config)

    def stop_at_3(p: Progress) -> None:
        if p.step == 3:
            raise KeyboardInterrupt

    interrupted = build_detector(seed=0)
    b = replace(config, checkpoint_dir=tmp_path / "b")
    with pytest.raises(AdaptationError, match=r"interrupted after step 3 of 6.*last\.pt"):
        train(interrupted, [gt_samples], b, progress=stop_at_3)
    resumed = build_detector(seed=0)
    seen: list[int] = []
    result = train(resumed, [gt_samples], b, progress=lambda p: seen.append(p.step))
    assert result.resumed_from == 3 and seen == [4, 5, 6]
    for x, y in zip(_weights(straight), _weights(resumed)):
        np.testing.assert_array_equal(x, y)


def test_corrupt_checkpoint_names_the_file(gt_samples, tmp_path: Path) -> None:
    (tmp_path / "last.pt").write_bytes(b"\x00truncated")
    with pytest.raises(AdaptationError, match="last.pt.*does not load"):
        train(build_detector(seed=0), [gt_samples], TrainConfig(steps=1, checkpoint_dir=tmp_path))


def test_empty_training_set_raises() -> None:
    with pytest.raises(AdaptationError, match="training set is empty"):
        train(build_detector(seed=0), [[], []], TrainConfig(steps=1))


@pytest.mark.slow
def test_loss_falls_and_the_detector_learns_its_training_frames(gt_samples) -> None:
    from fleetmine.adaptation.summary import curve_point

    det = build_detector(seed=0)
    result = train(det, [gt_samples], TrainConfig(steps=120, lr=1e-3, seed=0, threads=1),
                   evaluate=lambda d, s: curve_point(d, gt_samples, s))
    assert result.losses[-1] < 0.6 * result.losses[0]
    assert result.curve[-1]["ap"]["car"] > result.curve[0]["ap"]["car"] + 0.05


def test_flip_moves_boxes_masks_and_ignore_boxes_together() -> None:
    mask = np.zeros((4, 10), bool)
    mask[:, :3] = True
    s = DetectionSample(key="k", image=np.arange(120, dtype=np.uint8).reshape(4, 10, 3),
                        boxes=np.array([[1, 0, 3, 2]], np.float32), classes=("car",),
                        ignore_boxes=np.array([[0, 0, 2, 4]], np.float32), neg_mask=mask, far_mask=mask, mined=True)
    rng = np.random.default_rng(0)
    flipped = next(f for f in (augment(s, rng, gamma_range=(1, 1)) for _ in range(20)) if f.boxes[0, 0] != 1)
    assert flipped.boxes.tolist() == [[7, 0, 9, 2]] and flipped.ignore_boxes.tolist() == [[8, 0, 10, 4]]
    assert flipped.neg_mask[:, 7:].all() and not flipped.neg_mask[:, :7].any()
    assert (flipped.image == s.image[:, ::-1]).all()
    darker = augment(s, np.random.default_rng(1), flip=False, gamma_range=(2.0, 2.0001))
    assert (darker.image <= s.image).all() and (darker.image < s.image).any()


def test_joint_sampler_draws_datasets_with_equal_probability() -> None:
    big = [DetectionSample(key=f"a{i}", image=np.zeros((2, 2, 3), np.uint8), boxes=np.zeros((0, 4), np.float32),
                           classes=()) for i in range(90)]
    small = [replace(big[0], key="b0")]
    sampler = iter(JointSampler([big, small], seed=3))
    draws = [next(sampler).key.startswith("b") for _ in range(2000)]
    assert 0.46 < np.mean(draws) < 0.54


def test_freeze_bn_keeps_running_statistics_and_reestimation_changes_only_them(gt_samples) -> None:
    import torch

    from fleetmine.adaptation.engine import reestimate_batchnorm

    def stats(det):
        return [m.running_mean.clone() for m in det.model.modules() if isinstance(m, torch.nn.BatchNorm2d)]

    frozen = build_detector(seed=0)
    before = stats(frozen)
    train(frozen, [gt_samples], TrainConfig(steps=2, lr=1e-3, freeze_bn=True, threads=1))
    assert all(torch.equal(a, b) for a, b in zip(before, stats(frozen)))
    moving = build_detector(seed=0)
    train(moving, [gt_samples], TrainConfig(steps=2, lr=1e-3, freeze_bn=False, threads=1))
    assert not all(torch.equal(a, b) for a, b in zip(before, stats(moving)))

    det = build_detector(seed=0)
    weights = {k: v.clone() for k, v in det.model.state_dict().items() if "running" not in k and "num_batches" not in k}
    reestimate_batchnorm(det, [s.image for s in gt_samples[:2]])
    assert not all(torch.equal(a, b) for a, b in zip(before, stats(det)))
    now = det.model.state_dict()
    assert all(torch.equal(v, now[k]) for k, v in weights.items())
    assert not det.model.training
