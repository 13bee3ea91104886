"""``fleetmine detect``: a detector run over a recording's camera, written as a Foxglove sidecar.

``<recording>.detections.mcap`` holds ``/<cam>/detections`` (``foxglove.ImageAnnotations``: one box
(LINE_LOOP) and a ``class score`` text per detection, one colour per class) at every image's log
time, next to the recording on one Foxglove timeline, like the mining's tracks sidecar.
"""

from __future__ import annotations

import colorsys
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fleetmine import __version__
from fleetmine.adaptation.engine import Detections, detect
from fleetmine.adaptation.model import Detector
from fleetmine.core.errors import AdaptationError, ContractError

__all__ = ["DETECTIONS_METADATA", "DetectResult", "detections_topic", "write_detections"]

DETECTIONS_METADATA = "fleetmine.detections"


def detections_topic(camera: str) -> str:
    return f"/{camera}/detections"


@dataclass(frozen=True, kw_only=True)
class DetectResult:
    sidecar: Path
    frames: int
    detections: int


def _colour(name: str, classes: tuple[str, ...]) -> tuple[float, float, float]:
    hue = ((classes.index(name) if name in classes else len(classes)) * 0.618033988749895) % 1.0
    return colorsys.hsv_to_rgb(hue, 0.85, 1.0)


def annotations(det: Detections, timestamp_ns: int, classes: tuple[str, ...]):
    """The ``foxglove.ImageAnnotations`` message of one image's detections."""
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

    msg = ImageAnnotations()
    for box, score, name in zip(det.boxes, det.scores, det.classes):
        r, g, b = _colour(name, classes)
        x1, y1, x2, y2 = (float(v) for v in box)
        pts = msg.points.add(type=PointsAnnotation.Type.LINE_LOOP, thickness=2.0)
        pts.timestamp.FromNanoseconds(timestamp_ns)
        for x, y in ((x1, y1), (x2, y1), (x2, y2), (x1, y2)):
            pts.points.add(x=x, y=y)
        pts.outline_color.r, pts.outline_color.g, pts.outline_color.b, pts.outline_color.a = r, g, b, 1.0
        text = msg.texts.add(text=f"{name} {score:.2f}", font_size=12.0)
        text.timestamp.FromNanoseconds(timestamp_ns)
        text.position.x, text.position.y = x1, max(y1 - 2.0, 0.0)
        text.text_color.r, text.text_color.g, text.text_color.b, text.text_color.a = r, g, b, 1.0
    return msg


def _rgb(array: np.ndarray) -> np.ndarray:
    if array.ndim == 2:
        return np.repeat(array[:, :, None], 3, axis=2)
    return np.ascontiguousarray(array[:, :, :3])


def write_detections(recording: str | os.PathLike[str], detector: Detector, *, out: str | os.PathLike[str] | None = None,
                     camera: str | None = None, score_threshold: float = 0.5, overwrite: bool = False,
                     progress: Callable[[int, int], None] | None = None) -> DetectResult:
    """Detect on every image of ``camera`` (default: the first camera) and write the sidecar
    (default ``<recording stem>.detections.mcap`` beside the recording; temp name, then renamed)."""
    from fleetmine.core import contract as c
    from fleetmine.core.mcapio import RecordingReader, RecordingWriter

    recording = Path(recording)
    if not recording.is_file():
        raise FileNotFoundError(f"recording {str(recording)!r} does not exist")
    stem = recording.name[: -len(".mcap")] if recording.name.endswith(".mcap") else recording.stem
    target = Path(out) if out is not None else recording.with_name(f"{stem}.detections.mcap")
    frames = count = 0
    try:
        with RecordingReader(recording) as reader:
            cameras = reader.cameras()
            cam = camera or (cameras[0] if cameras else None)
            if cam is None or cam not in cameras:
                raise AdaptationError(f"{str(recording)!r} has no camera {cam!r}; cameras: {cameras}.")
            total = reader.message_counts().get(c.image_topic(cam), 0)
            with RecordingWriter(target, overwrite=overwrite, profile="fleetmine-detections") as writer:
                writer.add_metadata(DETECTIONS_METADATA, {"source_recording": str(recording), "camera": cam,
                                                          "tool_version": __version__, "arch": detector.arch,
                                                          "classes": ",".join(detector.classes)})
                for image in reader.images(cam):
                    det = detect(detector, [_rgb(image.to_array())], score_threshold=score_threshold)[0]
                    writer.write_protobuf(detections_topic(cam), annotations(det, image.log_time_ns, detector.classes),
                                          image.log_time_ns)
                    frames, count = frames + 1, count + len(det.boxes)
                    if progress is not None:
                        progress(frames, total)
    except ContractError as err:
        raise AdaptationError(f"{str(recording)!r} does not read as a unified recording: {err}") from err
    return DetectResult(sidecar=target, frames=frames, detections=count)
