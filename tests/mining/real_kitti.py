"""Unified MCAP recordings built straight from the real KITTI stereo samples in ../shared/data/real
(no ingest reader takes the odometry / object layouts yet): the colour pairs image_2 / image_3
with a rig from the files' P2 / P3 (rectified; baseline = (P2[0,3] - P3[0,3]) / fx), PNG bytes
passed through unchanged. Used by the real-data tests and benchmarks/mining_real_kitti.py."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from fleetmine.core.camera import CameraCalibration, StereoRig
from fleetmine.core.frames import Image, StereoFrame
from fleetmine.core.geometry import Transform
from fleetmine.core.mcapio import RecordingInfo, RecordingWriter

ODOMETRY_02 = Path("kitti_odometry_color_seq02_20f/sequences/02")
OBJECT_DEMO = Path("kitti_object_stereo_rcnn_demo/demo")
STEREO_2015 = Path("kitti_stereo2015_000046/training")


def read_projections(calib: Path) -> dict[str, np.ndarray]:
    """The ``P0:`` ... ``P3:`` rows of a KITTI odometry / object calib.txt as (3, 4) arrays."""
    out = {}
    for line in calib.read_text().splitlines():
        key, _, values = line.partition(":")
        if key.strip() in ("P0", "P1", "P2", "P3"):
            out[key.strip()] = np.array(values.split(), dtype=np.float64).reshape(3, 4)
    return out


def colour_rig(calib: Path, width: int, height: int) -> StereoRig:
    """The rectified colour rig (cameras 2 and 3) of a KITTI calib.txt, left camera at the origin."""
    p = read_projections(calib)
    fx, fy, cx, cy = p["P2"][0, 0], p["P2"][1, 1], p["P2"][0, 2], p["P2"][1, 2]
    baseline = (p["P2"][0, 3] - p["P3"][0, 3]) / fx
    left = CameraCalibration.pinhole(frame_id="cam_left", width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy)
    right = CameraCalibration.pinhole(frame_id="cam_right", width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy,
                                      tx=-fx * baseline)
    return StereoRig(left=left, right=right)


def _png(path: Path, camera: str, t: int) -> Image:
    return Image(camera=camera, log_time_ns=t, frame_id=camera, encoding="png", data=path.read_bytes())


def stereo_frames(pairs: Sequence[tuple[Path, Path]], rig: StereoRig, *, hz: float = 10.0) -> list[StereoFrame]:
    """In-memory stereo frames of (left PNG, right PNG) pairs, ``1 / hz`` s apart from t = 1 s."""
    return [StereoFrame(log_time_ns=int(1e9 + i * 1e9 / hz), rig=rig, left=_png(a, "cam_left", int(1e9 + i * 1e9 / hz)),
                        right=_png(b, "cam_right", int(1e9 + i * 1e9 / hz))) for i, (a, b) in enumerate(pairs)]


def write_recording(path: Path, frames: Sequence[StereoFrame], *, source: str) -> Path:
    """A unified MCAP (``/cam_left``, ``/cam_right`` images + calibrations, static left->right
    transform; no ``/tf``: ego-motion comes from visual odometry) of ``frames``."""
    rig = frames[0].rig
    shift = np.eye(4)
    shift[0, 3] = rig.baseline
    info = RecordingInfo(source_format="kitti", source_path=source, vehicle="kitti", sequence=Path(source).name)
    with RecordingWriter(path, recording=info) as writer:
        t0 = frames[0].log_time_ns
        writer.write_transforms([Transform.from_matrix(parent="cam_left", child="cam_right", timestamp_ns=t0,
                                                       matrix=shift)], t0, static=True)
        for frame in frames:
            for name, calib, image in (("cam_left", rig.left, frame.left), ("cam_right", rig.right, frame.right)):
                writer.write_calibration(name, calib, frame.log_time_ns)
                writer.write_image(image)
    return path


def odometry_pairs(real: Path, count: int = 20) -> list[tuple[Path, Path]]:
    seq = real / ODOMETRY_02
    return [(seq / "image_2" / f"{i:06d}.png", seq / "image_3" / f"{i:06d}.png") for i in range(count)]


def odometry_frames(real: Path, count: int = 20) -> list[StereoFrame]:
    """The first ``count`` real colour pairs of KITTI odometry sequence 02 (10 Hz)."""
    pairs = odometry_pairs(real, count)
    h, w = cv2.imread(str(pairs[0][0])).shape[:2]
    return stereo_frames(pairs, colour_rig(real / ODOMETRY_02 / "calib.txt", w, h))


def object_demo_frame(real: Path) -> StereoFrame:
    """The real KITTI object-format pair of a street lined with parked cars."""
    demo = real / OBJECT_DEMO
    h, w = cv2.imread(str(demo / "left.png")).shape[:2]
    return stereo_frames([(demo / "left.png", demo / "right.png")], colour_rig(demo / "calib.txt", w, h))[0]
