"""Camera set-ups of the synthetic drives: KITTI-like stereo, RobotCar-like Bumblebee stereo, RGB-D.

``full`` sizes follow the real sensors; ``small`` ones scale the image (and focal length) for
fast tests. Baselines, heights above the ground and frame rates are the sensors' own.
"""

from __future__ import annotations

from dataclasses import dataclass

from fleetmine.core import CameraCalibration, SamplesError, StereoRig
from fleetmine.samples.render import View

__all__ = ["KINDS", "SIZES", "Setup", "setup"]

KINDS = ("kitti", "robotcar", "rgbd")
SIZES = ("small", "full")


@dataclass(frozen=True, kw_only=True)
class Setup:
    """Sensor set-up of one drive kind and size.

    Attributes:
        kind, size: as given to ``generate``.
        view: the reference camera's image size and intrinsics.
        baseline: stereo baseline (m), 0 for RGB-D; ``narrow_baseline`` is the RobotCar centre camera.
        height: camera height above the ground (m).
        fps: frame rate (Hz).
        speed: nominal ego speed (m/s).
        scale: image size relative to the full size.
    """

    kind: str
    size: str
    view: View
    baseline: float
    height: float
    fps: float
    speed: tuple[float, float]
    scale: float
    narrow_baseline: float = 0.0

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.fps)

    def calibration(self, frame_id: str, offset: float = 0.0) -> CameraCalibration:
        """Rectified calibration of a camera ``offset`` metres right of the reference camera."""
        v = self.view
        return CameraCalibration.pinhole(frame_id=frame_id, width=v.width, height=v.height, fx=v.fx, fy=v.fy,
                                         cx=v.cx, cy=v.cy, tx=-v.fx * offset)

    def rig(self) -> StereoRig | None:
        if self.baseline <= 0:
            return None
        return StereoRig(left=self.calibration("cam_left"), right=self.calibration("cam_right", self.baseline))


def _scaled(width: int, height: int, f: float, cx: float, cy: float, s: float) -> View:
    """Intrinsics for an image scaled by ``s`` (pixel centres at integer coordinates)."""
    w, h = round(width * s), round(height * s)
    sx, sy = w / width, h / height
    return View(width=w, height=h, fx=f * sx, fy=f * sy, cx=(cx + 0.5) * sx - 0.5, cy=(cy + 0.5) * sy - 0.5)


def setup(kind: str, size: str) -> Setup:
    """The sensor set-up of ``kind`` (kitti, robotcar, rgbd) at ``size`` (small, full)."""
    if kind not in KINDS:
        raise SamplesError(f"unknown drive kind {kind!r}; choose one of {', '.join(KINDS)}")
    if size not in SIZES:
        raise SamplesError(f"unknown size {size!r}; choose one of {', '.join(SIZES)}")
    if kind == "kitti":
        s = 1.0 if size == "full" else 1 / 3
        return Setup(kind=kind, size=size, view=_scaled(1242, 375, 721.5377, 609.5593, 172.854, s), baseline=0.54,
                     height=1.65, fps=10.0, speed=(8.0, 12.0), scale=s)
    if kind == "robotcar":
        s = 1.0 if size == "full" else 0.25
        return Setup(kind=kind, size=size, view=_scaled(1280, 960, 983.044006, 643.646973, 493.378998, s),
                     baseline=0.239983, narrow_baseline=0.119997, height=1.9, fps=16.0, speed=(6.0, 10.0), scale=s)
    s = 1.0 if size == "full" else 0.5
    return Setup(kind=kind, size=size, view=_scaled(640, 480, 525.0, 319.5, 239.5, s), baseline=0.0,
                 height=1.35, fps=15.0, speed=(0.6, 1.0), scale=s)
