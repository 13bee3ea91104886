"""Per-frame observation context, mask prediction and gated association (tracking.md 2.4, 2.5).

``FrameContext`` holds one frame's observations in the arrays the tracker needs (world
footpoints, ground-plane covariances, boxes) and the observation-to-observation mask IoU that
tracklet NMS and selection share. ``predict_mask`` moves a hypothesis' 3D points into a frame and
rasterises them; ``associate`` scores hypotheses against observations with CAMOT's gates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from fleetmine.mining.config import TrackletConfig
from fleetmine.mining.types import FrameData, Mask, Observation

__all__ = ["Association", "FrameContext", "associate", "box_iou_matrix", "predict_mask"]

FloatArray = npt.NDArray[np.float64]


def box_iou_matrix(a: FloatArray, b: FloatArray) -> FloatArray:
    """(len(a), len(b)) IoU of (x1, y1, x2, y2) boxes (x2/y2 exclusive)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    ix = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = ix * iy
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


@dataclass(eq=False)
class FrameContext:
    """One frame's observations as arrays, world frame = ``frame.pose`` applied to camera points.

    Attributes:
        frame: the frame's data (pose: camera -> world).
        observations: the frame's observations, indexed 0..n-1 everywhere below.
        boxes: (n, 4) observation boxes.
        foot_world: (n, 3) footpoints in the world frame.
        cov_world: (n, 3, 3) position covariances rotated into the world frame.
        ground_inv: (n, 2, 2) inverse of the (x, z) covariance + prior, for the motion gate.
        ground_norm: (n,) ``1 / (2 pi sqrt(det))`` of the same covariance.
        overlap: obs index pair (i < j) -> mask IoU, for pairs whose boxes overlap (IoU > 0.1).
    """

    frame: FrameData
    observations: list[Observation]
    cov_prior: float
    boxes: FloatArray = field(init=False)
    foot_world: FloatArray = field(init=False)
    cov_world: FloatArray = field(init=False)
    ground_inv: FloatArray = field(init=False)
    ground_norm: FloatArray = field(init=False)
    overlap: dict[tuple[int, int], float] = field(init=False)
    pose_inv: FloatArray = field(init=False)
    _points_world: dict[int, FloatArray] = field(init=False, default_factory=dict)
    _dense: FloatArray | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        obs, pose = self.observations, np.asarray(self.frame.pose, dtype=np.float64)
        self.pose_inv = np.linalg.inv(pose)
        rot, trans = pose[:3, :3], pose[:3, 3]
        self.boxes = np.array([o.box for o in obs], dtype=np.float64).reshape(-1, 4)
        feet = np.array([o.footpoint for o in obs], dtype=np.float64).reshape(-1, 3)
        self.foot_world = feet @ rot.T + trans
        covs = np.array([o.covariance for o in obs], dtype=np.float64).reshape(-1, 3, 3)
        self.cov_world = rot[None] @ covs @ rot.T[None]
        ground = self.cov_world[:, [0, 2]][:, :, [0, 2]] + self.cov_prior * np.eye(2)[None]
        self.ground_inv = np.linalg.inv(ground) if len(obs) else np.zeros((0, 2, 2))
        self.ground_norm = 1.0 / (2.0 * math.pi * np.sqrt(np.linalg.det(ground))) if len(obs) else np.zeros(0)
        self.overlap = self._pairwise_overlap()

    @property
    def index(self) -> int:
        return self.frame.index

    def _pairwise_overlap(self) -> dict[tuple[int, int], float]:
        n = len(self.observations)
        if n < 2:
            return {}
        ious = box_iou_matrix(self.boxes, self.boxes)
        rows, cols = np.nonzero(np.triu(ious > 0.1, k=1))
        masks = [o.mask for o in self.observations]
        return {(int(i), int(j)): masks[i].iou(masks[j]) for i, j in zip(rows, cols, strict=True)}

    def mask_iou(self, i: int, j: int) -> float:
        """Mask IoU of observations i and j (1 for i == j, 0 when their boxes barely overlap)."""
        if i == j:
            return 1.0
        return self.overlap.get((i, j) if i < j else (j, i), 0.0)

    def iou_dense(self) -> FloatArray:
        """(n, n) observation mask IoU (1 on the diagonal), built once from ``overlap``."""
        if self._dense is None:
            n = len(self.observations)
            dense = np.eye(n)
            for (i, j), v in self.overlap.items():
                dense[i, j] = dense[j, i] = v
            self._dense = dense
        return self._dense

    def points_world(self, i: int, outlier_distance: float) -> FloatArray:
        """Observation i's 3D points in the world frame, without (x, z) Mahalanobis outliers."""
        cached = self._points_world.get(i)
        if cached is not None:
            return cached
        o = self.observations[i]
        pts = np.asarray(o.points, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) > 3 and outlier_distance > 0:
            cov = np.asarray(o.covariance)[np.ix_([0, 2], [0, 2])]
            diff = pts[:, [0, 2]] - np.asarray(o.position)[[0, 2]]
            d2 = np.einsum("ni,ij,nj->n", diff, np.linalg.inv(cov), diff)
            keep = d2 < outlier_distance ** 2
            if keep.sum() > 3:
                pts = pts[keep]
        pose = self.frame.pose
        world = pts @ pose[:3, :3].T + pose[:3, 3]
        self._points_world[i] = world
        return world


def predict_mask(points_world: FloatArray, context: FrameContext, *, kernel: int,
                 spacing: float = 1.0) -> tuple[Mask, FloatArray] | None:
    """Project world points into ``context``'s camera, rasterise and close (2.5).

    ``spacing`` is the expected pixel distance between neighbouring projected points (>1 when
    the points were subsampled); the closing kernel half-size is ``max(kernel, ceil(spacing))``.
    Returns the mask and the camera-frame points, or None when no point lands in the image.
    """
    calib = context.frame.calibration
    cam = points_world @ context.pose_inv[:3, :3].T + context.pose_inv[:3, 3]
    cam = cam[cam[:, 2] > 0.1]
    if len(cam) == 0:
        return None
    homo = cam @ calib.P[:, :3].T + calib.P[:, 3]
    u = np.floor(homo[:, 0] / homo[:, 2]).astype(np.int64)
    v = np.floor(homo[:, 1] / homo[:, 2]).astype(np.int64)
    height, width = calib.height, calib.width
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    if not inside.any():
        return None
    u, v = u[inside], v[inside]
    k = max(kernel, math.ceil(spacing))
    x0, y0 = max(int(u.min()) - k, 0), max(int(v.min()) - k, 0)
    x1, y1 = min(int(u.max()) + k + 1, width), min(int(v.max()) + k + 1, height)
    crop = np.zeros((y1 - y0, x1 - x0), np.uint8)
    crop[v - y0, u - x0] = 1
    if k > 0:
        element = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * k + 1, 2 * k + 1))
        crop = cv2.morphologyEx(crop, cv2.MORPH_CLOSE, element, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    mask = Mask(x0=x0, y0=y0, crop=crop.astype(bool), image_size=(height, width))
    return mask, cam[inside]


@dataclass(frozen=True, kw_only=True)
class Association:
    """The chosen observation of one hypothesis and the data CAMOT stores with it."""

    obs: int
    score: float
    mask_iou: float
    likelihood: float
    mahalanobis_sq: float


def _size_similarity(prev: FloatArray, boxes: FloatArray) -> FloatArray:
    w0, h0 = prev[2] - prev[0], prev[3] - prev[1]
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    return 1.0 - np.abs(h - h0) / (2 * (h + h0) + 1e-9) - np.abs(w - w0) / (2 * (w + w0) + 1e-9)


def associate(mask: Mask, ground_xz: FloatArray, prev_box: FloatArray, context: FrameContext,
              config: TrackletConfig) -> Association | None:
    """The best observation for one predicted hypothesis, or None when no observation passes.

    Args:
        mask: the hypothesis' predicted mask in this frame.
        ground_xz: the predicted world (x, z) of the Kalman filter.
        prev_box: the hypothesis' box in the previous frame it visited (size-similarity gate).
    """
    n = len(context.observations)
    if n == 0:
        return None
    box_iou = box_iou_matrix(np.asarray(mask.box)[None], context.boxes)[0]
    diff = context.foot_world[:, [0, 2]] - ground_xz[None]
    d2 = np.einsum("ni,nij,nj->n", diff, context.ground_inv, diff)
    gate = (box_iou > config.gate_box_iou) & (d2 < config.gate_mahalanobis ** 2)
    gate &= _size_similarity(prev_box, context.boxes) > config.gate_size_similarity
    best: Association | None = None
    for i in np.flatnonzero(gate):
        miou = mask.iou(context.observations[i].mask)
        if miou <= config.gate_mask_iou:
            continue
        likelihood = float(np.exp(-0.5 * d2[i]) * context.ground_norm[i])
        score = miou * likelihood
        if score > config.min_association_score and (best is None or score > best.score):
            best = Association(obs=int(i), score=score, mask_iou=miou, likelihood=likelihood,
                               mahalanobis_sq=float(d2[i]))
    return best
