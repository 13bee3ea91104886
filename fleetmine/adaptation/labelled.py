"""Labelled evaluation / training sets read from disk.

* ``ground_truth_samples``: a unified MCAP recording + the synthetic world's ground-truth folder
  (``fleetmine samples make`` / ``write_ground_truth``), paired by timestamp;
* ``kitti_samples``: KITTI tracking (``image_02/SSSS/*.png`` + ``label_02/SSSS.txt``) or object
  (``image_2/*.png`` + ``label_2/*.txt``) layouts. Car / Pedestrian / Cyclist are objects; Van,
  Person_sitting, Truck, Tram, Misc and DontCare boxes are dontcare. The tracking labels give
  truncation as a level (0 / 1 / 2), read as the fractions 0, 0.3, 1.0;
* ``coco_samples``: a COCO-format annotation file (``images``, ``annotations``, ``categories``)
  and its image folder, with a class map from COCO category names to detector classes.

``extra_classes`` keeps further source classes as objects under their own name (the classes of
a new-category detector, e.g. ``traffic_cone``).
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Collection, Mapping
from pathlib import Path

import numpy as np

from fleetmine.adaptation.data import (
    NEIGHBOURS,
    DetectionSample,
    detector_class,
    samples_from_objects,
)
from fleetmine.core.errors import AdaptationError
from fleetmine.core.jsonfile import read_json_object

__all__ = ["COCO_CLASS_MAP", "coco_samples", "ground_truth_samples", "kitti_samples", "parse_kitti_labels"]

_LEVEL_TRUNCATION = {0: 0.0, 1: 0.3, 2: 1.0}


def ground_truth_samples(recording: str | os.PathLike[str], gt_dir: str | os.PathLike[str], *, camera: str = "cam_left",
                         step: int = 1, extra_classes: Collection[str] = ()) -> list[DetectionSample]:
    """Samples of the recording's ``camera`` images that have ground truth in ``gt_dir``."""
    from fleetmine.core.groundtruth import load_ground_truth
    from fleetmine.core.mcapio import RecordingReader

    gt = load_ground_truth(gt_dir)
    by_time = {t: i for i, t in enumerate(gt.timestamps_ns)}
    out = []
    with RecordingReader(recording) as reader:
        for image in reader.images(camera):
            index = by_time.get(image.log_time_ns)
            if index is None or index % step:
                continue
            array = image.to_array()
            rgb = np.repeat(array[:, :, None], 3, axis=2) if array.ndim == 2 else np.ascontiguousarray(array[:, :, :3])
            out.append(samples_from_objects(f"{Path(recording).name}/{index}", rgb, gt.objects[index],
                                            extra_classes=extra_classes))
    if not out:
        raise AdaptationError(f"no image of {str(recording)!r} ({camera}) has ground truth in {str(gt_dir)!r}.")
    return out


def parse_kitti_labels(path: str | os.PathLike[str], *, tracking: bool) -> dict[int, list[tuple[str, tuple[float, ...], int, float]]]:
    """frame -> [(type, (x1, y1, x2, y2), occlusion, truncation)] of a KITTI label file (object
    labels: one file = frame 0)."""
    out: dict[int, list[tuple[str, tuple[float, ...], int, float]]] = defaultdict(list)
    for number, line in enumerate(Path(path).read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        try:
            frame, rest = (int(parts[0]), parts[2:]) if tracking else (0, parts)
            kind, trunc, occ = rest[0], float(rest[1]), int(float(rest[2]))
            box = tuple(float(v) for v in rest[4:8])
        except (ValueError, IndexError) as err:
            raise AdaptationError(f"{str(path)!r} line {number} is not a KITTI {'tracking' if tracking else 'object'} "
                                  f"label: {line[:60]!r}") from err
        if tracking:
            trunc = _LEVEL_TRUNCATION.get(int(trunc), 1.0)
        out[frame].append((kind, box, max(occ, 0), max(trunc, 0.0)))
    return out


def _sample(key: str, image: np.ndarray, labels: list[tuple[str, tuple[float, ...], int, float]],
            extra_classes: Collection[str] = ()) -> DetectionSample:
    boxes, classes, occ, trunc, dontcare = [], [], [], [], []
    for kind, box, o, t in labels:
        name = detector_class(kind, extra_classes)
        if name is not None:
            boxes.append(box)
            classes.append(name)
            occ.append(o)
            trunc.append(t)
        elif kind.lower() in NEIGHBOURS:
            dontcare.append(box)
    return DetectionSample(key=key, image=image, boxes=np.array(boxes, np.float32).reshape(-1, 4), classes=tuple(classes),
                           occlusion=np.array(occ, np.int64), truncation=np.array(trunc, np.float32),
                           dontcare=np.array(dontcare, np.float32).reshape(-1, 4))


def kitti_samples(root: str | os.PathLike[str], *, extra_classes: Collection[str] = ()) -> list[DetectionSample]:
    """Every labelled image under a KITTI tracking or object ``root`` (``training/`` or its parent)."""
    import cv2

    root = Path(root)
    if (root / "training").is_dir():
        root = root / "training"
    out = []
    if (root / "label_02").is_dir():
        for label_file in sorted((root / "label_02").glob("*.txt")):
            labels = parse_kitti_labels(label_file, tracking=True)
            for png in sorted((root / "image_02" / label_file.stem).glob("*.png")):
                image = cv2.imread(str(png), cv2.IMREAD_COLOR)
                if image is None:
                    raise AdaptationError(f"{str(png)!r} does not decode as an image.")
                out.append(_sample(f"{label_file.stem}/{png.stem}", image[:, :, ::-1].copy(), labels.get(int(png.stem), []),
                                   extra_classes))
    elif (root / "label_2").is_dir():
        for label_file in sorted((root / "label_2").glob("*.txt")):
            png = root / "image_2" / f"{label_file.stem}.png"
            image = cv2.imread(str(png), cv2.IMREAD_COLOR)
            if image is None:
                raise AdaptationError(f"{str(png)!r} is missing or does not decode.")
            out.append(_sample(label_file.stem, image[:, :, ::-1].copy(), parse_kitti_labels(label_file, tracking=False)[0],
                               extra_classes))
    else:
        raise AdaptationError(f"{str(root)!r} has neither label_02/ (tracking) nor label_2/ (object) labels.")
    if not out:
        raise AdaptationError(f"no labelled image found under {str(root)!r}.")
    return out


COCO_CLASS_MAP: Mapping[str, str] = {"person": "pedestrian", "car": "car", "bicycle": "cyclist",
                                     "pedestrian": "pedestrian", "cyclist": "cyclist"}
"""COCO category name -> detector class (the paper's reuse of COCO; bicycle boxes as cyclists)."""
_COCO_NEIGHBOURS = frozenset({"truck", "bus", "motorcycle", "train", *NEIGHBOURS})


def _coco_json(path: Path) -> dict:
    data = read_json_object(path, AdaptationError, "a COCO annotation file")
    if not all(isinstance(data.get(k), list) for k in ("images", "annotations", "categories")):
        raise AdaptationError(f"{str(path)!r} is not a COCO annotation file: it needs lists 'images', 'annotations' "
                              "and 'categories'.")
    return data


def _coco_boxes(path: Path, data: dict, images: Mapping[int, dict], names: Mapping[int, str]
                ) -> dict[int, list[tuple[str, tuple[float, ...], bool]]]:
    """image id -> [(category name, (x1, y1, x2, y2), iscrowd)]."""
    out: dict[int, list[tuple[str, tuple[float, ...], bool]]] = defaultdict(list)
    for number, ann in enumerate(data["annotations"]):
        try:
            image_id, cat, (x, y, w, h) = int(ann["image_id"]), int(ann["category_id"]), (float(v) for v in ann["bbox"])
        except (KeyError, TypeError, ValueError) as err:
            raise AdaptationError(f"{str(path)!r} annotation {number} needs image_id, category_id and bbox [x, y, w, "
                                  f"h]: {err}") from err
        if image_id not in images:
            raise AdaptationError(f"{str(path)!r} annotation {number} refers to image {image_id}, which is not listed.")
        if cat not in names:
            raise AdaptationError(f"{str(path)!r} annotation {number} has category {cat}, which is not listed.")
        if w < 0 or h < 0:
            raise AdaptationError(f"{str(path)!r} annotation {number} has a negative box size {[x, y, w, h]}.")
        out[image_id].append((names[cat], (x, y, x + w, y + h), bool(ann.get("iscrowd", 0))))
    return out


def coco_samples(annotations: str | os.PathLike[str], images: str | os.PathLike[str] | None = None, *,
                 class_map: Mapping[str, str] | None = None, extra_classes: Collection[str] = ()
                 ) -> list[DetectionSample]:
    """Every image of a COCO-format annotation file as a labelled sample.

    ``images``: the folder ``file_name`` is relative to (default: the annotation file's folder).
    ``class_map``: COCO category name -> detector class (default ``COCO_CLASS_MAP``); categories
    of ``extra_classes`` keep their name. Crowd boxes of mapped classes and boxes of neighbouring
    categories (truck, bus, motorcycle, train, van, ...) are dontcare; other categories are
    background. Boxes are COCO ``[x, y, w, h]`` -> (x, y, x + w, y + h).
    """
    import cv2

    path = Path(annotations)
    root = path.parent if images is None else Path(images)
    data = _coco_json(path)
    mapping = dict(COCO_CLASS_MAP if class_map is None else class_map) | {c: c for c in extra_classes}
    try:
        names = {int(c["id"]): str(c["name"]) for c in data["categories"]}
        listed = {int(im["id"]): im for im in data["images"]}
        files = {i: str(im["file_name"]) for i, im in listed.items()}
    except (KeyError, TypeError, ValueError) as err:
        raise AdaptationError(f"{str(path)!r}: every category needs id and name, every image id and file_name ({err}).") from err
    by_image = _coco_boxes(path, data, listed, names)
    out = []
    for image_id in sorted(listed):
        file = root / files[image_id]
        image = cv2.imread(str(file), cv2.IMREAD_COLOR)
        if image is None:
            raise AdaptationError(f"{str(path)!r} image {image_id}: {str(file)!r} is missing or does not decode.")
        boxes, classes, dontcare = [], [], []
        for name, box, crowd in by_image.get(image_id, []):
            cls = mapping.get(name)
            if cls is not None and not crowd:
                boxes.append(box)
                classes.append(cls)
            elif cls is not None or name.lower() in _COCO_NEIGHBOURS:
                dontcare.append(box)
        out.append(DetectionSample(key=f"{path.name}/{files[image_id]}", image=image[:, :, ::-1].copy(),
                                   boxes=np.array(boxes, np.float32).reshape(-1, 4), classes=tuple(classes),
                                   dontcare=np.array(dontcare, np.float32).reshape(-1, 4)))
    if not out:
        raise AdaptationError(f"the COCO annotation file {str(path)!r} lists no image.")
    return out
