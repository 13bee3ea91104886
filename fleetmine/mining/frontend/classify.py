"""Known / unknown classification of observations: a ``Classifier`` registry (``CLASSIFIERS``).

* ``crop_cnn`` (default): a small CNN on 64x64 crops, trained by the project on labelled crops of
  the synthetic world (``tools/train_classifier.py``); its weights ship with
  the package (``fleetmine/mining/weights/crop_cnn.pt``).
* ``fasterrcnn``: a torchvision Faster R-CNN checkpoint with COCO categories (local file), whose
  detections are matched to observation boxes (``fleetmine.mining.frontend.classify_detector``).
* ``uniform``: no evidence; every posterior is uniform (weight-free fallback).

Posteriors have ``len(KNOWN_CLASSES) + 1`` entries, the last being background / unknown.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import MiningError
from fleetmine.core.taxonomy import KNOWN_CLASSES
from fleetmine.mining.frontend.checkpoints import load_checkpoint
from fleetmine.mining.types import Classifier, FrameData, Observation

__all__ = ["CLASSIFIERS", "CROP_SIZE", "DEFAULT_WEIGHTS", "KNOWN_CLASSES", "CropCNNClassifier",
           "UniformClassifier", "build_crop_cnn", "crop_batch", "fuse_for_inference", "input_table", "load_checkpoint",
           "make_classifier", "normalised_input"]

log = logging.getLogger(__name__)
CROP_SIZE = 64
DEFAULT_WEIGHTS = Path(__file__).parent.parent / "weights" / "crop_cnn.pt"


def crop_batch(image: npt.NDArray[np.uint8], boxes: Sequence[tuple[float, float, float, float]], *,
               size: int = CROP_SIZE, pad: float = 0.1) -> npt.NDArray[np.uint8]:
    """(N, size, size, 3) uint8 crops of (x0, y0, x1, y1) boxes, padded by ``pad`` of their size,
    squared to the longer side and clamped to the image (the border is replicated)."""
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    h, w = image.shape[:2]
    out = np.zeros((len(boxes), size, size, 3), np.uint8)
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        half = max(x1 - x0, y1 - y0, 4.0) * (1 + pad) / 2
        a0, a1 = int(np.floor(cx - half)), int(np.ceil(cx + half))
        b0, b1 = int(np.floor(cy - half)), int(np.ceil(cy + half))
        crop = image[max(b0, 0):min(b1, h), max(a0, 0):min(a1, w)]
        if crop.size == 0:
            continue
        border = (max(-b0, 0), max(b1 - h, 0), max(-a0, 0), max(a1 - w, 0))
        if any(border):
            crop = cv2.copyMakeBorder(crop, *border, cv2.BORDER_REPLICATE)
        out[i] = cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)
    return out


def build_crop_cnn(num_outputs: int = len(KNOWN_CLASSES) + 1):
    """The crop CNN on 64x64 RGB: a stride-2 stem and three conv blocks (24-48-96-128 channels),
    global average pooling and a linear layer; ~0.2 M parameters, ~8 M multiply-adds per crop."""
    from torch import nn

    def block(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
        return [nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(cout),
                nn.ReLU(inplace=True), nn.MaxPool2d(2)]

    return nn.Sequential(*block(3, 24, 2), *block(24, 48), *block(48, 96), *block(96, 128),
                         nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Dropout(0.2), nn.Linear(128, num_outputs))


def fuse_for_inference(model):
    """An inference copy of an eval-mode ``nn.Sequential``: each Conv2d + BatchNorm2d pair folded
    into one convolution, weights in channels-last layout (the crops arrive as NHWC). Outputs match
    the unfused model to float rounding (softmax differences ~1e-6); ~20 % less CPU per crop."""
    import copy

    import torch
    from torch import nn
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    layers, fused = list(copy.deepcopy(model).eval()), []
    while layers:
        layer = layers.pop(0)
        if isinstance(layer, nn.Conv2d) and layers and isinstance(layers[0], nn.BatchNorm2d):
            layer = fuse_conv_bn_eval(layer, layers.pop(0))
        fused.append(layer)
    return nn.Sequential(*fused).eval().to(memory_format=torch.channels_last)


def input_table(mean, std) -> npt.NDArray[np.float32]:
    """(1, 256, 3) float32: the network input of every uint8 value in each RGB channel,
    ``(value / 255 - mean) / std`` computed with the same float32 torch operations as a whole crop
    batch would be (so a table look-up gives the identical tensor); ``mean`` and ``std`` (1, 3, 1, 1)."""
    import torch

    values = torch.arange(256, dtype=torch.uint8).view(1, 1, 256, 1).expand(1, 3, 256, 1)
    table = (values.float().div_(255.0) - mean) / std  # (1, 3, 256, 1)
    return np.ascontiguousarray(table[0, :, :, 0].T.numpy()).reshape(1, 256, 3)


def normalised_input(crops: npt.NDArray[np.uint8], table: npt.NDArray[np.float32]):
    """(N, 3, size, size) float32 network input (channels-last strides) of (N, size, size, 3) uint8
    crops through ``input_table``: one OpenCV look-up pass instead of torch's convert, scale,
    subtract and divide passes (4.5 -> 1 ms per 64 crops; bit-identical)."""
    import torch

    n, h, w, ch = crops.shape
    x = cv2.LUT(np.ascontiguousarray(crops).reshape(n * h, w, ch), table).reshape(n, h, w, ch)
    return torch.from_numpy(x).permute(0, 3, 1, 2)


class UniformClassifier:
    """No evidence: uniform posteriors."""

    name = "uniform"
    classes: Sequence[str] = KNOWN_CLASSES

    def classify(self, frame: FrameData, observations: Sequence[Observation]) -> npt.NDArray[np.float64]:
        k = len(self.classes) + 1
        return np.full((len(observations), k), 1.0 / k)


class CropCNNClassifier:
    """The project's own crop classifier (see ``fleetmine.mining.train_classifier``)."""

    name = "crop_cnn"

    def __init__(self, weights: str | Path | None = None, *, batch_size: int = 128, top_k: int | None = 100,
                 threads: int | None = 1, fuse: bool = True) -> None:
        import torch

        path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
        data = load_checkpoint(path)
        classes = tuple(data.get("classes", ()))
        if "state_dict" not in data or not classes:
            raise MiningError(f"{str(path)!r} is not a crop_cnn checkpoint (needs 'state_dict' and 'classes').")
        self.classes = classes[:-1]  # the last output is background / unknown
        self.model = build_crop_cnn(len(classes))
        try:
            self.model.load_state_dict(data["state_dict"])
        except RuntimeError as err:
            raise MiningError(f"the checkpoint {str(path)!r} does not match the crop_cnn architecture: {err}") from err
        self.model.eval()
        self.inference = fuse_for_inference(self.model) if fuse else self.model  # ``fuse``: see fuse_for_inference
        self.mean = torch.tensor(data.get("mean", [0.5, 0.5, 0.5]), dtype=torch.float32).view(1, 3, 1, 1)
        self.std = torch.tensor(data.get("std", [0.25, 0.25, 0.25]), dtype=torch.float32).view(1, 3, 1, 1)
        self.input_table = input_table(self.mean, self.std)
        self.batch_size = batch_size
        self.top_k = top_k
        self.threads = threads
        self.accuracy = data.get("accuracy")

    def predict_crops(self, crops: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
        """(N, C) softmax posteriors of (N, 64, 64, 3) uint8 RGB crops."""
        import torch

        if len(crops) == 0:
            return np.zeros((0, len(self.classes) + 1))
        outs = []
        previous = torch.get_num_threads()
        if self.threads is not None:  # small convolutions run fastest on one thread (measured 5x on 2 busy cores)
            torch.set_num_threads(self.threads)
        try:
            with torch.inference_mode():
                for i in range(0, len(crops), self.batch_size):
                    x = normalised_input(crops[i:i + self.batch_size], self.input_table)
                    outs.append(torch.softmax(self.inference(x), dim=1).numpy())
        finally:
            torch.set_num_threads(previous)
        return np.concatenate(outs).astype(np.float64)

    def classify(self, frame: FrameData, observations: Sequence[Observation]) -> npt.NDArray[np.float64]:
        """Posteriors of the ``top_k`` best-scoring observations (all if None); the rest get a
        uniform posterior (no evidence), which keeps the per-frame cost bounded on a CPU."""
        k = len(self.classes) + 1
        out = np.full((len(observations), k), 1.0 / k)
        order = np.argsort([-o.score for o in observations], kind="stable")
        chosen = order if self.top_k is None else order[:self.top_k]
        if len(chosen):
            out[chosen] = self.predict_crops(crop_batch(frame.image, [observations[i].box for i in chosen]))
        return out


def _make_fasterrcnn(weights: str | Path | None = None, **options: Any) -> Classifier:
    from fleetmine.mining.frontend.classify_detector import FasterRCNNClassifier

    if weights is None:
        raise MiningError("the fasterrcnn classifier needs a local checkpoint file (weights=PATH).")
    return FasterRCNNClassifier(weights, **options)


CLASSIFIERS: dict[str, Callable[..., Classifier]] = {
    "crop_cnn": lambda weights=None, **options: CropCNNClassifier(weights, **options),
    "fasterrcnn": _make_fasterrcnn,
    "uniform": lambda weights=None, **options: UniformClassifier(),
}


def make_classifier(name: str = "crop_cnn", weights: str | Path | None = None, **options: Any) -> Classifier:
    """A classifier from the registry; ``weights`` is a local checkpoint file (crop_cnn: packaged default)."""
    if name not in CLASSIFIERS:
        raise MiningError(f"classifier {name!r} is unknown; available: {sorted(CLASSIFIERS)}.")
    return CLASSIFIERS[name](weights, **options)
