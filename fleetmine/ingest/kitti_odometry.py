"""KITTI Odometry (``sequences/NN/``) -> unified MCAP, one sequence per recording.

Layout (KITTI odometry devkit): ``sequences/NN/image_0/``, ``image_1/`` (grey pair),
``image_2/``, ``image_3/`` (colour pair) with ``NNNNNN.png``; ``calib.txt`` (``P0:`` .. ``P3:``,
``Tr:`` velodyne -> camera 0); ``times.txt`` (seconds since the sequence's start, line i =
frame i); ``velodyne/NNNNNN.bin``; and for sequences 00-10 ``poses/NN.txt`` beside
``sequences/`` (line i: the 3x4 pose of camera 0 at frame i in camera 0's frame at frame 0).

The path given may be the dataset root (then ``--sequence NN`` picks one, default the only one)
or ``sequences/NN`` itself. Frame times are ``times.txt`` in integer nanoseconds after the epoch
(10 Hz nominal when the file is absent). Poses become ``/tf`` world -> cam_gray_left; the rig on
``/tf_static`` hangs below cam_gray_left (cam0 -> cameras, cam0 -> velodyne).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fleetmine.core.errors import IngestError
from fleetmine.ingest.base import Sink
from fleetmine.ingest.common import read_text
from fleetmine.ingest.kitti_bench import (
    BenchFrame,
    frame_period_note,
    parse_bench_calib,
    write_frames,
)
from fleetmine.ingest.kitti_calib import CAMERAS

__all__ = ["KittiOdometrySource", "odometry_sequence_dir", "parse_poses", "parse_times"]

PERIOD_NS = 100_000_000
_FOLDERS = {"image_0": "image_00", "image_1": "image_01", "image_2": "image_02", "image_3": "image_03"}


def _is_sequence(path: Path) -> bool:
    return (path / "calib.txt").is_file() and any((path / f).is_dir() for f in _FOLDERS)


def _sequences(root: Path) -> list[str]:
    folder = root / "sequences"
    if not folder.is_dir():
        return []
    return sorted(d.name for d in folder.iterdir() if _is_sequence(d))


def odometry_sequence_dir(path: Path, sequence: str | None) -> Path:
    """``sequences/NN`` for ``path`` (a sequence folder, or the root with ``sequence`` or a single one)."""
    if _is_sequence(path):
        if sequence is not None and sequence != path.name:
            raise IngestError(f"{str(path)!r} is sequence {path.name}, not {sequence!r}.")
        return path
    found = _sequences(path)
    if not found:
        raise IngestError(f"{str(path)!r} is not a KITTI Odometry folder: it has neither calib.txt with "
                          "image_0/..image_3/ nor sequences/NN/ holding them.")
    if sequence is None:
        if len(found) != 1:
            raise IngestError(f"{str(path / 'sequences')!r} holds {len(found)} sequences ({', '.join(found)}); "
                              "choose one with --sequence.")
        sequence = found[0]
    if sequence not in found:
        raise IngestError(f"sequence {sequence!r} is not in {str(path / 'sequences')!r} (it holds {', '.join(found)}).")
    return path / "sequences" / sequence


def parse_times(text: str, path: str | Path) -> list[int]:
    """``times.txt``: seconds per line -> integer nanoseconds; IngestError naming a bad line."""
    out: list[int] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        try:
            seconds = float(line)
        except ValueError as err:
            raise IngestError(f"{str(path)!r} line {number}: {raw[:40]!r} is not a time in seconds.") from err
        if not np.isfinite(seconds) or seconds < 0 or (out and round(seconds * 1e9) < out[-1]):
            raise IngestError(f"{str(path)!r} line {number}: {line!r} is negative, not finite or earlier "
                              "than the line before.")
        out.append(round(seconds * 1e9))
    return out


def parse_poses(text: str, path: str | Path) -> list[np.ndarray]:
    """``poses/NN.txt``: 12 numbers per line (3x4, row-major) -> 4x4 matrices."""
    out: list[np.ndarray] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        try:
            values = np.array([float(v) for v in raw.split()], np.float64)
        except ValueError as err:
            raise IngestError(f"{str(path)!r} line {number}: a pose value is not a number ({raw[:40]!r}).") from err
        if values.size != 12 or not np.all(np.isfinite(values)):
            raise IngestError(f"{str(path)!r} line {number}: a pose has 12 finite numbers (3x4), found {values.size}.")
        m = np.eye(4)
        m[:3, :] = values.reshape(3, 4)
        out.append(m)
    return out


class KittiOdometrySource:
    """Reader of KITTI Odometry sequences."""

    name = "kitti-odometry"
    description = "KITTI Odometry (sequences/NN/ with image_0..3/, calib.txt, times.txt; poses/NN.txt)"

    def detect(self, path: Path) -> bool:
        return path.is_dir() and (_is_sequence(path) or bool(_sequences(path)))

    def default_sequence(self, path: Path) -> str:
        return odometry_sequence_dir(path, None).name

    def ingest(self, path: Path, sink: Sink) -> None:
        _OdometryRun(odometry_sequence_dir(path, sink.options.sequence), sink).run()


class _OdometryRun:
    def __init__(self, seq_dir: Path, sink: Sink) -> None:
        self.dir, self.sink = seq_dir, sink
        self.folders = {f: raw for f, raw in _FOLDERS.items() if (seq_dir / f).is_dir()}
        calib_path = seq_dir / "calib.txt"
        text = read_text(calib_path, "calibration file")
        sink.writer.add_attachment("calib.txt", text.encode())
        self.calib = parse_bench_calib(text, calib_path, cameras=list(self.folders.values()))

    def _times(self) -> list[int] | None:
        path = self.dir / "times.txt"
        if not path.is_file():
            frame_period_note(self.sink, "Odometry (this sequence lacks times.txt)", PERIOD_NS)
            return None
        self.sink.note("time_base", "times.txt: seconds since the sequence's start, written as ns after the epoch")
        return parse_times(read_text(path, "times file"), path)

    def _poses(self) -> list[np.ndarray] | None:
        path = self.dir.parent.parent / "poses" / f"{self.dir.name}.txt"
        if not path.is_file():
            return None
        self.sink.note("poses", f"{path.name}: camera 0 (cam_gray_left) in its own frame at frame 0, on /tf as "
                       "world -> cam_gray_left")
        return parse_poses(read_text(path, "pose file"), path)

    def run(self) -> None:
        files = {f: {int(n[:-4]): self.dir / f / n for n in os.listdir(self.dir / f)
                     if n.endswith(".png") and n[:-4].isdigit()} for f in self.folders}
        lead = "image_2" if "image_2" in files else next(iter(files), None)
        if lead is None or not files[lead]:
            raise IngestError(f"{str(self.dir)!r} holds no NNNNNN.png image in image_0/ .. image_3/.")
        times, poses = self._times(), self._poses()
        frames: list[BenchFrame] = []
        for index in sorted(files[lead]):
            images = {}
            for folder, raw in self.folders.items():
                if index in files[folder]:
                    images[raw] = files[folder][index]
                else:
                    self.sink.skip(f"/{CAMERAS[raw]}/image: missing file",
                                   f"frame {index} has no image in {str(self.dir / folder)!r}")
            if times is not None and index >= len(times):
                self.sink.skip("frame: no time", f"{str(self.dir / 'times.txt')!r} has no line {index + 1} "
                               f"for frame {index}; the frame is skipped")
                continue
            t = times[index] if times is not None else index * PERIOD_NS
            pose = poses[index] if poses is not None and index < len(poses) else None
            lidar = self.dir / "velodyne" / f"{index:06d}.bin"
            frames.append(BenchFrame(index=index, time_ns=t, images=images, calib=self.calib, pose=pose,
                                     lidar=lidar if lidar.parent.is_dir() else None))
        write_frames(self.sink, frames, pose_frames=("world", CAMERAS["image_00"]))
