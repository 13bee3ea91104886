"""Pictures of detections: boxes and ``class score`` drawn on an image (README figures, checks).

Detections are drawn in a colour per class; ground-truth boxes, when given, as thin white boxes
underneath, so a reader sees hits, misses and false alarms in one picture.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.adaptation.data import DetectionSample
from fleetmine.adaptation.engine import Detections
from fleetmine.core.atomic import replaced_when_done

__all__ = ["draw_detections", "save_png"]

_PALETTE = ((255, 80, 40), (40, 200, 255), (255, 220, 0), (120, 255, 90), (255, 60, 200), (180, 120, 255))


def _colour(cls: str, classes: Sequence[str]) -> tuple[int, int, int]:
    return _PALETTE[classes.index(cls) % len(_PALETTE)] if cls in classes else (200, 200, 200)


def draw_detections(image: npt.NDArray[np.uint8], detections: Detections, *, classes: Sequence[str],
                    truth: DetectionSample | None = None, threshold: float = 0.5, scale: int = 1
                    ) -> npt.NDArray[np.uint8]:
    """An RGB copy of ``image`` (enlarged ``scale`` times) with the detections above ``threshold``
    and, given ``truth``, its ground-truth boxes (white) drawn."""
    import cv2

    out = np.ascontiguousarray(image[:, :, :3])
    if scale > 1:
        out = cv2.resize(out, (out.shape[1] * scale, out.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    bgr = np.ascontiguousarray(out[:, :, ::-1])
    if truth is not None:
        for box in truth.boxes:
            x1, y1, x2, y2 = (int(round(v * scale)) for v in box)
            cv2.rectangle(bgr, (x1, y1), (x2 - 1, y2 - 1), (255, 255, 255), 1)
    for box, score, cls in zip(detections.boxes, detections.scores, detections.classes):
        if score < threshold:
            continue
        x1, y1, x2, y2 = (int(round(v * scale)) for v in box)
        r, g, b = _colour(cls, list(classes))
        cv2.rectangle(bgr, (x1, y1), (x2 - 1, y2 - 1), (b, g, r), 2)
        cv2.putText(bgr, f"{cls} {score:.2f}", (x1, max(y1 - 3, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (b, g, r), 1,
                    cv2.LINE_AA)
    return np.ascontiguousarray(bgr[:, :, ::-1])


def save_png(path: str | os.PathLike[str], rgb: npt.NDArray[np.uint8]) -> Path:
    """Write an RGB image as PNG (temp name, then renamed)."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, data = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise OSError(f"could not encode {str(path)!r} as PNG")
    with replaced_when_done(path) as tmp:
        Path(tmp).write_bytes(data.tobytes())
    return path
