"""Known / unknown classification: the packaged crop CNN on held-out synthetic crops, registry, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fleetmine.core.errors import MiningError  # noqa: E402
from fleetmine.mining.classify import (  # noqa: E402
    CLASSIFIERS, DEFAULT_WEIGHTS, KNOWN_CLASSES, CropCNNClassifier, build_crop_cnn, crop_batch, make_classifier,
)

# Held-out accuracy measured by the training command (see the checkpoint's "accuracy" entry) minus
# a margin for the small sample drawn here.
ACCURACY_FLOOR = 0.75  # measured 0.84 here (218 crops), 0.87 by the training command
KNOWN_VS_UNKNOWN_FLOOR = 0.85  # measured 0.95 here, 0.94 by the training command


def test_packaged_weights_are_small_and_load_by_default():
    assert DEFAULT_WEIGHTS.is_file() and DEFAULT_WEIGHTS.stat().st_size < 2_000_000
    clf = make_classifier()
    assert isinstance(clf, CropCNNClassifier) and tuple(clf.classes) == KNOWN_CLASSES
    assert clf.accuracy is not None and clf.accuracy["accuracy"] >= ACCURACY_FLOOR


def test_accuracy_on_held_out_synthetic_crops():
    samples = pytest.importorskip("fleetmine.samples")
    assert samples is not None
    from fleetmine.mining.train_classifier import TrainConfig, synthetic_crops

    config = TrainConfig(out=Path("unused.pt"), frames=21, frame_stride=10)  # frames 0, 10, 20
    crops, labels = synthetic_crops([901, 902], config)
    clf = make_classifier("crop_cnn")
    pred = clf.predict_crops(crops).argmax(axis=1)
    background = len(KNOWN_CLASSES)
    assert len(labels) >= 100 and (labels != background).sum() >= 30
    assert np.mean(pred == labels) >= ACCURACY_FLOOR
    assert np.mean((pred != background) == (labels != background)) >= KNOWN_VS_UNKNOWN_FLOOR


def test_crop_batch_pads_and_resizes():
    image = np.arange(40 * 60 * 3, dtype=np.uint8).reshape(40, 60, 3)
    crops = crop_batch(image, [(0, 0, 10, 20), (55, 35, 70, 50), (10, 10, 10, 10)], size=64)
    assert crops.shape == (3, 64, 64, 3) and crops.dtype == np.uint8


def test_registry_and_bad_checkpoints(tmp_path):
    assert {"crop_cnn", "fasterrcnn", "uniform"} <= set(CLASSIFIERS)
    with pytest.raises(MiningError, match="unknown"):
        make_classifier("resnet")
    with pytest.raises(MiningError, match="does not exist"):
        make_classifier("crop_cnn", tmp_path / "missing.pt")
    other = tmp_path / "other.pt"
    torch.save({"state_dict": build_crop_cnn(3).state_dict(), "classes": ["car", "person", "background"]}, other)
    assert tuple(make_classifier("crop_cnn", other).classes) == ("car", "person")
    wrong = tmp_path / "wrong.pt"
    state = build_crop_cnn(7).state_dict()
    state.pop(next(iter(state)))
    torch.save({"state_dict": state, "classes": [*KNOWN_CLASSES, "background"]}, wrong)
    with pytest.raises(MiningError, match="does not match"):
        make_classifier("crop_cnn", wrong)
    bare = tmp_path / "bare.pt"
    torch.save({"weights": 1}, bare)
    with pytest.raises(MiningError, match="not a crop_cnn checkpoint"):
        make_classifier("crop_cnn", bare)
    uniform = make_classifier("uniform").classify(None, [object()] * 2)
    np.testing.assert_allclose(uniform, 1 / 7)
