"""The shape classes of benchmarks/mining_far_proposal_shapes.py (best proposal against a GT box)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from mining_far_proposal_shapes import box_iou, shape  # noqa: E402

GT = np.array([100.0, 50.0, 110.0, 80.0])  # a far pedestrian: 10 x 30 px


def test_box_iou():
    boxes = np.array([[100, 50, 110, 80], [105, 50, 115, 80], [200, 50, 210, 80]], float)
    np.testing.assert_allclose(box_iou(GT, boxes), [1.0, 150 / 450, 0.0])
    assert len(box_iou(GT, np.zeros((0, 4)))) == 0


@pytest.mark.parametrize(("box", "expected"), [
    (None, "none"),
    ([96, 50, 120, 80], "wide"),     # 2.4 x the width: glued to a neighbour
    ([100, 30, 110, 80], "tall"),
    ([100, 50, 110, 66], "short"),   # the torso only
    ([102, 50, 108, 80], "narrow"),
    ([104, 55, 114, 85], "other"),   # shifted
])
def test_shape(box, expected):
    b = None if box is None else np.array(box, float)
    iou = 0.0 if b is None else float(box_iou(GT, b[None])[0])
    assert shape(GT, b, iou) == expected
