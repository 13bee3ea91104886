"""Helpers shared by the file-tree sources (KITTI, RobotCar, EuRoC): reading text, images, events."""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import IngestError
from fleetmine.core.frames import Image
from fleetmine.ingest.base import Sink
from fleetmine.ingest.png import PngError, PngInfo, png_info

__all__ = ["Event", "check_size", "merge_events", "read_png", "read_text", "write_png"]


def read_text(path: Path, what: str) -> str:
    """The text of ``path``; IngestError (naming ``what``) if it is missing or not text."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise IngestError(f"{what} {str(path)!r} does not exist.") from err
    except UnicodeDecodeError as err:
        raise IngestError(f"{what} {str(path)!r} is not UTF-8 text (byte {err.start}).") from err
    except IsADirectoryError as err:
        raise IngestError(f"{what} {str(path)!r} is a directory, not a file.") from err


def read_png(path: Path, sink: Sink, reason: str) -> tuple[bytes, PngInfo] | None:
    """The bytes of a PNG file and its header, or None (skip counted) if it is corrupt."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        sink.skip(f"{reason}: missing file", f"image {str(path)!r} is listed but does not exist")
        return None
    try:
        info = png_info(data)
    except PngError as err:
        sink.skip(f"{reason}: corrupt PNG", f"image {str(path)!r} is not a valid PNG: {err}")
        return None
    sink.advance(0, bytes_read=len(data))
    return data, info


def check_size(path: Path, info: PngInfo, calibration: CameraCalibration, source: str) -> None:
    """IngestError if the image size differs from the calibration's (wrong calibration file?)."""
    if (info.width, info.height) != (calibration.width, calibration.height):
        raise IngestError(
            f"image {str(path)!r} is {info.width}x{info.height} but the calibration in {source} says "
            f"{calibration.width}x{calibration.height} for {calibration.frame_id!r}; the calibration "
            "does not belong to these images.")


def write_png(sink: Sink, *, camera: str, path: Path, data: bytes, log_time_ns: int,
              stamp_ns: int | None = None) -> None:
    """Pass PNG bytes through untouched as a CompressedImage on ``/<camera>/image``.

    ``stamp_ns`` (the message's own timestamp) defaults to ``log_time_ns``; it differs for the
    right camera of a pair, whose log time is the left camera's so the pair shares one time.
    """
    stamp = log_time_ns if stamp_ns is None else stamp_ns
    image = Image(camera=camera, log_time_ns=log_time_ns, frame_id=camera, encoding="png", data=data)
    if stamp == log_time_ns:
        sink.writer.write_image(image)
    else:
        _write_compressed_with_stamp(sink, image, stamp)
    sink.note_time(log_time_ns)


def _write_compressed_with_stamp(sink: Sink, image: Image, stamp_ns: int) -> None:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    from fleetmine.core.contract import image_topic

    msg = CompressedImage(frame_id=image.frame_id, data=image.data, format=image.encoding)
    msg.timestamp.FromNanoseconds(stamp_ns)
    sink.writer.write_protobuf(image_topic(image.camera), msg, image.log_time_ns, stamp_ns, stream="image")


@dataclass(frozen=True, order=True)
class Event:
    """One datum to write, ordered by time then stream: ``stream`` names it, ``index`` is its frame."""

    time_ns: int
    stream: int
    index: int


def merge_events(streams: Iterable[Iterable[Event]]) -> Iterator[Event]:
    """All events of all streams in time order (each stream sorted first: sources may be unordered)."""
    return heapq.merge(*(sorted(s) for s in streams))
