"""KITTI Object (3D object detection benchmark, ``training/`` or ``testing/``) -> unified MCAP.

Layout (KITTI object devkit): ``image_2/NNNNNN.png`` (left colour), ``image_3/`` (right colour),
``calib/NNNNNN.txt`` per frame (``P0:`` .. ``P3:``, ``R0_rect:``, ``Tr_velo_to_cam:``,
``Tr_imu_to_velo:``), ``label_2/NNNNNN.txt`` (``type truncated occluded alpha x1 y1 x2 y2 h w l
X Y Z rotation_y``) and ``velodyne/NNNNNN.bin``. The folder given may be the one above
``training/``, ``training/`` itself or ``testing/``.

Object frames are independent scenes of different drives (image sizes and calibrations differ
between frames): each frame's calibration and rig are written before it whenever they change.
There are no timestamps: frame i is at i * 0.1 s. ``--sequence A-B`` (or ``A``) keeps the frames
A..B only. Labels become the ground-truth attachment, each object its own track.
"""

from __future__ import annotations

import os
from pathlib import Path

from fleetmine.core.errors import IngestError
from fleetmine.ingest.base import Sink
from fleetmine.ingest.common import read_text
from fleetmine.ingest.kitti_bench import (
    BenchCalib,
    BenchFrame,
    LabelRow,
    frame_period_note,
    parse_bench_calib,
    parse_label_rows,
    relabel,
    stereo_files,
    write_frames,
)

__all__ = ["KittiObjectSource", "object_split", "parse_frame_range"]

PERIOD_NS = 100_000_000


def object_split(path: Path) -> Path | None:
    """The folder holding ``image_2/`` and ``calib/`` (``path``, ``path/training`` or ``path/testing``)."""
    for candidate in (path, path / "training", path / "testing"):
        if (candidate / "image_2").is_dir() and (candidate / "calib").is_dir():
            return candidate
    return None


def parse_frame_range(text: str | None) -> tuple[int, int] | None:
    """``"A-B"`` or ``"A"`` -> (A, B) inclusive; None keeps every frame."""
    if text is None:
        return None
    first, _, last = text.partition("-")
    try:
        a, b = int(first), int(last or first)
    except ValueError as err:
        raise IngestError(f"--sequence {text!r}: KITTI Object takes a frame range 'A-B' or one frame 'A'.") from err
    if a < 0 or b < a:
        raise IngestError(f"--sequence {text!r}: the range must be non-negative and A <= B.")
    return a, b


def _pngs(folder: Path) -> dict[int, Path]:
    if not folder.is_dir():
        return {}
    return {int(n[:-4]): folder / n for n in os.listdir(folder) if n.endswith(".png") and n[:-4].isdigit()}


class KittiObjectSource:
    """Reader of KITTI Object training / testing folders."""

    name = "kitti-object"
    description = "KITTI Object (training/ with image_2/, image_3/, calib/NNNNNN.txt, label_2/, velodyne/)"

    def detect(self, path: Path) -> bool:
        split = object_split(path) if path.is_dir() else None
        return split is not None and any(n.endswith(".png") for n in os.listdir(split / "image_2"))

    def default_sequence(self, path: Path) -> str:
        split = object_split(path)
        return (split or path).resolve().name

    def ingest(self, path: Path, sink: Sink) -> None:
        split = object_split(path)
        if split is None:
            raise IngestError(f"{str(path)!r} is not a KITTI Object folder: it has no image_2/ and calib/ "
                              "(nor training/ or testing/ holding them).")
        _ObjectRun(split, parse_frame_range(sink.options.sequence), sink).run()


class _ObjectRun:
    def __init__(self, split: Path, frames: tuple[int, int] | None, sink: Sink) -> None:
        self.split, self.sink = split, sink
        self.left = _pngs(split / "image_2")
        self.right = _pngs(split / "image_3") if (split / "image_3").is_dir() else None
        if frames is not None:
            self.left = {i: p for i, p in self.left.items() if frames[0] <= i <= frames[1]}
        self.cameras = ["image_02"] + (["image_03"] if self.right is not None else [])
        self.labelled = (split / "label_2").is_dir()

    def _calib(self, index: int) -> BenchCalib:
        path = self.split / "calib" / f"{index:06d}.txt"
        if not path.is_file():
            raise IngestError(f"frame {index} ({str(self.left[index])!r}) has no calibration file {str(path)!r}.")
        return parse_bench_calib(read_text(path, "calibration file"), path, cameras=self.cameras)

    def _labels(self, index: int, first_id: int) -> list[LabelRow]:
        path = self.split / "label_2" / f"{index:06d}.txt"
        if not path.is_file():
            self.sink.skip("ground truth: missing label file", f"frame {index} has no label file {str(path)!r}")
            return []
        return parse_label_rows(read_text(path, "label file"), path, tracking=False, frame=index, first_id=first_id)

    def run(self) -> None:
        if not self.left:
            raise IngestError(f"{str(self.split / 'image_2')!r} holds no NNNNNN.png image"
                              f"{' in the chosen range' if self.sink.options.sequence else ''}.")
        frames: list[BenchFrame] = []
        rows: list[LabelRow] = []
        next_id = 0
        for index in sorted(self.left):
            images = stereo_files(index, self.left, self.right, self.sink, self.split / "image_3")
            if self.labelled:
                new = self._labels(index, first_id=next_id)
                next_id += sum(r.track_id >= 0 for r in new)
                rows += new
            lidar = self.split / "velodyne" / f"{index:06d}.bin"
            frames.append(BenchFrame(index=index, time_ns=index * PERIOD_NS, images=images, calib=self._calib(index),
                                     lidar=lidar if lidar.parent.is_dir() else None))
        frame_period_note(self.sink, "Object", PERIOD_NS)
        self.sink.note("frames", "KITTI Object frames are independent scenes; calibration and rig are written "
                       "again before a frame whose calibration differs")
        labels = relabel(rows, [f.index for f in frames]) if self.labelled else None
        write_frames(self.sink, frames, labels=labels)
