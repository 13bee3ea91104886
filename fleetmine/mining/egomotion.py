"""Ego-motion: camera -> world poses from ``/tf`` when the recording has them, else stereo / RGB-D
visual odometry with OpenCV (FAST corners + pyramidal LK flow on the left image, 3D from depth,
``solvePnPRansac`` frame to frame, chained).

Poses are (4, 4) camera -> world matrices; the world frame is the camera frame of the first frame
(KITTI axes), as ``fleetmine.mining.types`` says.
"""

from __future__ import annotations

import bisect
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import Transform, matrix_to_quaternion, quaternion_to_matrix

__all__ = ["OdometryConfig", "PoseSource", "TfPoseSource", "VisualOdometry"]

log = logging.getLogger(__name__)
Matrix = npt.NDArray[np.float64]


@runtime_checkable
class PoseSource(Protocol):
    """Gives the camera -> world (4, 4) pose at a log time (world = first frame's camera)."""

    def pose(self, timestamp_ns: int) -> Matrix: ...


def _interpolate(a: Transform, b: Transform, t: int) -> Matrix:
    """Pose between two samples: linear translation, normalised-lerp rotation (small steps)."""
    if b.timestamp_ns == a.timestamp_ns:
        return a.matrix()
    w = (t - a.timestamp_ns) / (b.timestamp_ns - a.timestamp_ns)
    w = min(max(w, 0.0), 1.0)
    qa, qb = a.rotation, b.rotation if float(a.rotation @ b.rotation) >= 0 else -b.rotation
    m = np.eye(4)
    m[:3, :3] = quaternion_to_matrix((1 - w) * qa + w * qb)
    m[:3, 3] = (1 - w) * a.translation + w * b.translation
    return m


class TfPoseSource:
    """Poses from the recording's transforms: chains child -> parent up to the root (or ``world_frame``).

    Static transforms are constant; dynamic ones are interpolated at the query time (clamped at
    the ends). The first queried pose defines the world frame unless ``anchor_ns`` is given.
    """

    def __init__(self, transforms: Iterable[Transform], *, camera_frame: str, static: Iterable[Transform] = (),
                 world_frame: str | None = None, anchor_ns: int | None = None) -> None:
        self.camera_frame = camera_frame
        self._static = {t.child: t for t in static}
        self._dynamic: dict[str, list[Transform]] = {}
        for t in transforms:
            self._dynamic.setdefault(t.child, []).append(t)
        for series in self._dynamic.values():
            series.sort(key=lambda t: t.timestamp_ns)
        self._times = {k: [t.timestamp_ns for t in v] for k, v in self._dynamic.items()}
        self.world_frame = world_frame
        if camera_frame not in self._static and camera_frame not in self._dynamic:
            raise MiningError(f"the transforms have no frame {camera_frame!r}; frames: "
                              f"{sorted(set(self._static) | set(self._dynamic))}.")
        self._anchor_inv: Matrix | None = None
        if anchor_ns is not None:
            self._anchor_inv = np.linalg.inv(self.to_root(anchor_ns))

    @property
    def has_motion(self) -> bool:
        return bool(self._dynamic)

    def _link(self, child: str, t: int) -> tuple[str, Matrix] | None:
        if child in self._dynamic:
            series, times = self._dynamic[child], self._times[child]
            i = bisect.bisect_left(times, t)
            a, b = series[max(i - 1, 0)], series[min(i, len(series) - 1)]
            return a.parent, _interpolate(a, b, t)
        if child in self._static:
            s = self._static[child]
            return s.parent, s.matrix()
        return None

    def to_root(self, timestamp_ns: int) -> Matrix:
        """Camera -> root (or ``world_frame``) transform at a time."""
        frame, m = self.camera_frame, np.eye(4)
        for _ in range(64):
            if frame == self.world_frame:
                return m
            link = self._link(frame, timestamp_ns)
            if link is None:
                if self.world_frame is not None:
                    raise MiningError(f"no transform chain from {self.camera_frame!r} to {self.world_frame!r}.")
                return m
            frame, step = link
            m = step @ m
        raise MiningError(f"the transform tree above {self.camera_frame!r} has a cycle.")

    def pose(self, timestamp_ns: int) -> Matrix:
        current = self.to_root(timestamp_ns)
        if self._anchor_inv is None:
            self._anchor_inv = np.linalg.inv(current)
        return self._anchor_inv @ current


@dataclass(frozen=True, kw_only=True)
class OdometryConfig:
    """Frame-to-frame visual odometry settings."""

    max_corners: int = 800  # 1500 costs 1.6x the time for no lower drift on the synthetic drive
    quality: float = 0.005
    min_distance_px: int = 7
    max_depth_m: float = 40.0
    ransac_reprojection_px: float = 1.5
    ransac_iterations: int = 200
    min_inliers: int = 20
    seed: int = 0


class VisualOdometry:
    """Chained frame-to-frame VO from (grey image, depth) pairs; call ``update`` once per frame, in order."""

    def __init__(self, calibration: CameraCalibration, config: OdometryConfig | None = None) -> None:
        self.config = config or OdometryConfig()
        self.k = calibration.P[:, :3].copy()
        self._prev: tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]] | None = None
        self.current = np.eye(4)
        self.failures = 0

    def pose(self, timestamp_ns: int) -> Matrix:  # PoseSource: the latest pose
        return self.current.copy()

    def update(self, grey: npt.NDArray[np.uint8], depth_m: npt.NDArray[np.float32]) -> Matrix:
        """Pose of this frame (camera -> world); a failed step assumes no motion and is logged."""
        if self._prev is not None:
            step = self.relative(self._prev[0], self._prev[1], grey)
            if step is None:
                self.failures += 1
                log.warning("visual odometry lost track; assuming no motion for this frame")
            else:
                self.current = self.current @ step
        self._prev = (grey, depth_m)
        return self.current.copy()

    def relative(self, grey0: npt.NDArray[np.uint8], depth0: npt.NDArray[np.float32],
                 grey1: npt.NDArray[np.uint8]) -> Matrix | None:
        """Camera-1 -> camera-0 transform (4, 4), or None when too few features survive."""
        c = self.config
        corners = cv2.goodFeaturesToTrack(grey0, c.max_corners, c.quality, c.min_distance_px)
        if corners is None or len(corners) < c.min_inliers:
            return None
        p0 = corners.reshape(-1, 2)
        ui, vi = np.round(p0[:, 0]).astype(int), np.round(p0[:, 1]).astype(int)
        z = depth0[np.clip(vi, 0, depth0.shape[0] - 1), np.clip(ui, 0, depth0.shape[1] - 1)]
        ok = np.isfinite(z) & (z < c.max_depth_m)
        p0, z = p0[ok], z[ok]
        if len(p0) < c.min_inliers:
            return None
        p1, status, _ = cv2.calcOpticalFlowPyrLK(grey0, grey1, p0.astype(np.float32).reshape(-1, 1, 2), None,
                                                 winSize=(21, 21), maxLevel=3)
        good = status.reshape(-1) == 1
        p0, p1, z = p0[good], p1.reshape(-1, 2)[good], z[good]
        if len(p0) < c.min_inliers:
            return None
        fx, fy, cx, cy = self.k[0, 0], self.k[1, 1], self.k[0, 2], self.k[1, 2]
        obj = np.stack([(p0[:, 0] - cx) * z / fx, (p0[:, 1] - cy) * z / fy, z], axis=1).astype(np.float64)
        cv2.setRNGSeed(c.seed)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj, p1.astype(np.float64), self.k, None, iterationsCount=c.ransac_iterations,
            reprojectionError=c.ransac_reprojection_px, confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok or inliers is None or len(inliers) < c.min_inliers:
            return None
        idx = inliers.reshape(-1)
        rvec, tvec = cv2.solvePnPRefineLM(obj[idx], p1[idx].astype(np.float64), self.k, None, rvec, tvec)
        m = np.eye(4)  # maps camera-0 points into camera 1
        m[:3, :3], _ = cv2.Rodrigues(rvec)
        m[:3, 3] = tvec.reshape(-1)
        return np.linalg.inv(m)


def poses_from_matrices(matrices: Iterable[Matrix], *, parent: str, child: str, times: Iterable[int]) -> list[Transform]:
    """Transforms from (4, 4) matrices (helper for tests and writers)."""
    return [Transform(parent=parent, child=child, timestamp_ns=int(t), translation=np.asarray(m)[:3, 3].copy(),
                      rotation=matrix_to_quaternion(np.asarray(m)[:3, :3])) for m, t in zip(matrices, times)]
