"""Training and evaluation samples: one typed structure whatever the source.

Sources: the synthetic world's ground truth (``synthetic_samples``), mined tracks from a Parquet
collection with the frames of their MCAP (``fleetmine.adaptation.mined``), KITTI tracking /
object labels (``fleetmine.adaptation.kitti``). ``JointSampler`` draws each training image from
one of several datasets with equal probability.

Class names are the detector's (``car``, ``pedestrian``, ``cyclist``); the synthetic world's and the
mining's ``person`` is a pedestrian. Neighbouring classes (van, truck, bus; KITTI ``Van``,
``Person_sitting``, ``DontCare``) and objects too small to matter become ``dontcare`` boxes:
evaluation ignores detections there, training from labels leaves them out (stock labels).
"""

from __future__ import annotations

from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import AdaptationError

__all__ = ["CLASS_ALIASES", "DetectionSample", "JointSampler", "augment", "samples_from_objects", "synthetic_samples",
           "to_target"]

CLASS_ALIASES: Mapping[str, str] = {"car": "car", "person": "pedestrian", "pedestrian": "pedestrian",
                                    "cyclist": "cyclist"}
"""Source class name -> detector class."""
NEIGHBOURS = frozenset({"van", "truck", "bus", "person_sitting", "tram", "misc", "dontcare"})


def _boxes(values: object) -> npt.NDArray[np.float32]:
    return np.asarray(values, np.float32).reshape(-1, 4)


@dataclass(frozen=True, kw_only=True, eq=False)
class DetectionSample:
    """One image with its boxes. Boxes are (x1, y1, x2, y2) in pixels, x2/y2 exclusive.

    Attributes:
        key: where it came from (recording/frame), for messages.
        image: (H, W, 3) uint8 RGB.
        boxes, classes: the objects to detect (detector class names).
        occlusion, truncation: per box, KITTI levels (0..3) and fraction (0..1); 0 when unknown.
        dontcare: boxes evaluation ignores (neighbouring classes, too small, unlabelled regions).
        ignore_boxes: subselection: unknown tracks (and tracks of other known classes).
        neg_mask, far_mask: subselection: (H, W) bool ground/tall-structure and far pixels.
        mined: whether subselection applies (a mined frame) or the labels are ground truth.
    """

    key: str
    image: npt.NDArray[np.uint8]
    boxes: npt.NDArray[np.float32]
    classes: tuple[str, ...]
    occlusion: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    truncation: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    dontcare: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    ignore_boxes: npt.NDArray[np.float32] | None = None
    neg_mask: npt.NDArray[np.bool_] | None = None
    far_mask: npt.NDArray[np.bool_] | None = None
    mined: bool = False

    def __post_init__(self) -> None:
        if self.image.ndim != 3 or self.image.shape[2] != 3:
            raise AdaptationError(f"sample {self.key!r}: the image must be (H, W, 3), not {self.image.shape}.")
        if len(self.boxes) != len(self.classes):
            raise AdaptationError(f"sample {self.key!r}: {len(self.boxes)} boxes but {len(self.classes)} classes.")
        for name in ("neg_mask", "far_mask"):
            mask = getattr(self, name)
            if mask is not None and mask.shape != self.image.shape[:2]:
                raise AdaptationError(f"sample {self.key!r}: {name} is {mask.shape}, the image {self.image.shape[:2]}.")

    @property
    def size(self) -> tuple[int, int]:
        return int(self.image.shape[0]), int(self.image.shape[1])


def _valid(boxes: npt.NDArray[np.float32]) -> npt.NDArray[np.bool_]:
    return (boxes[:, 2] > boxes[:, 0] + 0.5) & (boxes[:, 3] > boxes[:, 1] + 0.5)


def to_target(sample: DetectionSample, classes: Sequence[str] | Mapping[str, int], *, subselect: bool
              ) -> tuple[object, dict[str, object]]:
    """(image tensor (3, H, W) float in [0, 1], torchvision target dict) of a sample; with
    ``subselect`` and a mined sample, the subselection keys are added. ``classes`` are the
    detector's outputs 1..K in order, or a mapping class -> output index (a class-mapped
    checkpoint, e.g. COCO person = 1 -> pedestrian)."""
    import torch

    index = dict(classes) if isinstance(classes, Mapping) else {c: i + 1 for i, c in enumerate(classes)}
    keep = np.array([c in index for c in sample.classes], bool) & _valid(sample.boxes) if len(sample.boxes) else np.zeros(0, bool)
    image = torch.from_numpy(np.ascontiguousarray(sample.image)).permute(2, 0, 1).float().div_(255.0)
    target: dict[str, object] = {
        "boxes": torch.from_numpy(sample.boxes[keep].astype(np.float32)).reshape(-1, 4),
        "labels": torch.tensor([index[c] for c, k in zip(sample.classes, keep) if k], dtype=torch.int64),
    }
    if subselect and sample.mined:
        target["image_size"] = torch.tensor(sample.size)
        if sample.ignore_boxes is not None:
            target["ignore_boxes"] = torch.from_numpy(_boxes(sample.ignore_boxes))
        for name in ("neg_mask", "far_mask"):
            mask = getattr(sample, name)
            if mask is not None:
                target[name] = torch.from_numpy(np.ascontiguousarray(mask))
    return image, target


def _flip_boxes(boxes: npt.NDArray[np.float32] | None, width: int) -> npt.NDArray[np.float32] | None:
    if boxes is None:
        return None
    b = _boxes(boxes).copy()
    b[:, [0, 2]] = width - b[:, [2, 0]]
    return b


def augment(sample: DetectionSample, rng: np.random.Generator, *, flip: bool = True,
            gamma_range: tuple[float, float] = (0.7, 1.4)) -> DetectionSample:
    """Horizontal flip (p = 0.5; boxes and masks flipped too) and a random gamma curve."""
    image, s = sample.image, sample
    if flip and rng.random() < 0.5:
        w = sample.size[1]
        s = replace(s, image=image[:, ::-1], boxes=_flip_boxes(s.boxes, w), dontcare=_flip_boxes(s.dontcare, w),
                    ignore_boxes=_flip_boxes(s.ignore_boxes, w),
                    neg_mask=None if s.neg_mask is None else s.neg_mask[:, ::-1],
                    far_mask=None if s.far_mask is None else s.far_mask[:, ::-1])
        image = s.image
    if gamma_range[1] > gamma_range[0]:
        gamma = float(np.exp(rng.uniform(np.log(gamma_range[0]), np.log(gamma_range[1]))))
        lut = np.clip(255.0 * (np.arange(256) / 255.0) ** gamma + 0.5, 0, 255).astype(np.uint8)
        image = lut[image]
    return replace(s, image=np.ascontiguousarray(image))


def split_objects(names: Sequence[str], boxes: npt.NDArray[np.float32], heights_ok: npt.NDArray[np.bool_],
                  extra_classes: Collection[str] = ()) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """(keep as a detector object, make dontcare) masks for source classes ``names``
    (``extra_classes``: further source classes kept under their own name, e.g. new categories)."""
    ours = np.array([CLASS_ALIASES.get(n.lower()) is not None or n in extra_classes for n in names], bool)
    near = np.array([n.lower() in NEIGHBOURS for n in names], bool)
    keep = ours & heights_ok
    return keep, (ours & ~heights_ok) | near


def detector_class(name: str, extra_classes: Collection[str] = ()) -> str | None:
    """The detector class of a source class name (None: not one of ours)."""
    return name if name in extra_classes else CLASS_ALIASES.get(name.lower())


def samples_from_objects(key: str, image: npt.NDArray[np.uint8], objects: Sequence[object], *,
                         min_height_px: float = 6.0, extra_classes: Collection[str] = ()) -> DetectionSample:
    """A labelled sample from ``fleetmine.samples`` GTObjects (inclusive boxes): known car / person
    / cyclist are the objects; van, truck, bus and objects shorter than ``min_height_px`` are
    dontcare; unknown classes are background, as in a labelled set, except those named in
    ``extra_classes`` (e.g. ``traffic_cone`` for a new-category detector), kept under their name."""
    known = [o for o in objects if o.known or o.cls in extra_classes]  # type: ignore[attr-defined]
    boxes = _boxes([(o.box2d[0], o.box2d[1], o.box2d[2] + 1, o.box2d[3] + 1) for o in known])  # type: ignore[attr-defined]
    names = [o.cls for o in known]  # type: ignore[attr-defined]
    keep, dc = split_objects(names, boxes, (boxes[:, 3] - boxes[:, 1]) >= min_height_px, extra_classes)
    return DetectionSample(
        key=key, image=image, boxes=boxes[keep],
        classes=tuple(detector_class(n, extra_classes) for n, k in zip(names, keep) if k),  # type: ignore[misc]
        occlusion=np.array([o.occlusion for o, k in zip(known, keep) if k], np.int64),  # type: ignore[attr-defined]
        truncation=np.array([o.truncation for o, k in zip(known, keep) if k], np.float32),  # type: ignore[attr-defined]
        dontcare=boxes[dc])


def synthetic_samples(drive: object, *, start: int = 0, stop: int | None = None, step: int = 1,
                      min_height_px: float = 6.0, extra_classes: Collection[str] = ()) -> list[DetectionSample]:
    """Ground-truth samples of a ``fleetmine.samples`` drive (frames [start, stop) every ``step``),
    see ``samples_from_objects``."""
    stop = len(drive) if stop is None else min(stop, len(drive))  # type: ignore[arg-type]
    out = []
    for index in range(start, stop, step):
        frame = drive.frame(index)  # type: ignore[attr-defined]
        out.append(samples_from_objects(f"seed{drive.seed}/{index}", frame.left, frame.objects,  # type: ignore[attr-defined]
                                        min_height_px=min_height_px, extra_classes=extra_classes))
    return out


class JointSampler:
    """Each step draws one sample: a dataset with equal probability, then a sample of it uniformly."""

    def __init__(self, datasets: Sequence[Sequence[DetectionSample]], seed: int = 0) -> None:
        sets = [d for d in datasets if len(d)]
        if not sets:
            raise AdaptationError("the training set is empty: every dataset given has no samples.")
        self.datasets = sets
        self.rng = np.random.default_rng(seed)

    def state(self) -> Mapping[str, object]:
        return self.rng.bit_generator.state

    def restore(self, state: Mapping[str, object]) -> None:
        self.rng.bit_generator.state = dict(state)

    def __iter__(self) -> Iterator[DetectionSample]:
        while True:
            data = self.datasets[int(self.rng.integers(len(self.datasets)))]
            yield data[int(self.rng.integers(len(data)))]
