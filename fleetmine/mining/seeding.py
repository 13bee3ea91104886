"""Vectorised first backward step of tracklet initialisation (tracking.md 2.6 step 2).

Every unclaimed observation seeds a hypothesis that is tracked backwards and must associate in
each of the first ``early_reject_frames`` previous frames. A seed starts with zero velocity, so its
first backward prediction keeps its footpoint and its 3D points where they are: the exit-zone,
mask-size and gate tests of that step (everything but mask IoU) are evaluated here for all seeds of
a frame at once, exactly as ``TrackletTracker._step`` would, and seeds that fail are dropped before
any mask is rasterised. The survivors go through the per-seed path unchanged.
"""

from __future__ import annotations

import numpy as np

from fleetmine.mining.association import FrameContext, box_iou_matrix
from fleetmine.mining.config import TrackletConfig

__all__ = ["first_step_survivors"]


def _outside(ctx_prev: FrameContext, feet_world: np.ndarray, config: TrackletConfig) -> np.ndarray:
    cam = feet_world @ ctx_prev.pose_inv[:3, :3].T + ctx_prev.pose_inv[:3, 3]
    x, z = cam[:, 0], cam[:, 2]
    calib = ctx_prev.frame.calibration
    left, right = (0.0 - calib.cx) / calib.fx * z, (calib.width - calib.cx) / calib.fx * z
    return (z < config.exit_rear) | (z > config.exit_far) | (x < left - config.exit_lateral) | (x > right + config.exit_lateral)


def _projected_boxes(ctx: FrameContext, ctx_prev: FrameContext, seeds: list[int]) -> np.ndarray:
    """(S, 4) boxes of the seeds' points projected into ``ctx_prev`` (NaN rows: nothing inside)."""
    ctx.prepare_points(seeds)
    chunks = [ctx.points_world(i) for i in seeds]
    owner = np.concatenate([np.full(len(c), k) for k, c in enumerate(chunks)])
    pts = np.concatenate(chunks) if chunks else np.zeros((0, 3))
    homo = pts @ ctx_prev.projection[:, :3].T + ctx_prev.projection[:, 3]
    calib = ctx_prev.frame.calibration
    z = homo[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = homo[:, 0] / z, homo[:, 1] / z
    inside = (z > 0.1) & (u >= 0) & (u < calib.width) & (v >= 0) & (v < calib.height)
    boxes = np.full((len(seeds), 4), np.nan)
    if not inside.any():
        return boxes
    starts = np.searchsorted(owner, np.arange(len(seeds)))
    nonempty = np.diff(np.append(starts, len(owner))) > 0
    starts = starts[nonempty]
    inf = np.float64(np.inf)
    uu, vv = np.where(inside, np.floor(u), inf), np.where(inside, np.floor(v), inf)
    x1, y1 = np.minimum.reduceat(uu, starts), np.minimum.reduceat(vv, starts)
    uu, vv = np.where(inside, np.floor(u), -inf), np.where(inside, np.floor(v), -inf)
    x2, y2 = np.maximum.reduceat(uu, starts), np.maximum.reduceat(vv, starts)
    rows = np.flatnonzero(nonempty)
    hit = np.isfinite(x1)
    boxes[rows[hit]] = np.stack([x1[hit], y1[hit], x2[hit] + 1, y2[hit] + 1], axis=1)
    return boxes


def first_step_survivors(ctx: FrameContext, ctx_prev: FrameContext, seeds: list[int], config: TrackletConfig,
                         min_pixels: float) -> list[int]:
    """The seeds whose first backward step into ``ctx_prev`` has at least one gated candidate."""
    if not seeds or config.gate_prediction_covariance or config.early_reject_frames < 1:
        return seeds
    if len(ctx_prev.observations) == 0:
        return []
    idx = np.asarray(seeds)
    feet = ctx.foot_world[idx]
    alive = ~_outside(ctx_prev, feet, config)
    boxes = _projected_boxes(ctx, ctx_prev, seeds)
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
    ok = (d2 < config.gate_mahalanobis ** 2) & (np.exp(-0.5 * d2) * ctx_prev.ground_norm[None] > config.min_association_score)
    ok &= box_iou_matrix(boxes[live], ctx_prev.boxes) > config.gate_box_iou
    own = ctx.boxes[idx[live]]
    w0, h0 = (own[:, 2] - own[:, 0])[:, None], (own[:, 3] - own[:, 1])[:, None]
    w, h = ctx_prev._box_wh[0][None], ctx_prev._box_wh[1][None]
    size = 1.0 - np.abs(h - h0) / (2 * (h + h0) + 1e-9) - np.abs(w - w0) / (2 * (w + w0) + 1e-9)
    ok &= size > config.gate_size_similarity
    return [seeds[k] for k in live[ok.any(axis=1)]]
