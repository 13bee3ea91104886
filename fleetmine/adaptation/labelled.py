"""Labelled evaluation / training sets read from disk.

* ``ground_truth_samples``: a unified MCAP recording + the synthetic world's ground-truth folder
  (``fleetmine samples make`` / ``write_ground_truth``), paired by timestamp;
* ``kitti_samples``: KITTI tracking (``image_02/SSSS/*.png`` + ``label_02/SSSS.txt``) or object
  (``image_2/*.png`` + ``label_2/*.txt``) layouts. Car / Pedestrian / Cyclist are objects; Van,
  Person_sitting, Truck, Tram, Misc and DontCare boxes are dontcare. The tracking labels give
  truncation as a level (0 / 1 / 2), read as the fractions 0, 0.3, 1.0.
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from fleetmine.adaptation.data import CLASS_ALIASES, NEIGHBOURS, DetectionSample, samples_from_objects
from fleetmine.core.errors import AdaptationError

__all__ = ["ground_truth_samples", "kitti_samples", "parse_kitti_labels"]

_LEVEL_TRUNCATION = {0: 0.0, 1: 0.3, 2: 1.0}


def ground_truth_samples(recording: str | os.PathLike[str], gt_dir: str | os.PathLike[str], *, camera: str = "cam_left",
                         step: int = 1) -> list[DetectionSample]:
    """Samples of the recording's ``camera`` images that have ground truth in ``gt_dir``."""
    from fleetmine.core.mcapio import RecordingReader
    from fleetmine.core.groundtruth import load_ground_truth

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
            out.append(samples_from_objects(f"{Path(recording).name}/{index}", rgb, gt.objects[index]))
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


def _sample(key: str, image: np.ndarray, labels: list[tuple[str, tuple[float, ...], int, float]]) -> DetectionSample:
    boxes, classes, occ, trunc, dontcare = [], [], [], [], []
    for kind, box, o, t in labels:
        name = CLASS_ALIASES.get(kind.lower())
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


def kitti_samples(root: str | os.PathLike[str]) -> list[DetectionSample]:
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
                out.append(_sample(f"{label_file.stem}/{png.stem}", image[:, :, ::-1].copy(), labels.get(int(png.stem), [])))
    elif (root / "label_2").is_dir():
        for label_file in sorted((root / "label_2").glob("*.txt")):
            png = root / "image_2" / f"{label_file.stem}.png"
            image = cv2.imread(str(png), cv2.IMREAD_COLOR)
            if image is None:
                raise AdaptationError(f"{str(png)!r} is missing or does not decode.")
            out.append(_sample(label_file.stem, image[:, :, ::-1].copy(), parse_kitti_labels(label_file, tracking=False)[0]))
    else:
        raise AdaptationError(f"{str(root)!r} has neither label_02/ (tracking) nor label_2/ (object) labels.")
    if not out:
        raise AdaptationError(f"no labelled image found under {str(root)!r}.")
    return out
