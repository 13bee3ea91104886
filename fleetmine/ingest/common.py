"""Helpers shared by the file-tree sources (KITTI, RobotCar, EuRoC): reading text, images, events."""

from __future__ import annotations

import heapq
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import IngestError
from fleetmine.ingest.base import Sink
from fleetmine.ingest.png import HEAD_BYTES, IEND, PngError, PngInfo, png_ends, png_info

__all__ = ["Event", "PngFile", "check_size", "merge_events", "open_png", "pass_png", "read_text"]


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


@dataclass(frozen=True, kw_only=True)
class PngFile:
    """An opened, checked PNG file: its descriptor (owned by whoever passes it on), size and IHDR."""

    path: str
    fd: int
    size: int
    info: PngInfo


def _check_open_png(fd: int, size: int) -> PngInfo:
    info = png_ends(os.pread(fd, HEAD_BYTES, 0), os.pread(fd, len(IEND), max(size - len(IEND), 0)))
    if info is None:  # no IEND trailer: walk the chunks for a precise reason (always raises or returns)
        info = png_info(os.pread(fd, size, 0))
    return info


def open_png(path: str | Path, sink: Sink, reason: str) -> PngFile | None:
    """Open and check a PNG file without reading it (header and IEND trailer), or None (skip
    counted) if it is missing or corrupt. The caller owns the returned descriptor."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        sink.skip(f"{reason}: missing file", f"image {str(path)!r} is listed but does not exist")
        return None
    except (ValueError, NotADirectoryError) as err:  # a damaged listing: a NUL byte, a file as a folder
        sink.skip(f"{reason}: not a file", f"image {str(path)!r} is listed but is not a file name ({err})")
        return None
    try:
        size = os.fstat(fd).st_size
        info = _check_open_png(fd, size)
    except PngError as err:
        os.close(fd)
        sink.skip(f"{reason}: corrupt PNG", f"image {str(path)!r} is not a valid PNG: {err}")
        return None
    except IsADirectoryError:  # a damaged listing names the image folder itself
        os.close(fd)
        sink.skip(f"{reason}: not a file", f"image {str(path)!r} is listed but is a directory")
        return None
    except BaseException:
        os.close(fd)
        raise
    sink.advance(0, bytes_read=size)
    return PngFile(path=str(path), fd=fd, size=size, info=info)


def pass_png(sink: Sink, png: PngFile, *, camera: str, log_time_ns: int) -> None:
    """Pass a checked PNG file through untouched, without copying it in Python (the core writer's
    ``write_image_file``; takes over ``png.fd``)."""
    sink.writer.write_image_file(camera=camera, fd=png.fd, size=png.size, path=png.path, fmt="png",
                                 log_time_ns=log_time_ns)
    sink.note_time(log_time_ns)


def check_size(path: str | Path, info: PngInfo, calibration: CameraCalibration, source: str) -> None:
    """IngestError if the image size differs from the calibration's (wrong calibration file?)."""
    if (info.width, info.height) != (calibration.width, calibration.height):
        raise IngestError(
            f"image {str(path)!r} is {info.width}x{info.height} but the calibration in {source} says "
            f"{calibration.width}x{calibration.height} for {calibration.frame_id!r}; the calibration "
            "does not belong to these images.")


@dataclass(frozen=True, order=True)
class Event:
    """One datum to write, ordered by time then stream: ``stream`` names it, ``index`` is its frame."""

    time_ns: int
    stream: int
    index: int


def merge_events(streams: Iterable[Iterable[Event]]) -> Iterator[Event]:
    """All events of all streams in time order (each stream sorted first: sources may be unordered)."""
    return heapq.merge(*(sorted(s) for s in streams))
