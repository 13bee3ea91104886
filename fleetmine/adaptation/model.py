"""The detector: a torchvision Faster R-CNN with a small backbone of fleetmine's own (default) or a
standard torchvision backbone, saved and loaded as a local checkpoint with its class map.

The project trains its own source detector on CPU, where MobileNetV3-FPN from scratch does not
learn in minutes (research/discovery.md 4.2), so the default ``tiny`` architecture is six
conv-BN-ReLU layers to stride 8 (~2 M parameters with the box head). The standard torchvision
architectures of ``fleetmine.mining.frontend.torchvision_models`` stay selectable for users with their own
checkpoints; they are always built with ``weights=None, weights_backbone=None`` (no downloads).

Checkpoint format (a ``torch.save`` dict, also readable by ``fleetmine.mining``'s Faster R-CNN
classifier): ``model`` (state dict), ``categories`` (output names, index 0 = ``__background__``),
``arch``, ``options`` (builder keyword arguments), ``fleetmine`` = ``"detector"``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fleetmine.core.atomic import replaced_when_done
from fleetmine.core.errors import AdaptationError
from fleetmine.mining.frontend.checkpoints import read_checkpoint
from fleetmine.mining.frontend.torchvision_models import DETECTION_ARCHS

__all__ = ["ARCHS", "COCO_TO_CLASSES", "DEFAULT_CLASSES", "Detector", "build_detector", "load_detector",
           "save_detector"]

DEFAULT_CLASSES = ("car", "pedestrian", "cyclist")
"""The known classes the project's detectors output (KITTI's evaluated classes)."""
COCO_TO_CLASSES: Mapping[str, str] = {"car": "car", "person": "pedestrian", "bicycle": "cyclist"}
"""The paper's reuse of a COCO detector: COCO output name -> fleetmine class."""
ARCHS = ("tiny", *sorted(a for a in DETECTION_ARCHS if a.startswith("fasterrcnn")))
BACKGROUND = "__background__"


@dataclass(frozen=True, kw_only=True, eq=False)
class Detector:
    """A Faster R-CNN with the meaning of its outputs.

    Attributes:
        model: the ``torchvision.models.detection.FasterRCNN`` module.
        arch: ``tiny`` or a torchvision builder name; options: its builder keyword arguments.
        categories: name of every classifier output, index 0 = background.
        class_of_output: fleetmine class of every output index (None = not one of ours).
    """

    model: Any
    arch: str
    categories: tuple[str, ...]
    class_of_output: tuple[str | None, ...]
    options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def classes(self) -> tuple[str, ...]:
        """The fleetmine classes the detector outputs, in output order."""
        return tuple(c for c in self.class_of_output if c is not None)


def _tiny_backbone(channels: int = 128) -> Any:
    from torch import nn

    def block(cin: int, cout: int, stride: int) -> list[nn.Module]:
        return [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]

    layers = [*block(3, 32, 2), *block(32, 32, 1), *block(32, 64, 2), *block(64, 64, 1),
              *block(64, channels, 2), *block(channels, channels, 1)]
    body = nn.Sequential(*layers)
    body.out_channels = channels  # type: ignore[assignment]
    return body


def _tiny(num_classes: int, *, anchor_sizes: Sequence[int] = (8, 16, 32, 64),
          aspect_ratios: Sequence[float] = (0.5, 1.0, 2.0, 3.0), **options: Any) -> Any:
    from torchvision.models.detection import FasterRCNN
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
    from torchvision.ops import MultiScaleRoIAlign

    backbone = _tiny_backbone()
    anchors = AnchorGenerator((tuple(anchor_sizes),), (tuple(aspect_ratios),))
    roi_pool = MultiScaleRoIAlign(["0"], 7, 2)
    head = TwoMLPHead(backbone.out_channels * 49, 256)
    return FasterRCNN(backbone, num_classes=None, rpn_anchor_generator=anchors, box_roi_pool=roi_pool,
                      box_head=head, box_predictor=FastRCNNPredictor(256, num_classes), **options)


def _default_options(arch: str) -> dict[str, Any]:
    # the paper's RPN positive rule is IoU > 0.5 (torchvision's default is 0.7); images keep their
    # size (the synthetic small KITTI camera is 414 x 125; larger images are scaled down to it)
    options: dict[str, Any] = {"rpn_fg_iou_thresh": 0.5, "rpn_bg_iou_thresh": 0.3}
    if arch == "tiny":
        options |= {"min_size": 125, "max_size": 414, "rpn_batch_size_per_image": 256,
                    "box_batch_size_per_image": 128, "box_detections_per_img": 100, "box_score_thresh": 0.01,
                    "rpn_pre_nms_top_n_train": 1000, "rpn_post_nms_top_n_train": 500,
                    "rpn_pre_nms_top_n_test": 500, "rpn_post_nms_top_n_test": 300}
    return options


def build_detector(classes: Sequence[str] = DEFAULT_CLASSES, *, arch: str = "tiny", seed: int | None = 0,
                   **options: Any) -> Detector:
    """A freshly initialised detector with one output per class (+ background)."""
    import torch
    import torchvision.models.detection as det

    if arch not in ARCHS:
        raise AdaptationError(f"detector architecture {arch!r} is unknown; use one of {', '.join(ARCHS)}.")
    if not classes or len(set(classes)) != len(classes):
        raise AdaptationError(f"a detector needs distinct class names, not {list(classes)!r}.")
    options = _default_options(arch) | options
    if seed is not None:
        torch.manual_seed(seed)
    num_classes = len(classes) + 1
    if arch == "tiny":
        model = _tiny(num_classes, **options)
    else:
        model = getattr(det, arch)(weights=None, weights_backbone=None, num_classes=num_classes, **options)
    categories = (BACKGROUND, *classes)
    return Detector(model=model, arch=arch, categories=categories, class_of_output=(None, *classes),
                    options=options)


def save_detector(detector: Detector, path: str | os.PathLike[str], **extra: Any) -> Path:
    """Write the detector checkpoint to ``path`` (temp name, then renamed)."""
    import torch

    path = Path(path)
    data = {"fleetmine": "detector", "arch": detector.arch, "options": dict(detector.options),
            "categories": list(detector.categories), "model": detector.model.state_dict(), **extra}
    with replaced_when_done(path) as tmp:
        torch.save(data, tmp)
    return path


def _read(path: Path) -> Mapping[str, Any]:
    return read_checkpoint(path, error=AdaptationError, what="detector checkpoint", missing=FileNotFoundError)


def _state_and_categories(data: Mapping[str, Any], path: Path) -> tuple[Mapping[str, Any], tuple[str, ...]]:
    state = data.get("model", data.get("state_dict", data))
    key = "roi_heads.box_predictor.cls_score.weight"
    if not isinstance(state, Mapping) or key not in state:
        raise AdaptationError(f"the checkpoint {str(path)!r} holds no Faster R-CNN box head ({key!r} is missing).")
    outputs = int(state[key].shape[0])
    categories = tuple(data.get("categories") or ())
    if not categories and outputs == 91:
        from torchvision.models.detection import (
            FasterRCNN_ResNet50_FPN_Weights,  # names only, no download
        )

        categories = tuple(FasterRCNN_ResNet50_FPN_Weights.COCO_V1.meta["categories"])
    if len(categories) != outputs:
        raise AdaptationError(f"the checkpoint {str(path)!r} has {outputs} classifier outputs but names "
                              f"{len(categories)} categories; save it with a 'categories' list of {outputs} names.")
    return state, categories


def load_detector(path: str | os.PathLike[str], *, class_map: Mapping[str, str] | None = None,
                  arch: str | None = None, require: Sequence[str] = (), **options: Any) -> Detector:
    """A detector from a local checkpoint.

    Args:
        class_map: checkpoint category -> fleetmine class (e.g. ``COCO_TO_CLASSES``); categories
            not in it are kept only when they already are fleetmine class names (identity).
        arch: the architecture when the checkpoint does not name it (plain torchvision state dicts).
        require: classes the caller needs; a checkpoint without an output for one of them raises.
    Raises AdaptationError when the head, the class map or the architecture do not fit.
    """
    path = Path(path)
    data = _read(path)
    state, categories = _state_and_categories(data, path)
    arch = str(data.get("arch") or arch or "")
    if not arch:
        raise AdaptationError(f"the checkpoint {str(path)!r} does not name its architecture; pass arch=.")
    saved = dict(data.get("options") or {})
    names = [c for c in categories[1:]]
    detector = build_detector(names if len(set(names)) == len(names) else [f"out{i}" for i in range(len(names))],
                              arch=arch, seed=None, **(saved | options))
    try:
        detector.model.load_state_dict(state)
    except RuntimeError as err:
        raise AdaptationError(f"the checkpoint {str(path)!r} does not fit the {arch} detector with "
                              f"{len(categories)} outputs: {str(err).splitlines()[0]}") from err
    mapping = dict(class_map or {})
    own = set(DEFAULT_CLASSES) | set(mapping.values()) | set(require)
    class_of = tuple(None if i == 0 else mapping.get(name, name if (class_map is None or name in own) else None)
                     for i, name in enumerate(categories))
    missing = [c for c in require if c not in class_of]
    if missing:
        raise AdaptationError(f"the checkpoint {str(path)!r} has no output for {missing} (its categories: "
                              f"{list(categories[1:])}); give a class map that names them.")
    if class_map is not None and not any(class_of):
        raise AdaptationError(f"the class map {mapping!r} names none of the categories of {str(path)!r}.")
    detector.model.eval()
    return Detector(model=detector.model, arch=arch, categories=categories, class_of_output=class_of,
                    options=detector.options)
