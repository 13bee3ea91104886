"""What the KITTI benchmark layouts (Tracking, Odometry, Object) share when they become MCAP.

The three layouts hold rectified colour (and grey) stereo pairs like KITTI Raw, but with other
file names, one calibration text per sequence or frame (``P0:`` .. ``P3:``, ``R_rect`` /
``R0_rect:``, ``Tr_velo_cam`` / ``Tr_velo_to_cam:`` / ``Tr:``, ``Tr_imu_velo``), no image size in
the calibration and, for Tracking and Object, no timestamps. This module translates such a
calibration into the key scheme of KITTI Raw (``P_rect_0N``, ``S_rect_0N``, ``R_rect_00``,
``R``/``T``) so the Raw code (``kitti_calib``) builds the same calibrations and rig, and writes
the frames: left and right image share one log time, ``/<cam>/calibration`` and ``/tf_static``
before the first frame (and again when they change or a period has passed).

Ground-truth labels (Tracking ``label_02``, Object ``label_2``) are checked line by line and
stored as the attachment ``ground_truth/label_02.txt`` in the KITTI tracking format with frame
``k`` = the k-th frame written, so ``fleetmine eval tracking TRACKS.mcap RECORDING.mcap`` lines
predictions and ground truth up without knowing which source frames were present.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import IngestError
from fleetmine.core.geometry import Transform
from fleetmine.ingest.base import Sink, StaticRepeater
from fleetmine.ingest.common import check_size, open_png, pass_png
from fleetmine.ingest.kitti_calib import CAMERAS, camera_calibrations, static_transforms
from fleetmine.ingest.png import HEAD_BYTES, IEND, PngError, png_ends, png_info
from fleetmine.ingest.textparse import CalibFile

__all__ = [
    "GROUND_TRUTH_ATTACHMENT",
    "BenchCalib",
    "BenchFrame",
    "LabelRow",
    "frame_period_note",
    "image_size",
    "stereo_files",
    "parse_bench_calib",
    "parse_label_rows",
    "write_frames",
]

GROUND_TRUTH_ATTACHMENT = "ground_truth/label_02.txt"
FOLDERS = ("image_00", "image_01", "image_02", "image_03")  # Raw folder names: P0..P3
Matrix = npt.NDArray[np.float64]

# benchmark calibration key -> (Raw key, Raw file): cam = calib_cam_to_cam, velo, imu.
_RECT_KEYS = ("R_rect", "R0_rect")
_VELO_KEYS = ("Tr_velo_cam", "Tr_velo_to_cam", "Tr")
_IMU_KEYS = ("Tr_imu_velo", "Tr_imu_to_velo")


def _where(path: str | Path, line: int | None = None) -> str:
    return f"{str(path)!r}" if line is None else f"{str(path)!r} line {line}"


def _parse_lines(text: str, path: str | Path) -> tuple[dict[str, Matrix], dict[str, int]]:
    values: dict[str, Matrix] = {}
    lines: dict[str, int] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        head, sep, rest = line.partition(":")
        if not sep or " " in head.strip():  # Tracking writes 'R_rect 9.99e-01 ...' without a colon
            head, _, rest = line.partition(" ")
        key = head.strip()
        if not key:
            raise IngestError(f"{_where(path, number)}: expected 'KEY: values', found {raw[:60]!r}.")
        if key in lines:
            raise IngestError(f"{_where(path, number)}: {key} appears twice (first on line {lines[key]}).")
        try:
            vector = np.array([float(t) for t in rest.split()], dtype=np.float64)
        except ValueError as err:
            raise IngestError(f"{_where(path, number)}: {key} holds a value that is not a number "
                              f"({raw[:60]!r}).") from err
        if not vector.size or not np.all(np.isfinite(vector)):
            raise IngestError(f"{_where(path, number)}: {key} has no values or a value that is not finite.")
        values[key], lines[key] = vector, number
    if not lines:
        raise IngestError(f"{_where(path)} is empty; a KITTI calibration file has 'P0: ...' .. 'P3: ...' lines.")
    return values, lines


@dataclass(frozen=True, kw_only=True, eq=False)
class BenchCalib:
    """One benchmark calibration file in the Raw key scheme: ``cam`` (P_rect_0N, R_rect_00,
    S_rect_0N once the image size is known), ``velo`` (velodyne -> cam0 as R, T) and ``imu``."""

    path: str
    cam: CalibFile
    velo: CalibFile | None
    imu: CalibFile | None

    def with_size(self, folders: Iterable[str], width: int, height: int) -> BenchCalib:
        """The same calibration with ``S_rect_0N = width height`` for each folder (the PNG size)."""
        values = dict(self.cam.values)
        lines = dict(self.cam.lines)
        for folder in folders:
            values[f"S_rect_{folder[-2:]}"] = np.array([width, height], np.float64)
            lines[f"S_rect_{folder[-2:]}"] = 0
        cam = CalibFile(path=self.cam.path, values=values, text={}, lines=lines)
        return BenchCalib(path=self.path, cam=cam, velo=self.velo, imu=self.imu)

    def same_as(self, other: BenchCalib) -> bool:
        return all(_same(a, b) for a, b in ((self.cam, other.cam), (self.velo, other.velo), (self.imu, other.imu)))


def _same(a: CalibFile | None, b: CalibFile | None) -> bool:
    if a is None or b is None:
        return a is b
    return a.values.keys() == b.values.keys() and all(np.array_equal(a.values[k], b.values[k]) for k in a.values)


def _rt_file(path: str, key: str, vector: Matrix, line: int) -> CalibFile:
    if vector.size != 12:
        raise IngestError(f"{_where(path, line)}: {key} has {vector.size} values, 12 expected for a 3x4 matrix.")
    m = vector.reshape(3, 4)
    return CalibFile(path=path, values={"R": m[:, :3].ravel(), "T": m[:, 3].copy()}, text={},
                     lines={"R": line, "T": line})


def _first(values: Mapping[str, Matrix], keys: Sequence[str]) -> str | None:
    return next((k for k in keys if k in values), None)


def parse_bench_calib(text: str, path: str | Path, *, cameras: Sequence[str]) -> BenchCalib:
    """Parse a Tracking / Odometry / Object calibration text; ``cameras`` are the Raw folders
    (``image_02`` ..) whose ``P0..P3`` must be present (IngestError naming file and key if not)."""
    p = str(path)
    values, lines = _parse_lines(text, p)
    cam_values: dict[str, Matrix] = {}
    cam_lines: dict[str, int] = {}
    for folder in FOLDERS:
        key = f"P{int(folder[-2:])}"
        if key not in values:
            if folder in cameras:
                raise IngestError(f"{_where(p)} has no {key!r} line; camera {folder} needs its projection matrix "
                                  "(is it the calibration of this sequence?).")
            continue
        if values[key].size != 12:
            raise IngestError(f"{_where(p, lines[key])}: {key} has {values[key].size} values, 12 expected (3x4).")
        cam_values[f"P_rect_{folder[-2:]}"], cam_lines[f"P_rect_{folder[-2:]}"] = values[key], lines[key]
    rect = _first(values, _RECT_KEYS)
    if rect is not None:
        if values[rect].size != 9:
            raise IngestError(f"{_where(p, lines[rect])}: {rect} has {values[rect].size} values, 9 expected (3x3).")
        cam_values["R_rect_00"], cam_lines["R_rect_00"] = values[rect], lines[rect]
    else:
        cam_values["R_rect_00"], cam_lines["R_rect_00"] = np.eye(3).ravel(), 0
    velo_key, imu_key = _first(values, _VELO_KEYS), _first(values, _IMU_KEYS)
    velo = _rt_file(p, velo_key, values[velo_key], lines[velo_key]) if velo_key else None
    imu = _rt_file(p, imu_key, values[imu_key], lines[imu_key]) if imu_key else None
    return BenchCalib(path=p, cam=CalibFile(path=p, values=cam_values, text={}, lines=cam_lines), velo=velo, imu=imu)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG header; IngestError naming the file if it is not a PNG."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(HEAD_BYTES)
            fh.seek(max(os.fstat(fh.fileno()).st_size - len(IEND), 0))
            info = png_ends(head, fh.read(len(IEND)))
            if info is None:  # no IEND trailer: walk the chunks for the precise reason
                fh.seek(0)
                info = png_info(fh.read())
    except FileNotFoundError as err:
        raise IngestError(f"image {str(path)!r} does not exist.") from err
    except PngError as err:
        raise IngestError(f"image {str(path)!r} is not a valid PNG: {err}.") from err
    return info.width, info.height


# -- labels -----------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class LabelRow:
    """One object row: ``fields`` are the 15 (Object) or 15 after frame and track id (Tracking)
    values type .. rotation_y, kept as the source wrote them; ``score`` is dropped."""

    frame: int
    track_id: int
    fields: tuple[str, ...]

    def line(self, frame: int) -> str:
        return f"{frame} {self.track_id} {' '.join(self.fields)}"


def parse_label_rows(text: str, path: str | Path, *, tracking: bool, frame: int = 0,
                     first_id: int = 0) -> list[LabelRow]:
    """Check and parse a label file: Tracking ``label_02`` (frame, track id, 15 fields [, score])
    or Object ``label_2`` (15 fields [, score]; ``frame`` given, ids numbered from ``first_id``,
    DontCare rows get -1). A malformed line is an IngestError naming file and line."""
    rows: list[LabelRow] = []
    lead = 2 if tracking else 0
    next_id = first_id
    for number, raw in enumerate(text.splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) not in (lead + 15, lead + 16):
            raise IngestError(f"{_where(path, number)}: a KITTI {'tracking' if tracking else 'object'} label has "
                              f"{lead + 15} fields (or {lead + 16} with a score), found {len(parts)}: {raw[:60]!r}.")
        numeric = parts[lead + 1:lead + 15]
        try:
            ints = [int(parts[0]), int(parts[1])] if tracking else []
            floats = [float(v) for v in numeric]
        except ValueError as err:
            raise IngestError(f"{_where(path, number)}: {err} (expected numbers after the class "
                              f"{parts[lead]!r}).") from err
        if not all(np.isfinite(floats)):
            raise IngestError(f"{_where(path, number)}: a value is not finite.")
        if tracking:
            if ints[0] < 0:
                raise IngestError(f"{_where(path, number)}: frame {ints[0]} is negative.")
            rows.append(LabelRow(frame=ints[0], track_id=ints[1], fields=tuple(parts[2:17])))
        else:
            dont_care = parts[0] == "DontCare"
            rows.append(LabelRow(frame=frame, track_id=-1 if dont_care else next_id, fields=tuple(parts[:15])))
            next_id += 0 if dont_care else 1
    return rows


def relabel(rows: Iterable[LabelRow], order: Sequence[int]) -> str:
    """The rows of the written frames in tracking format, frame k = ``order[k]`` of the source."""
    position = {source: k for k, source in enumerate(order)}
    kept = sorted((position[r.frame], i, r) for i, r in enumerate(rows) if r.frame in position)
    return "".join(r.line(k) + "\n" for k, _, r in kept)


# -- writing ----------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class BenchFrame:
    """One frame to write: its source index, time, images per Raw folder, calibration, and
    optionally an ego pose (``pose_parent -> pose_child``, p_parent = pose p_child), a GPS fix
    (lat, lon, alt, position accuracy) and a Velodyne scan."""

    index: int
    time_ns: int
    images: Mapping[str, Path]
    calib: BenchCalib
    pose: Matrix | None = None
    gps: tuple[float, float, float, float] | None = None
    lidar: Path | None = None


def stereo_files(index: int, left: Mapping[int, Path], right: Mapping[int, Path] | None, sink: Sink,
                 right_dir: Path) -> dict[str, Path]:
    """Frame ``index``'s ``image_02`` file and, where the layout has right images, its ``image_03``
    partner; a missing partner is a counted skip naming ``right_dir``."""
    images = {"image_02": left[index]}
    if right is not None:
        if index in right:
            images["image_03"] = right[index]
        else:
            sink.skip("/cam_right/image: missing file", f"frame {index} has no right image in {str(right_dir)!r}")
    return images


def frame_period_note(sink: Sink, layout: str, period_ns: int) -> None:
    sink.note("time_base", f"KITTI {layout} has no timestamps: frame i is written at i * {period_ns / 1e9:g} s "
              "after the epoch (its nominal 10 Hz)")


class _Writer:
    """Writes BenchFrames in order (calibration and rig before the first frame, on change, and
    every ``static_period_ns``)."""

    def __init__(self, sink: Sink, pose_frames: tuple[str, str]) -> None:
        self.sink = sink
        self.pose_parent, self.pose_child = pose_frames
        self.current: BenchCalib | None = None
        self.calibrations: dict[str, CameraCalibration] = {}
        self.folders: list[str] = []
        self.repeater = StaticRepeater(self._static, sink.options.static_period_ns)

    def _static(self, t_ns: int) -> None:
        assert self.current is not None
        for folder, cal in self.calibrations.items():
            self.sink.writer.write_calibration(CAMERAS[folder], cal, t_ns)
        rig = static_transforms(self.current.cam, self.current.velo, self.current.imu, self.folders, t_ns,
                                rectified=True)
        if self.pose_child == CAMERAS["image_00"]:  # odometry poses: cam0 is the root below world
            rig = [_cam0_as_parent(tf) if tf.child == CAMERAS["image_00"] else tf for tf in rig]
        if rig:
            self.sink.writer.write_transforms(rig, t_ns, static=True)

    def frame(self, frame: BenchFrame) -> None:
        first = next(iter(frame.images.values()))
        w, h = image_size(first)
        calib = frame.calib.with_size(frame.images, w, h)
        if self.current is None or not calib.same_as(self.current) or list(frame.images) != self.folders:
            self.current, self.folders = calib, list(frame.images)
            self.calibrations = camera_calibrations(calib.cam, self.folders, rectified=True)
            self.repeater = StaticRepeater(self._static, self.sink.options.static_period_ns)
        self.repeater.at(frame.time_ns)
        if frame.pose is not None:
            tf = Transform.from_matrix(parent=self.pose_parent, child=self.pose_child, timestamp_ns=frame.time_ns,
                                       matrix=frame.pose)
            self.sink.writer.write_transforms([tf], frame.time_ns)
        if frame.gps is not None:
            lat, lon, alt, acc = frame.gps
            var = acc ** 2
            self.sink.writer.write_location(latitude=lat, longitude=lon, altitude=alt, log_time_ns=frame.time_ns,
                                            frame_id="imu", position_covariance=[var, 0, 0, 0, var, 0, 0, 0, var])
        for folder, path in frame.images.items():
            self._image(folder, path, frame)
        if frame.lidar is not None and self.sink.options.lidar:
            self._lidar(frame.lidar, frame.time_ns)
        self.sink.note_time(frame.time_ns)

    def _image(self, folder: str, path: Path, frame: BenchFrame) -> None:
        camera = CAMERAS[folder]
        png = open_png(path, self.sink, f"/{camera}/image")
        if png is None:
            return
        try:
            check_size(path, png.info, self.calibrations[folder], f"the first image of frame {frame.index}")
        except IngestError:
            os.close(png.fd)
            raise
        pass_png(self.sink, png, camera=camera, log_time_ns=frame.time_ns)

    def _lidar(self, path: Path, t_ns: int) -> None:
        if not path.is_file():
            self.sink.skip("/lidar/points: missing file", f"Velodyne scan {str(path)!r} does not exist")
            return
        data = path.read_bytes()
        if len(data) % 16 or not data:
            self.sink.skip("/lidar/points: truncated scan",
                           f"Velodyne scan {str(path)!r} has {len(data)} bytes, not a positive multiple of 16")
            return
        self.sink.advance(0, bytes_read=len(data))
        self.sink.writer.write_pointcloud(data, t_ns, frame_id="velodyne")


def _cam0_as_parent(tf: Transform) -> Transform:
    """velodyne -> cam0 turned round (cam0 -> velodyne), so cam0 keeps one parent: world."""
    inv = np.linalg.inv(tf.matrix())
    return Transform.from_matrix(parent=tf.child, child=tf.parent, timestamp_ns=tf.timestamp_ns, matrix=inv)


def write_frames(sink: Sink, frames: Sequence[BenchFrame], *, pose_frames: tuple[str, str] = ("world", "imu"),
                 labels: str | None = None) -> None:
    """Write ``frames`` (in time order) into ``sink``; ``labels`` becomes the ground-truth attachment."""
    if not frames:
        raise IngestError("no frame to convert.")
    writer = _Writer(sink, pose_frames)
    sink.start(len(frames), "frames")
    for frame in frames:
        writer.frame(frame)
        sink.advance()
    if labels is not None:
        sink.writer.add_attachment(GROUND_TRUTH_ATTACHMENT, labels.encode())
        sink.note("ground_truth", f"attachment {GROUND_TRUTH_ATTACHMENT}: KITTI tracking rows, frame k = "
                  "the k-th frame written (for fleetmine eval tracking TRACKS RECORDING.mcap)")
