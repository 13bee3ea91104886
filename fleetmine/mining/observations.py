"""Proposal pixels -> 3D ``Observation`` (tracking.md 2.2 steps 3-6).

Position = per-axis median of the mask's valid 3D points; footpoint = position projected onto the
ground; covariance by first-order error propagation: for stereo
``Sigma = (F_L^T S^-1 F_L + F_R^T S^-1 F_R)^-1`` with S = 0.5 I px^2 (F = Jacobian of each
camera's projection), for sensor depth a per-pixel model (pixel noise laterally, a quadratic
depth-noise model along the ray); both plus CAMOT's prior +0.5 m^2 on var(x) and +0.18 on var(z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration
from fleetmine.mining.types import FrameData, GroundPlane, Mask, Observation

__all__ = ["GeometryFilter", "ObservationBuilder", "rgbd_covariance", "stereo_covariance"]

FloatArray = npt.NDArray[np.float64]
MAX_POINTS = 2000


def stereo_covariance(position: FloatArray, calibration: CameraCalibration, baseline: float, *,
                      pixel_variance: float = 0.5, prior: tuple[float, float, float] = (0.5, 0.0, 0.18)) -> FloatArray:
    """(3, 3) covariance of a triangulated point seen by a rectified pair (left camera frame)."""
    x, y, z = (float(v) for v in position)
    z = max(z, 1e-3)
    fx, fy = calibration.fx, calibration.fy
    info = np.zeros((3, 3))
    for xc in (x, x - baseline):  # left, right camera: same rotation, shifted by the baseline
        jac = np.array([[fx / z, 0.0, -fx * xc / z**2], [0.0, fy / z, -fy * y / z**2]])
        info += jac.T @ jac / pixel_variance
    cov = np.linalg.inv(info + 1e-12 * np.eye(3))
    return cov + np.diag(prior)


def rgbd_covariance(position: FloatArray, calibration: CameraCalibration, *, pixel_variance: float = 0.5,
                    depth_sigma: tuple[float, float] = (0.0012, 0.0019),
                    prior: tuple[float, float, float] = (0.5, 0.0, 0.18)) -> FloatArray:
    """(3, 3) covariance of a point from a depth sensor.

    Depth noise sigma_z = a + b (z - 0.4)^2 (Kinect-style structured-light model, metres);
    pixel noise propagates laterally through X = (u - cx) Z / fx.
    """
    x, y, z = (float(v) for v in position)
    z = max(z, 1e-3)
    fx, fy = calibration.fx, calibration.fy
    sz = depth_sigma[0] + depth_sigma[1] * (z - 0.4) ** 2
    # (u, v, Z) -> (X, Y, Z) with X = (u - cx) Z / fx: d/du = Z/fx, d/dZ = X/Z
    jac = np.array([[z / fx, 0.0, x / z], [0.0, z / fy, y / z], [0.0, 0.0, 1.0]])
    cov = jac @ np.diag([pixel_variance, pixel_variance, sz * sz]) @ jac.T
    return cov + np.diag(prior)


@dataclass(frozen=True, kw_only=True)
class GeometryFilter:
    """CAMOT's geometric checks (tracking.md 2.2 step 4 / 3 step 6), metres."""

    min_height_m: float = 0.1   # median point above ground
    max_height_m: float = 5.0
    max_lateral_m: float = 50.0
    max_depth_m: float = 60.0
    min_top_m: float = 0.3      # the highest point must reach this far above ground (CAMOT: 0.5)
    max_bottom_m: float = 2.0   # the lowest point must be this close to the ground
    min_points: int = 10

    def accepts(self, obs: Observation, ground: GroundPlane, heights: FloatArray) -> bool:
        h = float(ground.distance(obs.position))
        foot = obs.footpoint
        return (self.min_height_m < h < self.max_height_m and abs(foot[0]) < self.max_lateral_m
                and 0.0 < foot[2] < self.max_depth_m and len(heights) >= self.min_points
                and float(heights.max()) >= self.min_top_m and float(heights.min()) <= self.max_bottom_m)


class ObservationBuilder:
    """Builds observations from pixel sets of one frame; seeded point subsampling."""

    def __init__(self, geometry: GeometryFilter | None = None, *, seed: int = 0) -> None:
        self.geometry = geometry or GeometryFilter()
        self._rng = np.random.default_rng(seed)

    def covariance(self, frame: FrameData, position: FloatArray) -> FloatArray:
        if frame.baseline > 0:
            return stereo_covariance(position, frame.calibration, frame.baseline,
                                     pixel_variance=max(frame.disparity_sigma_px, 1e-3))
        return rgbd_covariance(position, frame.calibration)

    def build(self, frame: FrameData, pixels: npt.NDArray[np.intp], score: float, *,
              mask: Mask | None = None) -> Observation | None:
        """Observation of the flat pixel indices ``pixels`` (valid-depth pixels of the proposal).

        ``mask`` defaults to the pixel set itself; returns None when the geometric checks fail.
        """
        if frame.ground is None or len(pixels) < self.geometry.min_points:
            return None
        pts = frame.points.reshape(-1, 3)[pixels]
        pts = pts[np.isfinite(pts[:, 2])]
        if len(pts) < self.geometry.min_points:
            return None
        heights = frame.ground.distance(pts)
        stacked = np.column_stack([pts, heights])
        lo, mid, hi = np.quantile(stacked, [0.02, 0.5, 0.98], axis=0)
        position = mid[:3].astype(np.float64)
        if not self.geometry.min_height_m < float(frame.ground.distance(position)) < self.geometry.max_height_m:
            return None
        footpoint = frame.ground.project(position)
        extent = np.array([hi[0] - lo[0], max(float(hi[3]), 0.0), hi[2] - lo[2]])
        if mask is None:
            mask = mask_from_pixels(pixels, frame.depth.shape)
        if len(pts) > MAX_POINTS:
            pts = pts[np.sort(self._rng.choice(len(pts), MAX_POINTS, replace=False))]
        obs = Observation(frame_index=frame.index, timestamp_ns=frame.timestamp_ns, mask=mask,
                          points=np.ascontiguousarray(pts, dtype=np.float32), position=position,
                          footpoint=footpoint, covariance=self.covariance(frame, position), extent=extent,
                          score=float(np.clip(score, 0.0, 1.0)))
        return obs if self.geometry.accepts(obs, frame.ground, heights) else None


def mask_from_pixels(pixels: npt.NDArray[np.intp], image_size: tuple[int, int], *, close: int = 0) -> Mask:
    """A ``Mask`` from flat pixel indices of an (H, W) image; ``close`` > 0 fills holes of that radius."""
    h, w = image_size
    ys, xs = np.divmod(np.asarray(pixels), w)
    if len(ys) == 0:
        return Mask(x0=0, y0=0, crop=np.zeros((0, 0), bool), image_size=(h, w))
    y0, x0 = int(ys.min()), int(xs.min())
    crop = np.zeros((int(ys.max()) - y0 + 1, int(xs.max()) - x0 + 1), np.uint8)
    crop[ys - y0, xs - x0] = 1
    if close > 0:
        import cv2

        kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * close + 1, 2 * close + 1))
        padded = cv2.copyMakeBorder(crop, close, close, close, close, cv2.BORDER_CONSTANT, value=0)
        crop = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kernel)[close:-close, close:-close]
    return Mask(x0=x0, y0=y0, crop=crop.astype(bool), image_size=(h, w))
