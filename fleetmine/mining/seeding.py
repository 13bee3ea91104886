"""Vectorised first backward step of tracklet initialisation (tracking.md 2.6 step 2).

Every unclaimed observation seeds a hypothesis that is tracked backwards and must associate in
each of the first ``early_reject_frames`` previous frames. A seed starts with zero velocity, so its
first backward prediction keeps its footpoint and its 3D points where they are: the exit-zone,
mask-size and gate tests of that step are evaluated here for all seeds of a frame at once, then
masks are rasterised and compared only for the seeds with gated candidates, exactly as
``TrackletTracker._steps`` would decide. Seeds whose first step does not associate are dropped
(early reject); the survivors go through the per-seed path unchanged.
"""

from __future__ import annotations

import numpy as np

from dataclasses import dataclass

from fleetmine.mining.association import Candidates, FrameContext, Projection, associate, box_iou_matrix, rasterise
from fleetmine.mining.config import TrackletConfig

__all__ = ["first_step_survivors"]


def _outside(ctx_prev: FrameContext, feet_world: np.ndarray, config: TrackletConfig) -> np.ndarray:
    cam = feet_world @ ctx_prev.pose_inv[:3, :3].T + ctx_prev.pose_inv[:3, 3]
    x, z = cam[:, 0], cam[:, 2]
    calib = ctx_prev.frame.calibration
    left, right = (0.0 - calib.cx) / calib.fx * z, (calib.width - calib.cx) / calib.fx * z
    return (z < config.exit_rear) | (z > config.exit_far) | (x < left - config.exit_lateral) | (x > right + config.exit_lateral)


@dataclass(frozen=True, kw_only=True, eq=False)
class _Projected:
    """All seeds' points projected into the previous frame at once."""

    boxes: np.ndarray  # (S, 4); NaN rows where no point lands in the image
    u: np.ndarray      # int pixel columns of the points inside the image, seed by seed
    v: np.ndarray
    bounds: np.ndarray  # (S + 1,) seed k's inside points are u[bounds[k]:bounds[k + 1]]
    cam_z: np.ndarray  # camera depth of the inside points

    def depth(self, k: int) -> float:
        """Mean camera depth of seed k's inside points, strided exactly as ``project_many`` does."""
        lo, hi = self.bounds[k], self.bounds[k + 1]
        return float(self.cam_z[lo:hi][:: max(1, (hi - lo) // 50)].mean())


def _project_all(ctx: FrameContext, ctx_prev: FrameContext, seeds: list[int]) -> _Projected:
    ctx.prepare_points(seeds)
    chunks = [ctx.points_world(i) for i in seeds]
    owner = np.concatenate([np.full(len(c), k) for k, c in enumerate(chunks)])
    pts = np.concatenate(chunks)
    homo = pts @ ctx_prev.projection[:, :3].T + ctx_prev.projection[:, 3]
    calib = ctx_prev.frame.calibration
    z = homo[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = homo[:, 0] / z, homo[:, 1] / z
    inside = (z > 0.1) & (u >= 0) & (u < calib.width) & (v >= 0) & (v < calib.height)
    owner, u, v = owner[inside], u[inside].astype(np.int64), v[inside].astype(np.int64)
    cam_z = pts[inside] @ ctx_prev.pose_inv[2, :3] + ctx_prev.pose_inv[2, 3]
    bounds = np.searchsorted(owner, np.arange(len(seeds) + 1))
    boxes = np.full((len(seeds), 4), np.nan)
    rows = np.flatnonzero(np.diff(bounds) > 0)
    if len(rows):
        starts = bounds[rows]
        boxes[rows] = np.stack([np.minimum.reduceat(u, starts), np.minimum.reduceat(v, starts),
                                np.maximum.reduceat(u, starts) + 1, np.maximum.reduceat(v, starts) + 1], axis=1)
    return _Projected(boxes=boxes, u=u, v=v, bounds=bounds, cam_z=cam_z)


def first_step_survivors(ctx: FrameContext, ctx_prev: FrameContext, seeds: list[int], config: TrackletConfig,
                         min_pixels: float) -> list[int]:
    """The seeds whose first backward step into ``ctx_prev`` associates (exactly as the per-seed
    path would decide it); the others would be rejected early."""
    if not seeds or config.gate_prediction_covariance or config.early_reject_frames < 1:
        return seeds
    if len(ctx_prev.observations) == 0:
        return []
    idx = np.asarray(seeds)
    feet = ctx.foot_world[idx]
    alive = ~_outside(ctx_prev, feet, config)
    proj = _project_all(ctx, ctx_prev, seeds)
    boxes = proj.boxes
    alive &= np.isfinite(boxes[:, 0])
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    alive &= np.nan_to_num(area, nan=0.0) > min_pixels
    if not alive.any():
        return []
    live = np.flatnonzero(alive)
    dx = ctx_prev.ground_xz[0][None, :] - feet[live, 0][:, None]
    dz = ctx_prev.ground_xz[1][None, :] - feet[live, 2][:, None]
    a, b2, c = ctx_prev._inv_terms
    d2 = a[None] * dx * dx + b2[None] * dx * dz + c[None] * dz * dz
    likelihood = np.exp(-0.5 * d2) * ctx_prev.ground_norm[None]
    ok = (d2 < config.gate_mahalanobis ** 2) & (likelihood > config.min_association_score)
    ok &= box_iou_matrix(boxes[live], ctx_prev.boxes) > config.gate_box_iou
    own = ctx.boxes[idx[live]]
    w0, h0 = (own[:, 2] - own[:, 0])[:, None], (own[:, 3] - own[:, 1])[:, None]
    w, h = ctx_prev._box_wh[0][None], ctx_prev._box_wh[1][None]
    size = 1.0 - np.abs(h - h0) / (2 * (h + h0) + 1e-9) - np.abs(w - w0) / (2 * (w + w0) + 1e-9)
    ok &= size > config.gate_size_similarity
    survivors = []
    for row in np.flatnonzero(ok.any(axis=1)):
        k = int(live[row])
        lo, hi = proj.bounds[k], proj.bounds[k + 1]
        projection = Projection(u=proj.u[lo:hi], v=proj.v[lo:hi], box=boxes[k],
                                mean_camera=np.array([0.0, 0.0, proj.depth(k)]))
        mask = rasterise(projection, ctx_prev, kernel=config.closing_kernel,
                         spacing=ctx.spacing(seeds[k]) if config.adaptive_closing else None)
        if mask.area <= min_pixels:
            continue
        cand = np.flatnonzero(ok[row])
        candidates = Candidates(index=cand, mahalanobis_sq=d2[row, cand], likelihood=likelihood[row, cand])
        if associate(mask, candidates, ctx_prev, config) is not None:
            survivors.append(seeds[k])
    return survivors
