"""Types that flow between the mining steps (DESIGN.md 3.2).

Front end (depth -> ground -> proposals -> observations, ego-motion, classification) produces
``FrameData`` and ``Observation``; the back end (tracklets -> selection -> merging -> write-back)
consumes them. Coordinates: camera frame of the reference camera (KITTI: x right, y down,
z forward, metres); world frame = the camera frame of the first frame, chained by ego-motion.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration

if TYPE_CHECKING:
    from fleetmine.mining.frontend.ground import GroundMap

__all__ = [
    "Classifier",
    "FrameData",
    "GroundPlane",
    "Mask",
    "Observation",
    "ProposalGenerator",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True, eq=False)
class Mask:
    """A binary image mask stored as its bounding-box crop.

    Attributes:
        x0, y0: top-left pixel of the crop in the full image.
        crop: (h, w) bool array; pixel (y, x) of the image is ``crop[y - y0, x - x0]``.
        image_size: (height, width) of the full image.
    """

    x0: int
    y0: int
    crop: npt.NDArray[np.bool_]
    image_size: tuple[int, int]

    @classmethod
    def from_full(cls, full: npt.NDArray[np.bool_]) -> Mask:
        """From an (H, W) bool mask; an empty mask gives a 0x0 crop."""
        ys, xs = np.nonzero(full)
        if len(ys) == 0:
            return cls(x0=0, y0=0, crop=np.zeros((0, 0), bool), image_size=full.shape[:2])
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        return cls(x0=int(x0), y0=int(y0), crop=full[y0:y1, x0:x1].copy(), image_size=full.shape[:2])

    @cached_property
    def area(self) -> int:
        """Number of mask pixels (computed once: the crop is never modified)."""
        return int(np.count_nonzero(self.crop))

    @property
    def box(self) -> tuple[float, float, float, float]:
        """(x1, y1, x2, y2) pixels, x2/y2 exclusive."""
        h, w = self.crop.shape
        return (float(self.x0), float(self.y0), float(self.x0 + w), float(self.y0 + h))

    def to_full(self) -> npt.NDArray[np.bool_]:
        full = np.zeros(self.image_size, bool)
        h, w = self.crop.shape
        full[self.y0:self.y0 + h, self.x0:self.x0 + w] = self.crop
        return full

    def iou(self, other: Mask) -> float:
        """Intersection over union with another mask of the same image size."""
        ax1, ay1 = self.x0 + self.crop.shape[1], self.y0 + self.crop.shape[0]
        bx1, by1 = other.x0 + other.crop.shape[1], other.y0 + other.crop.shape[0]
        ix0, iy0, ix1, iy1 = max(self.x0, other.x0), max(self.y0, other.y0), min(ax1, bx1), min(ay1, by1)
        inter = 0
        if ix1 > ix0 and iy1 > iy0:
            a = self.crop[iy0 - self.y0:iy1 - self.y0, ix0 - self.x0:ix1 - self.x0]
            b = other.crop[iy0 - other.y0:iy1 - other.y0, ix0 - other.x0:ix1 - other.x0]
            inter = int(np.count_nonzero(a & b))
        union = self.area + other.area - inter
        return inter / union if union else 0.0


@dataclass(frozen=True, kw_only=True, eq=False)
class GroundPlane:
    """Plane n . p + d = 0 in the camera frame; ``n`` unit, n[1] < 0 (points up in KITTI axes).

    ``distance(p) = n . p + d`` is the signed height above ground (positive above).
    """

    normal: FloatArray
    offset: float

    def distance(self, points: npt.ArrayLike) -> FloatArray:
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset

    def project(self, points: npt.ArrayLike) -> FloatArray:
        pts = np.asarray(points, dtype=np.float64)
        return pts - np.outer(self.distance(pts), self.normal) if pts.ndim == 2 else pts - self.distance(pts) * self.normal


@dataclass(frozen=True, kw_only=True, eq=False)
class FrameData:
    """Everything the mining steps know about one frame.

    Attributes:
        index: 0-based frame index within the recording.
        timestamp_ns: log time of the reference image.
        camera: name of the reference camera (``cam_left`` / ``rgbd_front``).
        calibration: the reference camera's calibration.
        image: (H, W, 3) uint8 RGB of the reference camera.
        depth: (H, W) float32 metres, NaN where invalid.
        points: (H, W, 3) float32 organised point cloud (camera frame, NaN where invalid).
        ground: fitted ground plane (None if it could not be fitted and none came before).
        pose: (4, 4) camera -> world transform (world = first frame's camera), identity if unknown.
        disparity_sigma_px: disparity noise used for stereo covariances (0 for sensor depth).
        baseline: stereo baseline in metres (0 for sensor depth).
        ground_map: the terrain's height over ``ground`` on a bird's-eye grid (non-planar streets),
            or None (heights above ground are then measured from the plane).
        depth_border: (top, bottom, left, right) image rows / columns at the edges without any sensor
            depth (an RGB-D sensor's registered border band; ``frontend.border``), all 0 for stereo.
        prepared: work a proposal generator did ahead for this frame (its ``prepare``, run by the
            front end's background thread beside the previous frame's proposals), by key; empty
            when none was done (the generator then does it in ``propose``).
    """

    index: int
    timestamp_ns: int
    camera: str
    calibration: CameraCalibration
    image: npt.NDArray[np.uint8]
    depth: npt.NDArray[np.float32]
    points: npt.NDArray[np.float32]
    ground: GroundPlane | None
    pose: FloatArray = field(default_factory=lambda: np.eye(4))
    disparity_sigma_px: float = 0.5
    baseline: float = 0.0
    ground_map: GroundMap | None = None
    depth_border: tuple[int, int, int, int] = (0, 0, 0, 0)
    prepared: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)


@dataclass(frozen=True, kw_only=True, eq=False)
class Observation:
    """A category-agnostic object proposal lifted to 3D in one frame.

    Attributes:
        frame_index, timestamp_ns: the frame it belongs to.
        mask: image mask of the proposal.
        points: (N, 3) float32 camera-frame points of the mask (may be subsampled to <= 2000).
        position: (3,) per-axis median of ``points`` (camera frame).
        footpoint: (3,) ``position`` projected onto the ground plane.
        covariance: (3, 3) position covariance (stereo error propagation + prior).
        extent: (3,) width (x), height above ground, length (z), metres.
        score: objectness in [0, 1].
        class_posterior: (C,) posterior over the classifier's classes (set by classification), or None.
        glued: its mask was split into two glued neighbours (``frontend/glued.py``), which are
            proposals of their own beside it.
    """

    frame_index: int
    timestamp_ns: int
    mask: Mask
    points: npt.NDArray[np.float32]
    position: FloatArray
    footpoint: FloatArray
    covariance: FloatArray
    extent: FloatArray
    score: float
    class_posterior: npt.NDArray[np.float64] | None = None
    glued: bool = False

    @property
    def box(self) -> tuple[float, float, float, float]:
        return self.mask.box


@runtime_checkable
class ProposalGenerator(Protocol):
    """Turns one frame into category-agnostic observations (registry: ``mining.frontend.proposals``).

    A generator may also have ``prepare(frame) -> dict[str, Any]``: work that depends on the frame
    alone, which the front end then runs in its background thread (with decode, depth and ground)
    and hands to ``propose`` as ``frame.prepared``; ``propose`` must give the same result with or
    without it."""

    name: str

    def propose(self, frame: FrameData) -> list[Observation]: ...


@runtime_checkable
class Classifier(Protocol):
    """Gives a class posterior per observation (registry: ``mining.frontend.classify``).

    ``classes`` are the known class names; a posterior has ``len(classes) + 1`` entries, the last
    being background / unknown.
    """

    name: str
    classes: Sequence[str]

    def classify(self, frame: FrameData, observations: Sequence[Observation]) -> npt.NDArray[np.float64]:
        """(len(observations), len(classes) + 1) posteriors, rows summing to 1."""
        ...
