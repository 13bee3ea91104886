"""An Oxford RobotCar stereo session of a synthetic robotcar drive (research/ingest.md 1.2).

    <session>/stereo.timestamps                  "<unix_us> <chunk>" per frame
    <session>/stereo/{left,centre,right}/<unix_us>.png   single-channel Bayer GBRG PNGs
    <session>/models/stereo_{wide,narrow}_{left,right}.txt   "fx fy cx cy" + 4x4 G_camera_image
    <session>/extrinsics/stereo.txt              "0 0 0 0 0 0" (the stereo camera is the reference)

The synthetic Bumblebee renders *rectified pinhole* images, so the models carry no distortion
LUT: undistortion is the identity. ``centre`` sits 0.12 m right of ``left``, ``right`` 0.24 m.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from fleetmine.core import SamplesError
from fleetmine.samples.drive import Drive, SyntheticFrame
from fleetmine.samples.writers.common import AtomicDir, bayer_gbrg

__all__ = ["RobotCarSink", "session_name", "write_robotcar"]

G_CAMERA_IMAGE = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def session_name(drive: Drive) -> str:
    """RobotCar session folder name from the first frame time (``YYYY-MM-DD-HH-MM-SS``)."""
    return f"{datetime.fromtimestamp(drive.timestamps_ns[0] // 1_000_000_000, tz=UTC):%Y-%m-%d-%H-%M-%S}"


def _model(drive: Drive, offset: float) -> str:
    v = drive.setup.view
    g = G_CAMERA_IMAGE.copy()
    g[1, 3] = offset
    rows = [f"{v.fx:f} {v.fy:f} {v.cx:f} {v.cy:f}"] + [" ".join(f"{x:f}" for x in row) for row in g]
    return "\n".join(rows) + "\n"


class RobotCarSink:
    """Frame sink writing a RobotCar session directory under ``base_dir``."""

    CAMERAS = ("left", "centre", "right")

    def __init__(self, drive: Drive, base_dir: str | Path) -> None:
        if drive.kind != "robotcar":
            raise SamplesError(f"a RobotCar session needs a robotcar drive, not {drive.kind!r}")
        self.drive = drive
        self.out = AtomicDir(Path(base_dir) / session_name(drive))
        for cam in self.CAMERAS:
            (self.out.path / "stereo" / cam).mkdir(parents=True)
        models = self.out.path / "models"
        models.mkdir()
        wide, narrow = drive.setup.baseline, drive.setup.narrow_baseline
        for name, offset in (("stereo_wide_left", 0.0), ("stereo_wide_right", wide),
                             ("stereo_narrow_left", 0.0), ("stereo_narrow_right", wide - narrow)):
            (models / f"{name}.txt").write_text(_model(drive, offset))
        (self.out.path / "extrinsics").mkdir()
        (self.out.path / "extrinsics" / "stereo.txt").write_text("0 0 0 0 0 0\n")
        self.lines: list[str] = []

    def add(self, frame: SyntheticFrame) -> None:
        import cv2

        stamp = frame.timestamp_ns // 1000
        images = {"left": frame.left, "centre": frame.views.get("centre"), "right": frame.right}
        for cam, rgb in images.items():
            if rgb is None:
                raise SamplesError(f"frame {frame.index} has no {cam!r} image")
            cv2.imwrite(str(self.out.path / "stereo" / cam / f"{stamp}.png"), bayer_gbrg(rgb))
        self.lines.append(f"{stamp} 1")

    def close(self) -> Path:
        (self.out.path / "stereo.timestamps").write_text("".join(line + "\n" for line in self.lines))
        return self.out.commit()

    def abort(self) -> None:
        self.out.abort()


def write_robotcar(drive: Drive, base_dir: str | Path) -> Path:
    """Render a robotcar-kind ``drive`` into a RobotCar session under ``base_dir``; returns the session dir."""
    from fleetmine.samples.writers.common import feed

    return feed(drive, [RobotCarSink(drive, base_dir)])[0]
