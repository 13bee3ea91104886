"""COCO-format labelled sets: a hand-made annotation file with two PNGs, read with a class map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fleetmine.core.errors import AdaptationError


def _write_set(root: Path) -> Path:
    import cv2

    (root / "img").mkdir(parents=True)
    a = np.zeros((40, 60, 3), np.uint8)
    a[:, :, 2] = 200  # BGR on disk: red in RGB
    cv2.imwrite(str(root / "img" / "a.png"), a)
    cv2.imwrite(str(root / "img" / "b.png"), np.full((30, 50, 3), 90, np.uint8))
    data = {
        "images": [{"id": 7, "file_name": "a.png", "width": 60, "height": 40},
                   {"id": 9, "file_name": "b.png", "width": 50, "height": 30}],
        "categories": [{"id": 1, "name": "person"}, {"id": 3, "name": "car"}, {"id": 8, "name": "truck"},
                       {"id": 44, "name": "bottle"}, {"id": 90, "name": "traffic_cone"}],
        "annotations": [
            {"id": 1, "image_id": 7, "category_id": 1, "bbox": [10, 5, 8, 20], "iscrowd": 0},
            {"id": 2, "image_id": 7, "category_id": 3, "bbox": [30, 10, 20, 12], "iscrowd": 0},
            {"id": 3, "image_id": 7, "category_id": 3, "bbox": [0, 0, 6, 6], "iscrowd": 1},   # crowd: dontcare
            {"id": 4, "image_id": 7, "category_id": 8, "bbox": [40, 20, 10, 10]},              # truck: dontcare
            {"id": 5, "image_id": 7, "category_id": 44, "bbox": [2, 30, 3, 5]},               # bottle: background
            {"id": 6, "image_id": 9, "category_id": 90, "bbox": [20.5, 4, 5, 9.5]},
        ],
    }
    path = root / "annotations.json"
    path.write_text(json.dumps(data))
    return path


def test_coco_boxes_classes_and_dontcare(tmp_path: Path) -> None:
    from fleetmine.adaptation.labelled import coco_samples

    ann = _write_set(tmp_path)
    a, b = coco_samples(ann, tmp_path / "img")
    assert a.key.endswith("a.png") and a.size == (40, 60) and tuple(a.image[0, 0]) == (200, 0, 0)
    assert a.classes == ("pedestrian", "car")
    np.testing.assert_allclose(a.boxes, [[10, 5, 18, 25], [30, 10, 50, 22]])
    np.testing.assert_allclose(a.dontcare, [[0, 0, 6, 6], [40, 20, 50, 30]])
    assert b.classes == () and b.boxes.shape == (0, 4)  # traffic_cone is not asked for: background
    _, b2 = coco_samples(ann, tmp_path / "img", extra_classes=["traffic_cone"])
    assert b2.classes == ("traffic_cone",)
    np.testing.assert_allclose(b2.boxes, [[20.5, 4, 25.5, 13.5]])
    only_cars = coco_samples(ann, tmp_path / "img", class_map={"car": "car"})[0]
    assert only_cars.classes == ("car",) and len(only_cars.dontcare) == 2  # the person is background now


def test_coco_through_the_data_spec_and_eval_cli(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fleetmine.adaptation.adapt import load_data_spec
    from fleetmine.adaptation.model import build_detector, save_detector
    from fleetmine.cli import app

    ann = _write_set(tmp_path)
    (tmp_path / "img" / "annotations.json").write_text(ann.read_text())
    assert [s.classes for s in load_data_spec(f"{ann}:{tmp_path / 'img'}")] == [("pedestrian", "car"), ()]
    assert len(load_data_spec(str(tmp_path / "img" / "annotations.json"))) == 2  # images beside the file
    weights = save_detector(build_detector(seed=0), tmp_path / "d.pt")
    res = CliRunner().invoke(app, ["eval", "detection", f"{ann}:{tmp_path / 'img'}", "--weights", str(weights),
                                   "--json", str(tmp_path / "e.json")])
    assert res.exit_code == 0, res.output
    figures = json.loads((tmp_path / "e.json").read_text())
    assert figures["images"] == 2 and set(figures["ap"]) == {"car", "pedestrian", "cyclist"}
    assert figures["ap"]["cyclist"] is None  # no cyclist in the set


def test_coco_bad_files_say_what_and_where(tmp_path: Path) -> None:
    from fleetmine.adaptation.labelled import coco_samples

    ann = _write_set(tmp_path)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(AdaptationError, match="junk.json.*does not read as JSON"):
        coco_samples(tmp_path / "junk.json")
    (tmp_path / "shape.json").write_text(json.dumps({"images": []}))
    with pytest.raises(AdaptationError, match="needs lists"):
        coco_samples(tmp_path / "shape.json")
    data = json.loads(ann.read_text())
    data["annotations"].append({"image_id": 5, "category_id": 1, "bbox": [0, 0, 1, 1]})
    (tmp_path / "orphan.json").write_text(json.dumps(data))
    with pytest.raises(AdaptationError, match="annotation 6 refers to image 5"):
        coco_samples(tmp_path / "orphan.json", tmp_path / "img")
    with pytest.raises(AdaptationError, match="b.png.*missing"):
        (tmp_path / "img" / "b.png").unlink()
        coco_samples(ann, tmp_path / "img")
