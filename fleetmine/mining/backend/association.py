"""Per-frame observation context, mask prediction and gated association (tracking.md 2.4, 2.5).

``FrameContext`` holds one frame's observations in the arrays the tracker needs (world
footpoints, ground-plane covariances, boxes) and the observation-to-observation mask IoU that
tracklet NMS and selection share. ``project_many`` + ``rasterise`` predict hypotheses' masks
from their moved 3D points; ``gate_many`` applies CAMOT's cheap gates (on the projected boxes,
which equal the closed masks' boxes) so that masks are rasterised and compared only where needed;
``associate`` picks the best candidate by mask IoU x motion likelihood. The tracker calls the
``_many`` functions for all hypotheses between two frames at once.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from fleetmine.core.geometry import box_iou_matrix
from fleetmine.mining.config import TrackletConfig
from fleetmine.mining.types import FrameData, Mask, Observation

__all__ = ["Association", "Candidates", "FrameContext", "PointSpacing", "Projection", "associate", "box_iou_matrix",
           "close_binary", "gate_many", "project_many", "rasterise"]

FloatArray = npt.NDArray[np.float64]


@dataclass(eq=False)
class FrameContext:
    """One frame's observations as arrays, world frame = ``frame.pose`` applied to camera points.

    Attributes:
        frame: the frame's data (pose: camera -> world).
        observations: the frame's observations, indexed 0..n-1 everywhere below.
        boxes: (n, 4) observation boxes; ``areas`` (n,) their mask pixel counts.
        foot_world: (n, 3) footpoints in the world frame.
        cov_world: (n, 3, 3) position covariances rotated into the world frame.
        ground_inv: (n, 2, 2) inverse of the (x, z) covariance + prior, for the motion gate.
        ground_norm: (n,) ``1 / (2 pi sqrt(det))`` of the same covariance.
        projection: (3, 4) world -> pixel matrix ``P @ pose^-1``.
    Observation pair mask IoUs are computed on demand (pairs with box IoU > 0.1) and cached.
    """

    frame: FrameData
    observations: list[Observation]
    cov_prior: float
    max_points: int = 500
    outlier_distance: float = 10.0
    boxes: FloatArray = field(init=False)
    areas: FloatArray = field(init=False)
    foot_world: FloatArray = field(init=False)
    cov_world: FloatArray = field(init=False)
    ground_inv: FloatArray = field(init=False)
    ground_norm: FloatArray = field(init=False)
    pose_inv: FloatArray = field(init=False)
    projection: FloatArray = field(init=False)
    ground_xz: FloatArray = field(init=False)
    _inv_terms: tuple[FloatArray, FloatArray, FloatArray] = field(init=False)
    _ground_cov: FloatArray = field(init=False)
    _box_wh: FloatArray = field(init=False)
    _overlap: dict[tuple[int, int], float] = field(init=False, default_factory=dict)
    _points_world: dict[int, FloatArray] = field(init=False, default_factory=dict)
    _spacing: dict[int, PointSpacing] = field(init=False, default_factory=dict)
    _cap_det: float | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        obs, pose = self.observations, np.asarray(self.frame.pose, dtype=np.float64)
        self.pose_inv = np.linalg.inv(pose)
        self.projection = self.frame.calibration.P @ self.pose_inv
        rot, trans = pose[:3, :3], pose[:3, 3]
        self.boxes = np.array([o.box for o in obs], dtype=np.float64).reshape(-1, 4)
        self.areas = np.array([o.mask.area for o in obs], dtype=np.float64)
        feet = np.array([o.footpoint for o in obs], dtype=np.float64).reshape(-1, 3)
        self.foot_world = feet @ rot.T + trans
        covs = np.array([o.covariance for o in obs], dtype=np.float64).reshape(-1, 3, 3)
        self.cov_world = rot[None] @ covs @ rot.T[None]
        ground = self.cov_world[:, [0, 2]][:, :, [0, 2]] + self.cov_prior * np.eye(2)[None]
        self._ground_cov = ground
        self.ground_inv = np.linalg.inv(ground) if len(obs) else np.zeros((0, 2, 2))
        self.ground_norm = 1.0 / (2.0 * math.pi * np.sqrt(np.linalg.det(ground))) if len(obs) else np.zeros(0)
        self.ground_xz = self.foot_world[:, [0, 2]].T.copy()  # (2, n)
        self._inv_terms = (self.ground_inv[:, 0, 0].copy(), 2.0 * self.ground_inv[:, 0, 1], self.ground_inv[:, 1, 1].copy())
        wh = np.stack([self.boxes[:, 2] - self.boxes[:, 0], self.boxes[:, 3] - self.boxes[:, 1]])
        self._box_wh = wh

    @property
    def index(self) -> int:
        return self.frame.index

    def mask_iou(self, i: int, j: int) -> float:
        """Mask IoU of observations i and j (1 for i == j, 0 when their boxes barely overlap)."""
        if i == j:
            return 1.0
        key = (i, j) if i < j else (j, i)
        value = self._overlap.get(key)
        if value is None:
            if box_iou_matrix(self.boxes[i], self.boxes[j])[0, 0] > 0.1:
                value = self.observations[i].mask.iou(self.observations[j].mask)
            else:
                value = 0.0
            self._overlap[key] = value
        return value

    def iou_submatrix(self, idx: npt.NDArray[np.int64]) -> FloatArray:
        """(k, k) mask IoU among the observations ``idx`` (1 on equal indices)."""
        k = len(idx)
        out = (idx[:, None] == idx[None, :]).astype(np.float64)
        touching = box_iou_matrix(self.boxes[idx], self.boxes[idx]) > 0.1
        for a, b in zip(*np.nonzero(np.triu(touching, k=1)), strict=True):
            if idx[a] != idx[b]:
                out[a, b] = out[b, a] = self.mask_iou(int(idx[a]), int(idx[b]))
        return out if k else np.zeros((0, 0))

    def spacing(self, i: int) -> PointSpacing:
        """How densely observation i's prediction points (``points_world``) cover its mask."""
        cached = self._spacing.get(i)
        if cached is None:
            o = self.observations[i]
            pts = np.asarray(o.points, dtype=np.float64).reshape(-1, 3)
            finite = pts[np.isfinite(pts[:, 2]), 2]
            depth = float(finite.mean()) if len(finite) else float(o.position[2])
            cached = self._spacing[i] = PointSpacing.of(o.mask, len(self.points_world(i)), depth)
        return cached

    def points_world(self, i: int) -> FloatArray:
        """Observation i's 3D points in the world frame: at most ``max_points`` (evenly strided),
        without points farther than ``outlier_distance`` (x, z Mahalanobis) from the median."""
        cached = self._points_world.get(i)
        if cached is None:
            self.prepare_points([i])
            cached = self._points_world[i]
        return cached

    def prepare_points(self, indices: list[int]) -> None:
        """Compute ``points_world`` for many observations at once (vectorised over all of them)."""
        todo = [i for i in indices if i not in self._points_world]
        if not todo:
            return
        chunks, owners = [], []
        for k, i in enumerate(todo):
            pts = np.asarray(self.observations[i].points, dtype=np.float64).reshape(-1, 3)
            if len(pts) > self.max_points:
                pts = pts[np.linspace(0, len(pts) - 1, self.max_points).astype(np.intp)]
            chunks.append(pts)
            owners.append(np.full(len(pts), k))
        pts, owner = np.concatenate(chunks), np.concatenate(owners)
        finite = np.flatnonzero(np.isfinite(pts).all(axis=1))  # index arrays: faster than boolean row masks
        pts, owner = np.take(pts, finite, axis=0), owner[finite]
        keep = np.ones(len(pts), bool)
        if self.outlier_distance > 0 and len(pts):
            cov = np.array([self.observations[i].covariance for i in todo])
            pos = np.array([self.observations[i].position for i in todo], dtype=np.float64)
            sxx, sxz, szz = cov[:, 0, 0][owner], cov[:, 0, 2][owner], cov[:, 2, 2][owner]
            det = np.maximum(sxx * szz - sxz * sxz, 1e-12)
            dx, dz = pts[:, 0] - pos[owner, 0], pts[:, 2] - pos[owner, 2]
            inlier = (szz * dx * dx - 2.0 * sxz * dx * dz + sxx * dz * dz) / det < self.outlier_distance ** 2
            total = np.bincount(owner, minlength=len(todo))
            kept = np.bincount(owner[inlier], minlength=len(todo))
            apply = (total > 3) & (kept > 3)  # as per observation: filter only when > 3 points remain
            keep = inlier | ~apply[owner]
        keep = np.flatnonzero(keep)
        pts, owner = np.take(pts, keep, axis=0), owner[keep]
        pose = self.frame.pose
        world = pts @ pose[:3, :3].T + pose[:3, 3]
        bounds = np.searchsorted(owner, np.arange(len(todo) + 1))
        for k, i in enumerate(todo):
            self._points_world[i] = world[bounds[k]:bounds[k + 1]]


@dataclass(frozen=True, kw_only=True, eq=False)
class Projection:
    """World points projected into a frame: integer pixels (inside the image) and their box."""

    u: npt.NDArray[np.int64]
    v: npt.NDArray[np.int64]
    box: FloatArray  # (4,) x1 y1 x2 y2, x2/y2 exclusive
    mean_camera: FloatArray  # (3,) mean camera-frame point


def project_many(points: list[FloatArray], context: FrameContext) -> list[Projection | None]:
    """Project several sets of world points into ``context``'s image with one matrix product: per
    set the pixels (integer, inside the image) of its points in front of the camera (z > 0.1 m),
    their box and the mean camera-frame point (of at most ~50, evenly strided); None for a set
    with no point in the image."""
    if not points:
        return []
    calib = context.frame.calibration
    sizes = np.array([len(p) for p in points])
    pts = np.concatenate(points)
    homo = pts @ context.projection[:, :3].T + context.projection[:, 3]
    z = homo[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uf, vf = homo[:, 0] / z, homo[:, 1] / z
    ok = (z > 0.1) & (uf >= 0) & (uf < calib.width) & (vf >= 0) & (vf < calib.height)
    ok = np.flatnonzero(ok)  # index arrays: faster than boolean masks
    owner = np.repeat(np.arange(len(points)), sizes)[ok]
    u, v, inside_pts = uf[ok].astype(np.int64), vf[ok].astype(np.int64), np.take(pts, ok, axis=0)
    bounds = np.searchsorted(owner, np.arange(len(points) + 1))
    counts = np.diff(bounds)
    hit = np.flatnonzero(counts > 0)
    boxes = np.zeros((len(points), 4))
    if len(hit):
        starts = bounds[hit]
        boxes[hit] = np.stack([np.minimum.reduceat(u, starts), np.minimum.reduceat(v, starts),
                               np.maximum.reduceat(u, starts) + 1, np.maximum.reduceat(v, starts) + 1], axis=1)
    rot, trans = context.pose_inv[:3, :3], context.pose_inv[:3, 3]
    out: list[Projection | None] = [None] * len(points)
    for k in hit.tolist():
        lo, hi = bounds[k], bounds[k + 1]
        cam = inside_pts[lo:hi][:: max(1, int(counts[k]) // 50)]
        out[k] = Projection(u=u[lo:hi], v=v[lo:hi], box=boxes[k], mean_camera=(cam @ rot.T + trans).mean(axis=0))
    return out


def gate_many(boxes: FloatArray, ground_xz: FloatArray, prev_boxes: FloatArray, context: FrameContext,
              config: TrackletConfig, prediction_cov: FloatArray | None = None) -> list[Candidates]:
    """The box-IoU, Mahalanobis and size-similarity gates of 2.4 (all but mask IoU), and the motion
    likelihood above the minimum score (score = mask IoU x likelihood cannot pass otherwise), for m
    predictions at once: (m, 4) predicted boxes, (m, 2) world ground positions, (m, 4) boxes in the
    previous frame. The Mahalanobis distance uses the observation's ground covariance + prior,
    plus the prediction's (m, 2, 2) ``prediction_cov`` when given. The likelihood's normaliser
    ``1 / (2 pi sqrt(det))`` uses ``min(det, config.likelihood_max_det)`` (when > 0): far stereo
    observations, whose covariance grows with z^4, are not scored below the minimum for their noise."""
    m = len(boxes)
    if len(context.observations) == 0 or m == 0:
        return [Candidates(index=np.zeros(0, np.int64), mahalanobis_sq=np.zeros(0), likelihood=np.zeros(0))
                for _ in range(m)]
    dx = context.ground_xz[0][None, :] - ground_xz[:, 0:1]
    dz = context.ground_xz[1][None, :] - ground_xz[:, 1:2]
    if prediction_cov is None:
        a, b2, c = context._inv_terms
        d2, norm = a * dx * dx + b2 * dx * dz + c * dz * dz, context.ground_norm[None, :]
    else:
        cov = context._ground_cov
        sxx = cov[None, :, 0, 0] + prediction_cov[:, 0, 0:1]
        sxz = cov[None, :, 0, 1] + prediction_cov[:, 0, 1:2]
        szz = cov[None, :, 1, 1] + prediction_cov[:, 1, 1:2]
        det = sxx * szz - sxz * sxz
        d2 = (szz * dx * dx - 2.0 * sxz * dx * dz + sxx * dz * dz) / det
        norm = 1.0 / (2.0 * math.pi * np.sqrt(det))
    max_det = likelihood_cap(context, config)
    if max_det > 0:  # range-aware: far stereo observations are not penalised for their noise
        norm = np.maximum(norm, 1.0 / (2.0 * math.pi * math.sqrt(max_det)))
    with np.errstate(under="ignore"):
        lik = np.exp(-0.5 * d2) * norm
    b = context.boxes
    iw = np.minimum(b[None, :, 2], boxes[:, 2:3]) - np.maximum(b[None, :, 0], boxes[:, 0:1])
    ih = np.minimum(b[None, :, 3], boxes[:, 3:4]) - np.maximum(b[None, :, 1], boxes[:, 1:2])
    inter = np.where((iw > 0) & (ih > 0), iw * ih, 0.0)
    w, h = context._box_wh[0][None, :], context._box_wh[1][None, :]
    union = w * h + ((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))[:, None] - inter
    w0, h0 = (prev_boxes[:, 2] - prev_boxes[:, 0])[:, None], (prev_boxes[:, 3] - prev_boxes[:, 1])[:, None]
    size = 1.0 - np.abs(h - h0) / (2 * (h + h0) + 1e-9) - np.abs(w - w0) / (2 * (w + w0) + 1e-9)
    ok = ((d2 < config.gate_mahalanobis ** 2) & (lik > config.min_association_score)
          & (inter > config.gate_box_iou * union) & (size > config.gate_size_similarity))
    out = []
    for row in range(m):
        idx = np.flatnonzero(ok[row])
        out.append(Candidates(index=idx, mahalanobis_sq=d2[row, idx], likelihood=lik[row, idx]))
    return out


def likelihood_cap(context: FrameContext, config: TrackletConfig) -> float:
    """The largest ground-plane covariance determinant (m^4) the motion likelihood's normaliser
    uses; 0 = none. ``likelihood_max_det``; with ``likelihood_cap_disparity_px`` > 0 on a stereo
    frame, the determinant of the covariance (+ prior) the front end gives a point straight ahead at
    that disparity where that is smaller. Depth noise grows with z^2 / (f b), so the one cap in m^4
    is reached at 37 m on KITTI (f b = 390 px m) but at 28 m on RobotCar (236); a disparity is the
    same point of the noise curve on every rig. It is at least ``likelihood_cap_min_det``: a
    low-resolution rig would reach it within a few metres. Computed once per frame."""
    if config.likelihood_cap_disparity_px <= 0 or context.frame.baseline <= 0:
        return config.likelihood_max_det
    if context._cap_det is None:
        from fleetmine.mining.frontend.observations import stereo_covariances

        calib, baseline = context.frame.calibration, context.frame.baseline
        z = calib.fx * baseline / config.likelihood_cap_disparity_px
        cov = stereo_covariances(np.array([[0.0, 0.0, z]]), calib, baseline,
                                 pixel_variance=max(context.frame.disparity_sigma_px, 1e-3))[0]
        det = float(np.linalg.det(cov[[0, 2]][:, [0, 2]] + context.cov_prior * np.eye(2)))
        context._cap_det = max(det, config.likelihood_cap_min_det)
        if config.likelihood_max_det > 0:
            context._cap_det = min(context._cap_det, config.likelihood_max_det)
    return context._cap_det


@dataclass(frozen=True, kw_only=True)
class PointSpacing:
    """How densely an observation's (subsampled) points cover its mask, in its own frame.

    Points are a raster-order stride of the mask's pixels, so neighbours are ``run`` pixels apart
    along a row and ``rows`` rows apart (1 when every row holds points); ``depth`` is their mean
    camera depth (m), which scales both gaps when the points are projected elsewhere.
    """

    run: float = 1.0
    rows: float = 1.0
    depth: float = 0.0

    @classmethod
    def of(cls, mask: Mask, n_points: int, depth: float) -> PointSpacing:
        stride = max(mask.area, 1) / max(n_points, 1)
        width = max(mask.crop.shape[1], 1)
        return cls(run=min(stride, width), rows=max(1.0, stride / width), depth=depth)


@functools.lru_cache(maxsize=256)
def _rect(kx: int, ky: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_RECT, (2 * kx + 1, 2 * ky + 1))


BOX_CLOSING_MIN_HALF = 16  # closing half-sizes from which running box sums beat OpenCV's morphology


def close_binary(crop: npt.NDArray[np.uint8], kx: int, ky: int) -> npt.NDArray[np.uint8]:
    """Morphological closing of a 0/1 uint8 image with a (2 kx + 1) x (2 ky + 1) rectangle, the
    image's outside counting as 0 (``cv2.morphologyEx`` with ``BORDER_CONSTANT``, value 0).

    OpenCV's rectangle morphology costs O(kx + ky) per pixel; the adaptive closing of sparse
    prediction points reaches half-widths of 100+ px, where one such call took ~1 ms. From
    ``BOX_CLOSING_MIN_HALF`` on the closing is computed from running box sums instead (O(1) per
    pixel): a pixel of the dilation is set when its window holds any set pixel, one of the erosion
    when its window of the dilation is full. The result is the same 0/1 image."""
    if max(kx, ky) < BOX_CLOSING_MIN_HALF:
        return cv2.morphologyEx(crop, cv2.MORPH_CLOSE, _rect(kx, ky), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    size = (2 * kx + 1, 2 * ky + 1)
    area = size[0] * size[1]
    depth = cv2.CV_16U if area <= np.iinfo(np.uint16).max else cv2.CV_32S
    dilated = (cv2.boxFilter(crop, depth, size, normalize=False, borderType=cv2.BORDER_CONSTANT) > 0).view(np.uint8)
    return (cv2.boxFilter(dilated, depth, size, normalize=False, borderType=cv2.BORDER_CONSTANT) == area).view(np.uint8)


def rasterise(projection: Projection, context: FrameContext, *, kernel: int,
              spacing: PointSpacing | None = None) -> Mask:
    """The projected points as a mask, closed with a rectangle (2.5).

    The closing half-sizes are ``kernel`` (CAMOT: 4) or, when larger, half the gaps between the
    projected points (``spacing`` scaled by the depth ratio), so that subsampled points still give
    a filled mask. Closing never leaves the points' bounding box: ``projection.box`` is the mask's box.
    """
    calib = context.frame.calibration
    u, v = projection.u, projection.v
    kx = ky = kernel
    if spacing is not None and spacing.depth > 0 and projection.mean_camera[2] > 0:
        scale = spacing.depth / float(projection.mean_camera[2])
        kx = max(kernel, math.ceil(spacing.run * scale / 2.0))
        ky = max(kernel, math.ceil(spacing.rows * scale / 2.0))
    x0, y0 = int(projection.box[0]), int(projection.box[1])
    w, h = int(projection.box[2]) - x0, int(projection.box[3]) - y0
    crop = np.zeros((h + 2 * ky, w + 2 * kx), np.uint8)
    crop.reshape(-1)[(v - y0 + ky) * crop.shape[1] + (u - x0 + kx)] = 1  # flat: faster than a 2D fancy assignment
    if kx > 0 or ky > 0:
        crop = close_binary(crop, kx, ky)
    return Mask(x0=x0, y0=y0, crop=crop[ky:ky + h, kx:kx + w].astype(bool), image_size=(calib.height, calib.width))


@dataclass(frozen=True, kw_only=True)
class Association:
    """The chosen observation of one hypothesis and the data CAMOT stores with it."""

    obs: int
    score: float
    mask_iou: float
    likelihood: float
    mahalanobis_sq: float


@dataclass(frozen=True, kw_only=True, eq=False)
class Candidates:
    """Observations that pass the box, motion and size gates for one predicted hypothesis."""

    index: npt.NDArray[np.int64]
    mahalanobis_sq: FloatArray
    likelihood: FloatArray


def associate(mask: Mask, candidates: Candidates, context: FrameContext, config: TrackletConfig) -> Association | None:
    """The best candidate by mask IoU x motion likelihood (mask IoU > gate, score > minimum)."""
    best: Association | None = None
    area = mask.area
    for i, d2, likelihood in zip(candidates.index, candidates.mahalanobis_sq, candidates.likelihood, strict=True):
        other = context.areas[i]
        if min(area, other) / max(area, other, 1) <= config.gate_mask_iou:
            continue  # IoU <= smaller / larger area: cannot pass the gate
        miou = mask.iou(context.observations[i].mask)
        if miou <= config.gate_mask_iou:
            continue
        score = miou * likelihood
        if score > config.min_association_score and (best is None or score > best.score):
            best = Association(obs=int(i), score=score, mask_iou=miou, likelihood=float(likelihood), mahalanobis_sq=float(d2))
    return best
