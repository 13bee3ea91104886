"""KITTI Tracking (``training/`` or ``testing/``) -> unified MCAP, one sequence per recording.

Layout (KITTI tracking devkit): ``image_02/<seq>/NNNNNN.png`` (left colour), ``image_03/<seq>/``
(right colour), ``calib/<seq>.txt`` (``P0:`` .. ``P3:``, ``R_rect``, ``Tr_velo_cam``,
``Tr_imu_velo``), ``oxts/<seq>.txt`` (one 30-value OXTS line per frame), ``label_02/<seq>.txt``
(``frame track_id type truncated occluded alpha x1 y1 x2 y2 h w l X Y Z rotation_y``) and
``velodyne/<seq>/NNNNNN.bin``. The folder given may be the one above ``training/``, ``training/``
itself or ``testing/``.

The frames written are the ``image_02`` files (a right image missing for one of them is a
counted skip; a left-only tree gives a monocular recording). Tracking has no timestamps: frame i
is at i * 0.1 s. OXTS line i gives frame i's pose (``/tf`` world -> imu, pykitti's Mercator pose
with the sequence's first packet as origin) and ``/gps``. The labels become the ground-truth
attachment (see ``kitti_bench``).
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
    parse_label_rows,
    relabel,
    stereo_files,
    write_frames,
)
from fleetmine.ingest.kitti_calib import pose_from_oxts
from fleetmine.ingest.textparse import Oxts, parse_oxts

__all__ = ["PERIOD_NS", "KittiTrackingSource", "tracking_sequences", "tracking_split"]

PERIOD_NS = 100_000_000  # KITTI's 10 Hz


def tracking_split(path: Path) -> Path | None:
    """The folder holding ``image_02/`` and ``calib/`` (``path``, ``path/training`` or ``path/testing``)."""
    for candidate in (path, path / "training", path / "testing"):
        if (candidate / "image_02").is_dir() and (candidate / "calib").is_dir():
            return candidate
    return None


def tracking_sequences(split: Path) -> list[str]:
    return sorted(d.name for d in (split / "image_02").iterdir() if d.is_dir() and d.name.isdigit())


def _frame_indices(folder: Path) -> dict[int, Path]:
    out: dict[int, Path] = {}
    for name in os.listdir(folder):
        stem, dot, ext = name.partition(".")
        if dot and ext == "png" and stem.isdigit():
            out[int(stem)] = folder / name
    return out


def _oxts_packets(path: Path) -> dict[int, Oxts]:
    """OXTS line i (0-based) -> packet of frame i; a malformed line is an IngestError naming it."""
    out: dict[int, Oxts] = {}
    for i, line in enumerate(read_text(path, "OXTS file").splitlines()):
        if line.strip():
            # parse_oxts numbers the line within the text it is given: pad so it names line i + 1.
            out[i] = parse_oxts("\n" * i + line, path)
    return out


class KittiTrackingSource:
    """Reader of KITTI Tracking sequences (``--sequence 0001`` picks one)."""

    name = "kitti-tracking"
    description = "KITTI Tracking (training/ with image_02/<seq>/, image_03/<seq>/, calib/<seq>.txt, label_02/, oxts/)"

    def detect(self, path: Path) -> bool:
        split = tracking_split(path) if path.is_dir() else None
        return split is not None and bool(tracking_sequences(split))

    def default_sequence(self, path: Path) -> str:
        split = tracking_split(path)
        if split is None:
            raise IngestError(f"{str(path)!r} is not a KITTI Tracking folder: it has no image_02/ and calib/ "
                              "(nor training/ or testing/ holding them).")
        sequences = tracking_sequences(split)
        if len(sequences) != 1:
            raise IngestError(f"{str(split / 'image_02')!r} holds {len(sequences)} sequences "
                              f"({', '.join(sequences[:8])}{' ...' if len(sequences) > 8 else ''}); "
                              "choose one with --sequence.")
        return sequences[0]

    def ingest(self, path: Path, sink: Sink) -> None:
        split = tracking_split(path)
        if split is None:
            raise IngestError(f"{str(path)!r} is not a KITTI Tracking folder (no image_02/ and calib/).")
        seq = sink.options.sequence or self.default_sequence(path)
        if not (split / "image_02" / seq).is_dir():
            raise IngestError(f"sequence {seq!r} is not in {str(split / 'image_02')!r} "
                              f"(it holds {', '.join(tracking_sequences(split)) or 'none'}).")
        _TrackingRun(split, seq, sink).run()


class _TrackingRun:
    def __init__(self, split: Path, seq: str, sink: Sink) -> None:
        self.split, self.seq, self.sink = split, seq, sink
        self.left = _frame_indices(split / "image_02" / seq)
        right_dir = split / "image_03" / seq
        self.right = _frame_indices(right_dir) if right_dir.is_dir() else None
        cams = ["image_02"] + (["image_03"] if self.right is not None else [])
        calib_path = split / "calib" / f"{seq}.txt"
        text = read_text(calib_path, "calibration file")
        sink.writer.add_attachment(f"calib/{seq}.txt", text.encode())
        self.calib = parse_bench_calib(text, calib_path, cameras=cams)

    def _oxts(self) -> tuple[dict[int, Oxts], float, np.ndarray | None]:
        path = self.split / "oxts" / f"{self.seq}.txt"
        if not path.is_file():
            return {}, 1.0, None
        packets = _oxts_packets(path)
        if not packets:
            return {}, 1.0, None
        first = packets[min(packets)]
        scale = float(np.cos(first.lat * np.pi / 180.0))
        _, origin = pose_from_oxts(first, scale, None)
        return packets, scale, origin

    def _labels(self, order: list[int]) -> str | None:
        path = self.split / "label_02" / f"{self.seq}.txt"
        if not path.is_file():
            return None
        rows = parse_label_rows(read_text(path, "label file"), path, tracking=True)
        return relabel(rows, order)

    def run(self) -> None:
        if not self.left:
            raise IngestError(f"{str(self.split / 'image_02' / self.seq)!r} holds no NNNNNN.png image.")
        packets, scale, origin = self._oxts()
        frames: list[BenchFrame] = []
        for index in sorted(self.left):
            images = stereo_files(index, self.left, self.right, self.sink, self.split / "image_03" / self.seq)
            pose = gps = None
            if packets:
                packet = packets.get(index)
                if packet is None:
                    self.sink.skip("/tf: no OXTS line", f"{str(self.split / 'oxts' / f'{self.seq}.txt')!r} has no "
                                   f"line {index + 1} for frame {index}; it has no pose")
                else:
                    pose = pose_from_oxts(packet, scale, origin)[0]
                    gps = (packet.lat, packet.lon, packet.alt, packet.pos_accuracy)
            lidar = self.split / "velodyne" / self.seq / f"{index:06d}.bin"
            frames.append(BenchFrame(index=index, time_ns=index * PERIOD_NS, images=images, calib=self.calib,
                                     pose=pose, gps=gps, lidar=lidar if lidar.parent.is_dir() else None))
        frame_period_note(self.sink, "Tracking", PERIOD_NS)
        self.sink.note("source_frames", " ".join(str(f.index) for f in frames))
        write_frames(self.sink, frames, labels=self._labels([f.index for f in frames]))
