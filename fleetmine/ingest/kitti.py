"""KITTI Raw (``<date>/<date>_drive_NNNN_sync`` or ``_extract``) -> unified MCAP.

Streams written (DESIGN.md 2.1): ``/<cam>/image`` (PNG bytes passed through untouched),
``/<cam>/calibration``, ``/tf_static`` (rig), ``/tf`` (ego pose from OXTS), ``/gps``,
``/lidar/points`` (Velodyne ``.bin`` bytes passed through). Times are the integer nanoseconds of
``timestamps.txt`` read as UTC. Line i of a timestamps file belongs to file i: a blank line or a
missing file skips that frame (counted) and never shifts later frames.

Every image keeps its own camera's time as log time (the right camera of a KITTI pair fires about
0.5 ms before the left one); ``RecordingReader.stereo_frames`` pairs them within a tolerance.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import IngestError
from fleetmine.core.geometry import Transform
from fleetmine.ingest.base import Sink, StaticRepeater
from fleetmine.ingest.common import (
    Event,
    check_size,
    merge_events,
    open_png,
    pass_png,
    read_text,
)
from fleetmine.ingest.kitti_calib import (
    CAMERAS,
    camera_calibrations,
    pose_from_oxts,
    static_transforms,
)
from fleetmine.ingest.textparse import (
    CalibFile,
    parse_calib,
    parse_kitti_timestamps,
    parse_oxts,
)

__all__ = ["KittiSource"]

log = logging.getLogger(__name__)

CALIB_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt")
_OXTS, _VELO = "oxts", "velodyne_points"


@dataclass(frozen=True, kw_only=True)
class _Stream:
    """One folder of the drive: its timestamps (None = blank line) and the files present."""

    folder: str
    times: list[int | None]
    files: frozenset[str]
    suffix: str

    def path(self, drive: Path, index: int) -> str:
        return f"{drive}/{self.folder}/data/{index:010d}{self.suffix}"


def _calib_dir(drive: Path) -> Path:
    for candidate in (drive, drive.parent):
        if (candidate / CALIB_FILES[0]).is_file():
            return candidate
    raise IngestError(
        f"no {CALIB_FILES[0]!r} beside or above the drive {str(drive)!r}; KITTI keeps the calibration "
        "of a day in <base>/<date>/ (unzip <date>_calib.zip into the same base folder).")


def _load_stream(drive: Path, folder: str, suffix: str, timestamps: str = "timestamps.txt") -> _Stream:
    ts_path = drive / folder / timestamps
    times = parse_kitti_timestamps(read_text(ts_path, "timestamp file"), ts_path)
    data = drive / folder / "data"
    try:
        files = frozenset(n for n in os.listdir(data) if n.endswith(suffix))
    except FileNotFoundError as err:
        raise IngestError(f"{str(drive / folder)!r} has timestamps but no data/ folder.") from err
    return _Stream(folder=folder, times=times, files=files, suffix=suffix)


def _events(stream: _Stream, drive: Path, sid: int, sink: Sink, topic: str) -> list[Event]:
    """Events of the frames that have both a time and a file; the others are counted skips."""
    out: list[Event] = []
    path = drive / stream.folder / "data"
    for index, t in enumerate(stream.times):
        name = f"{index:010d}{stream.suffix}"
        if t is None:
            sink.skip(f"{topic}: blank timestamp",
                      f"{str(path.parent / 'timestamps.txt')!r} line {index + 1} is blank; frame {index} is skipped")
        elif name not in stream.files:
            sink.skip(f"{topic}: missing file", f"frame {index} ({str(path / name)!r}) is listed but does not exist")
        else:
            out.append(Event(t, sid, index))
    for extra in sorted(stream.files - {f"{i:010d}{stream.suffix}" for i in range(len(stream.times))}):
        sink.skip(f"{topic}: no timestamp", f"{str(path / extra)!r} has no line in timestamps.txt and is skipped")
    return out


class KittiSource:
    """Reader of KITTI Raw drives (``_sync`` rectified, ``_extract`` raw)."""

    name = "kitti"
    description = "KITTI Raw drive (<date>_drive_NNNN_sync or _extract with image_0x/, oxts/, velodyne_points/)"

    def detect(self, path: Path) -> bool:
        if not path.is_dir():
            return False
        has_streams = any((path / f / "timestamps.txt").is_file() for f in (*CAMERAS, _OXTS, _VELO))
        return has_streams and any((d / CALIB_FILES[0]).is_file() for d in (path, path.parent))

    def default_sequence(self, path: Path) -> str:
        return path.resolve().name

    def ingest(self, path: Path, sink: Sink) -> None:
        _KittiRun(path, sink).run()


class _KittiRun:
    """The state of one KITTI ingest (loaded calibration, streams, pose origin)."""

    def __init__(self, drive: Path, sink: Sink) -> None:
        self.drive, self.sink = drive, sink
        self.rectified = not drive.name.endswith("_extract")
        self.calib_dir = _calib_dir(drive)
        self.cam_calib = self._calib(self.calib_dir / CALIB_FILES[0])  # _calib_dir found it
        self.velo_calib = self._optional_calib(CALIB_FILES[1])
        self.imu_calib = self._optional_calib(CALIB_FILES[2])
        self.folders = [f for f in CAMERAS if (drive / f / "timestamps.txt").is_file()]
        self.calibrations: dict[str, CameraCalibration] = camera_calibrations(
            self.cam_calib, self.folders, rectified=self.rectified)
        self.origin: np.ndarray | None = None
        self.scale = 1.0
        self.last_log: dict[str, int] = {}  # camera -> last log time written (per-channel order)

    def _calib(self, path: Path) -> CalibFile:
        text = read_text(path, "calibration file")
        self.sink.writer.add_attachment(path.name, text.encode())
        return parse_calib(text, path)

    def _optional_calib(self, name: str) -> CalibFile | None:
        path = self.calib_dir / name
        if not path.is_file():
            log.warning("%r does not exist; the rig on /tf_static leaves that link out", str(path))
            return None
        return self._calib(path)

    def run(self) -> None:
        streams, handlers, events = self._plan()
        if not any(events):
            raise IngestError(f"{str(self.drive)!r} has no frame with both a timestamp and a file to convert.")
        self.sink.start(sum(len(e) for e in events), "frames")
        repeater = StaticRepeater(self._write_static, self.sink.options.static_period_ns)
        for event in merge_events(events):
            repeater.at(event.time_ns)
            handlers[event.stream](streams[event.stream], event)
            self.sink.advance()

    def _plan(self) -> tuple[list[_Stream], list[Callable[[_Stream, Event], None]], list[list[Event]]]:
        streams: list[_Stream] = []
        handlers: list[Callable[[_Stream, Event], None]] = []
        for folder in self.folders:
            streams.append(_load_stream(self.drive, folder, ".png"))
            handlers.append(self._image)
        if (self.drive / _OXTS / "timestamps.txt").is_file():
            streams.append(_load_stream(self.drive, _OXTS, ".txt"))
            handlers.append(self._oxts)
            dataformat = self.drive / _OXTS / "dataformat.txt"
            if dataformat.is_file():
                self.sink.writer.add_attachment("oxts_dataformat.txt", dataformat.read_bytes())
        if self.sink.options.lidar and (self.drive / _VELO / "timestamps.txt").is_file():
            streams.append(_load_stream(self.drive, _VELO, ".bin" if self.rectified else ".txt"))
            handlers.append(self._lidar)
        names = {_OXTS: "/gps", _VELO: "/lidar/points"}
        topics = [f"/{CAMERAS[s.folder]}/image" if s.folder in CAMERAS else names[s.folder] for s in streams]
        events = [_events(s, self.drive, i, self.sink, topic)
                  for i, (s, topic) in enumerate(zip(streams, topics, strict=True))]
        return streams, handlers, events

    def _write_static(self, t_ns: int) -> None:
        for folder, cal in self.calibrations.items():
            self.sink.writer.write_calibration(CAMERAS[folder], cal, t_ns)
        rig = static_transforms(self.cam_calib, self.velo_calib, self.imu_calib, self.folders, t_ns,
                                rectified=self.rectified)
        if rig:
            self.sink.writer.write_transforms(rig, t_ns, static=True)

    def _image(self, stream: _Stream, event: Event) -> None:
        path = stream.path(self.drive, event.index)
        camera = CAMERAS[stream.folder]
        png = open_png(path, self.sink, f"/{camera}/image")
        if png is None:
            return
        n = stream.folder[-2:]
        key = f"S_rect_{n}" if self.rectified else f"S_{n}"
        try:
            check_size(path, png.info, self.calibrations[stream.folder],
                       f"{self.cam_calib.path!r} line {self.cam_calib.lines.get(key, 0)} ({key})")
        except IngestError:
            os.close(png.fd)
            raise
        log_time = event.time_ns
        if log_time < self.last_log.get(camera, -1):
            os.close(png.fd)
            self.sink.skip(f"/{camera}/image: timestamp out of order",
                           f"frame {event.index} of {str(self.drive / stream.folder)!r} cannot keep its time order")
            return
        self.last_log[camera] = log_time
        pass_png(self.sink, png, camera=camera, log_time_ns=log_time)

    def _oxts(self, stream: _Stream, event: Event) -> None:
        path = Path(stream.path(self.drive, event.index))
        packet = parse_oxts(read_text(path, "OXTS packet"), path)
        if self.origin is None:
            self.scale = float(np.cos(packet.lat * np.pi / 180.0))
        pose, position = pose_from_oxts(packet, self.scale, self.origin)
        if self.origin is None:
            self.origin = position
        t = event.time_ns
        self.sink.writer.write_transforms(
            [Transform.from_matrix(parent="world", child="imu", timestamp_ns=t, matrix=pose)], t)
        var = packet.pos_accuracy ** 2
        self.sink.writer.write_location(latitude=packet.lat, longitude=packet.lon, altitude=packet.alt,
                                        log_time_ns=t, frame_id="imu",
                                        position_covariance=[var, 0, 0, 0, var, 0, 0, 0, var])
        self.sink.note_time(t)

    def _lidar(self, stream: _Stream, event: Event) -> None:
        path = Path(stream.path(self.drive, event.index))
        if self.rectified:
            data = path.read_bytes()
            if len(data) % 16 or not data:
                self.sink.skip("/lidar/points: truncated scan",
                               f"Velodyne scan {str(path)!r} has {len(data)} bytes, not a positive multiple of 16 "
                               "(x, y, z, reflectance float32); it is truncated")
                return
        else:
            data = _text_scan(path)
        self.sink.advance(0, bytes_read=len(data))
        self.sink.writer.write_pointcloud(data, event.time_ns, frame_id="velodyne")
        self.sink.note_time(event.time_ns)


def _text_scan(path: Path) -> bytes:
    """An ``_extract`` Velodyne scan (``x y z r`` text lines) as float32 bytes."""
    text = read_text(path, "Velodyne scan")
    try:
        values = np.array(text.split(), dtype=np.float32)
    except ValueError as err:
        raise IngestError(f"Velodyne scan {str(path)!r} holds a value that is not a number.") from err
    if values.size % 4:
        raise IngestError(f"Velodyne scan {str(path)!r} has {values.size} values, not 4 per point.")
    return values.tobytes()

