"""The steps ``TrackletTracker`` performs each frame (tracking.md 2.3-2.6), as functions.

1. **Step** (``step_many``): predict every hypothesis from one frame into another (forwards, or
   backwards while tracking back), end those in an exit zone, project their moved points, gate
   and associate; several hypotheses may claim one observation.
2. **Extend** (``extend``): apply the steps to the active hypotheses; **terminate** those that
   left the view or whose hole grew longer than ``allowed_hole`` (``terminate`` trims the
   predicted tail).
3. **Birth** (``births``): the observations no hypothesis claimed are tracked back through the
   history (``track_back``), kept with ``min_inliers_init`` inliers and re-filtered forwards
   from their oldest inlier (``refilter``).
4. **Duplicates** (``drop_duplicates``): a new seed that repeats an active hypothesis frame by
   frame is dropped.
5. **Score and suppress** (``unary``, ``suppress``): CAMOT's unary scores each hypothesis;
   tracklet NMS removes the weaker of two passive hypotheses that overlap over their length.

The functions take the tracker's parts (Kalman filter, configs, frame history) as arguments and
return what changed; ``step_many`` (a hypothesis' points), ``extend`` and ``terminate`` update
the hypotheses they are given in place, ``track_back`` only the probes it creates.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from fleetmine.mining.backend.association import (Candidates, FrameContext, Projection, associate, box_iou_matrix, gate_many,
                                          project_many, rasterise)
from fleetmine.mining.config import SelectionConfig, TrackletConfig
from fleetmine.mining.backend.kalman import GroundKalman, KalmanState
from fleetmine.mining.backend.tracklet_types import FloatArray, Tracklet, TrackletFrame, fold_posterior
from fleetmine.mining.types import Mask

__all__ = ["Step", "allowed_hole", "births", "drop_duplicates", "extend", "frame_dt", "outside", "overlap", "same",
           "step_many", "suppress", "terminate", "track_back", "unary"]

KITTI_PIXELS = 1242 * 375
Box = tuple[float, float, float, float]


class Step(NamedTuple):
    """One hypothesis stepped into a frame: its filter ``state``, its ``frame`` there (None: no
    candidate passed the gates and the miss was not rasterised) and the observation index it
    associated with (``obs``; -1: none, the frame is predicted)."""

    state: KalmanState
    frame: TrackletFrame | None
    obs: int


class _Associated(NamedTuple):
    """A hypothesis that associated with observation ``obs`` (score ``score``), before its Kalman update."""

    obs: int
    score: float


# -- small rules ----------------------------------------------------------------------------------
def frame_dt(ctx_from: FrameContext, ctx_to: FrameContext, config: TrackletConfig) -> float:
    """Seconds from one frame to another (negative backwards); ``config.dt`` per frame without times."""
    dt = (ctx_to.frame.timestamp_ns - ctx_from.frame.timestamp_ns) / 1e9
    if dt == 0:
        dt = config.dt * (ctx_to.index - ctx_from.index)
    return dt


def min_pixels(ctx: FrameContext, config: TrackletConfig) -> float:
    """``min_mask_pixels`` is given at KITTI resolution (1242 x 375); scaled by image area."""
    calib = ctx.frame.calibration
    return config.min_mask_pixels * (calib.width * calib.height) / KITTI_PIXELS


def allowed_hole(n_inliers: int, config: TrackletConfig) -> int:
    """The longest run of predicted frames a hypothesis with ``n_inliers`` inliers may have."""
    return min(config.max_hole, max(1, round(config.hole_ratio * n_inliers)))


def outside(kf: KalmanState, ctx: FrameContext, config: TrackletConfig) -> bool:
    """Whether the state's footpoint lies in an exit zone of ``ctx``'s camera: behind ``exit_rear``,
    beyond ``exit_far`` or more than ``exit_lateral`` metres outside the image's side edges."""
    foot = ctx.pose_inv[:3, :3] @ kf.mean[0:3] + ctx.pose_inv[:3, 3]
    x, z = float(foot[0]), float(foot[2])
    if z < config.exit_rear or z > config.exit_far:
        return True
    calib = ctx.frame.calibration
    left, right = (0.0 - calib.cx) / calib.fx * z, (calib.width - calib.cx) / calib.fx * z
    return x < left - config.exit_lateral or x > right + config.exit_lateral


def observed_frame(ctx: FrameContext, i: int, association: float) -> TrackletFrame:
    """The frame of a hypothesis that associated with observation ``i`` of ``ctx``."""
    o = ctx.observations[i]
    return TrackletFrame(frame=ctx.index, timestamp_ns=ctx.frame.timestamp_ns, mask=o.mask, obs=i,
                         position=np.asarray(o.position, dtype=np.float64), extent=np.asarray(o.extent),
                         objectness=float(o.score), association=float(association))


def predicted_frame(ctx: FrameContext, mask: Mask, projection: Projection, kf: KalmanState) -> TrackletFrame:
    """The frame of a hypothesis that associated with nothing: its predicted mask and position."""
    return TrackletFrame(frame=ctx.index, timestamp_ns=ctx.frame.timestamp_ns, mask=mask, obs=-1,
                         position=projection.mean_camera, extent=kf.mean[5:8].copy())


# -- 1. step: prediction, gating and association ------------------------------------------------------
def _predict(items: Sequence[tuple[Tracklet, Box]], ctx: FrameContext, kalman: GroundKalman, config: TrackletConfig,
             dt: float) -> tuple[list[int], list[KalmanState], list[FloatArray]]:
    """Kalman-predict every item by ``dt``; of those outside the exit zones: the item indices, the
    predicted states and the hypotheses' points moved by the predicted ground velocity."""
    live, kfs, moved = [], [], []
    for k, ((tracklet, _), kf) in enumerate(zip(items, kalman.predict_many([t.kf for t, _ in items], dt), strict=True)):
        if outside(kf, ctx, config):
            continue
        live.append(k)
        kfs.append(kf)
        moved.append(tracklet.points + np.array([kf.mean[3] * dt, 0.0, kf.mean[4] * dt]))
    return live, kfs, moved


def _associate_one(tracklet: Tracklet, kf: KalmanState, projection: Projection, moved: FloatArray,
                   candidates: Candidates, ctx: FrameContext, config: TrackletConfig, min_px: float,
                   mask_on_miss: bool) -> Step | _Associated | None:
    """One gated prediction: None when its mask is too small (the hypothesis ends), a ``Step`` for
    a miss (an early reject without a mask, or the predicted mask), or ``_Associated`` for an
    association, whose Kalman update ``step_many`` makes for all associations together. The
    hypothesis' points become the moved ones (miss) or the observation's (association)."""
    if len(candidates.index) == 0 and not mask_on_miss:
        return Step(kf, None, -1)
    mask = rasterise(projection, ctx, kernel=config.closing_kernel,
                     spacing=tracklet.spacing if config.adaptive_closing else None)
    if mask.area <= min_px:
        return None
    assoc = associate(mask, candidates, ctx, config) if len(candidates.index) else None
    if assoc is None:
        tracklet.points = moved
        return Step(kf, predicted_frame(ctx, mask, projection, kf), -1)
    tracklet.points, tracklet.spacing = ctx.points_world(assoc.obs), ctx.spacing(assoc.obs)
    return _Associated(assoc.obs, assoc.score)


def _update_associated(associated: Sequence[tuple[KalmanState, _Associated]], ctx: FrameContext,
                       kalman: GroundKalman) -> list[Step]:
    """The Kalman updates of all associated hypotheses (predicted state, association) at once."""
    if not associated:
        return []
    obs_idx = [a.obs for _, a in associated]
    updated = kalman.update_many([kf for kf, _ in associated], ctx.foot_world[obs_idx], ctx.cov_world[obs_idx],
                                 np.array([ctx.observations[i].extent for i in obs_idx], dtype=np.float64))
    return [Step(kf, observed_frame(ctx, a.obs, a.score), a.obs) for (_, a), kf in zip(associated, updated, strict=True)]


def step_many(items: Sequence[tuple[Tracklet, Box]], ctx_prev: FrameContext, ctx: FrameContext,
              kalman: GroundKalman, config: TrackletConfig, *, mask_on_miss: bool = True) -> list[Step | None]:
    """Predict each hypothesis from ``ctx_prev`` into ``ctx`` (backwards when ``ctx`` is older)
    and associate; each item is a hypothesis and its box in ``ctx_prev``. Per item: None when the
    hypothesis must end, else a ``Step`` (with a None frame when nothing passes the gates and
    ``mask_on_miss`` is False: early reject). Kalman steps, projections and gates are computed for
    all items together (``predict_many``, ``project_many``, ``gate_many``, ``update_many``); mask
    closing and association go item by item."""
    dt = frame_dt(ctx_prev, ctx, config)
    min_px = min_pixels(ctx, config)
    results: list[Step | None] = [None] * len(items)
    live, kfs, moved = _predict(items, ctx, kalman, config, dt)
    projections = project_many(moved, ctx)
    gated = [n for n, p in enumerate(projections)
             if p is not None and (p.box[2] - p.box[0]) * (p.box[3] - p.box[1]) > min_px]
    if not gated:
        return results
    boxes = np.array([projections[n].box for n in gated])  # type: ignore[union-attr]
    feet = np.array([kfs[n].ground_xz for n in gated])
    prev = np.array([items[live[n]][1] for n in gated], dtype=np.float64)
    covs = np.array([kfs[n].ground_cov for n in gated]) if config.gate_prediction_covariance else None
    keys: list[int] = []
    associated: list[tuple[KalmanState, _Associated]] = []
    for n, candidates in zip(gated, gate_many(boxes, feet, prev, ctx, config, covs), strict=True):
        k, projection = live[n], projections[n]
        assert projection is not None
        outcome = _associate_one(items[k][0], kfs[n], projection, moved[n], candidates, ctx, config, min_px,
                                 mask_on_miss)
        if isinstance(outcome, _Associated):
            keys.append(k)
            associated.append((kfs[n], outcome))
        else:
            results[k] = outcome
    for k, step in zip(keys, _update_associated(associated, ctx, kalman), strict=True):
        results[k] = step
    return results


# -- 2. extension and termination ----------------------------------------------------------------
def _apply(tracklet: Tracklet, step: Step, ctx: FrameContext) -> None:
    """Record a hypothesis' step into ``ctx``: state, frame, posterior and inlier count."""
    tracklet.kf = step.state
    tracklet.frames[ctx.index] = step.frame  # type: ignore[assignment]
    obs_p = ctx.observations[step.obs].class_posterior if step.obs >= 0 else None
    tracklet.posterior = fold_posterior(tracklet.posterior, obs_p)
    if step.obs >= 0:
        tracklet.last_inlier, tracklet.n_inliers = ctx.index, tracklet.n_inliers + 1


def terminate(tracklet: Tracklet) -> None:
    """Drop the predicted tail after the last inlier and mark the tracklet inactive."""
    for index in [i for i in tracklet.frames if i > tracklet.last_inlier]:
        del tracklet.frames[index]
    tracklet.active = False


def extend(active: Sequence[Tracklet], prev: FrameContext | None, ctx: FrameContext, kalman: GroundKalman,
           config: TrackletConfig) -> tuple[list[Tracklet], list[Tracklet], set[int]]:
    """Step every active hypothesis from ``prev`` (the previous frame; None: none) into ``ctx``.
    Returns the survivors, the hypotheses that ended (terminated) and the observations claimed."""
    ended: list[Tracklet] = []
    survivors: list[Tracklet] = []
    used: set[int] = set()
    steps = [None] * len(active) if prev is None else step_many([(t, t.last.box) for t in active], prev, ctx,
                                                                 kalman, config)
    for tracklet, step in zip(active, steps, strict=True):
        if step is not None:
            _apply(tracklet, step, ctx)
            if step.obs >= 0:
                used.add(step.obs)
        holes = ctx.index - tracklet.last_inlier
        if step is None or holes > allowed_hole(tracklet.n_inliers, config):
            terminate(tracklet)
            ended.append(tracklet)
        else:
            survivors.append(tracklet)
    return survivors, ended, used


# -- 3. birth: track-back and re-filtering ---------------------------------------------------------
def _probe(ctx: FrameContext, i: int, kalman: GroundKalman) -> Tracklet:
    """A one-frame hypothesis on observation ``i`` of ``ctx``, to be tracked back (id 0)."""
    o = ctx.observations[i]
    return Tracklet(id=0, created=ctx.index, frames={ctx.index: observed_frame(ctx, i, 0.0)},
                    kf=kalman.initiate(ctx.foot_world[i], ctx.cov_world[i], o.extent),
                    points=ctx.points_world(i), spacing=ctx.spacing(i), posterior=None,
                    last_inlier=ctx.index, n_inliers=1)


def _record_back(probe: Tracklet, index: int, step: Step, *, seed: int) -> None:
    """Add a backward step into frame ``index`` to ``probe``; its first backward inlier gives the
    seed frame (``seed``) its association score."""
    probe.frames[index] = step.frame  # type: ignore[assignment]
    if step.obs >= 0:
        probe.n_inliers += 1
        if probe.n_inliers == 2:  # the seed's own association score: that of its first link
            probe.frames[seed] = replace(probe.frames[seed], association=step.frame.association)  # type: ignore[union-attr]


def track_back(ctx: FrameContext, fresh: list[int], history: Sequence[FrameContext], kalman: GroundKalman,
               config: TrackletConfig) -> list[Tracklet | None]:
    """Track each observation in ``fresh`` backwards through ``history`` (oldest first), all seeds
    in step (``step_many``); a seed must associate in each of the first ``early_reject_frames``
    frames (else None) and stops at the first frame it cannot be followed into."""
    ctx.prepare_points(fresh)  # all seeds' prediction points in one pass
    probes: list[Tracklet | None] = [_probe(ctx, i, kalman) for i in fresh]
    stepping, later = list(range(len(probes))), ctx
    for k, past in enumerate(reversed(history), start=1):
        if not stepping:
            break
        early = k <= config.early_reject_frames
        results = step_many([(probes[a], probes[a].frames[later.index].box) for a in stepping],  # type: ignore[union-attr]
                            later, past, kalman, config, mask_on_miss=not early)
        still = []
        for a, result in zip(stepping, results, strict=True):
            probe = probes[a]
            assert probe is not None
            if result is None:  # cannot be followed further back: rejected while early, else it stops here
                if early:
                    probes[a] = None
                continue
            probe.kf = result.state
            if result.frame is None or (result.obs < 0 and early):
                probes[a] = None
                continue
            _record_back(probe, past.index, result, seed=ctx.index)
            still.append(a)
        stepping, later = still, past
    return probes


def refilter(probe: Tracklet, ctx: FrameContext, contexts: Mapping[int, FrameContext], kalman: GroundKalman,
             config: TrackletConfig, tracklet_id: int) -> Tracklet:
    """The tracklet ``tracklet_id`` from a tracked-back ``probe``: the filter re-run forwards from
    its oldest inlier (``contexts`` holds every frame it spans); frames before that are dropped."""
    inlier_frames = sorted(f for f, tf in probe.frames.items() if tf.obs >= 0)
    oldest = inlier_frames[0]
    frames = {f: tf for f, tf in probe.frames.items() if f >= oldest}
    first = contexts[oldest]
    kf = kalman.initiate(first.foot_world[frames[oldest].obs], first.cov_world[frames[oldest].obs],
                         first.observations[frames[oldest].obs].extent)
    posterior = fold_posterior(None, first.observations[frames[oldest].obs].class_posterior)
    prev = first
    for f in sorted(frames)[1:]:
        cur = contexts[f]
        kf = kalman.predict(kf, frame_dt(prev, cur, config))
        j = frames[f].obs
        if j >= 0:
            kf = kalman.update(kf, cur.foot_world[j], cur.cov_world[j], cur.observations[j].extent)
        posterior = fold_posterior(posterior, cur.observations[j].class_posterior if j >= 0 else None)
        prev = cur
    seed_obs = frames[ctx.index].obs
    return Tracklet(id=tracklet_id, created=ctx.index, frames=frames, kf=kf, points=ctx.points_world(seed_obs),
                    spacing=ctx.spacing(seed_obs), posterior=posterior, last_inlier=ctx.index,
                    n_inliers=len(inlier_frames))


def births(ctx: FrameContext, used: set[int], history: Sequence[FrameContext], contexts: Mapping[int, FrameContext],
           kalman: GroundKalman, config: TrackletConfig, *, first_id: int) -> list[Tracklet]:
    """New hypotheses from ``ctx``'s observations not in ``used`` whose depth is in
    ``init_depth_range``: tracked back, kept with ``min_inliers_init`` inliers, re-filtered; ids
    ``first_id``, ``first_id + 1``, ... in observation order."""
    lo, hi = config.init_depth_range
    fresh = [i for i, o in enumerate(ctx.observations) if i not in used and lo <= float(o.footpoint[2]) <= hi]
    seeds: list[Tracklet] = []
    for probe in track_back(ctx, fresh, history, kalman, config):
        if probe is not None and probe.n_inliers >= config.min_inliers_init:
            seeds.append(refilter(probe, ctx, contexts, kalman, config, first_id + len(seeds)))
    return seeds


# -- 4. duplicates ----------------------------------------------------------------------------------
def same(a: Tracklet, b: Tracklet, config: TrackletConfig) -> bool:
    """Whether ``a`` repeats ``b`` frame by frame: the same inlier frames from ``a``'s start, with
    box IoU >= ``duplicate_box_iou`` in each."""
    a_in = {f for f, tf in a.frames.items() if tf.obs >= 0}
    b_in = {f for f, tf in b.frames.items() if tf.obs >= 0 and f >= a.start}
    if a_in != b_in:
        return False
    boxes_a = np.array([a.frames[f].box for f in sorted(a_in)])
    boxes_b = np.array([b.frames[f].box for f in sorted(a_in)])
    ious = box_iou_matrix(boxes_a, boxes_b).diagonal()
    return bool((ious >= config.duplicate_box_iou).all())


def drop_duplicates(seeds: Sequence[Tracklet], active: Sequence[Tracklet], config: TrackletConfig) -> list[Tracklet]:
    """``active`` plus the seeds that do not repeat an active hypothesis or an earlier kept seed
    (2.6 step 3)."""
    kept = list(active)
    last_boxes = [t.last.box for t in kept]  # kept in step with ``kept`` (not rebuilt for every seed)
    for seed in seeds:
        box = seed.last.box
        close = np.flatnonzero(box_iou_matrix(np.asarray(box)[None], np.array(last_boxes).reshape(-1, 4))[0]
                               >= config.duplicate_box_iou)
        if not any(same(seed, kept[i], config) for i in close):
            kept.append(seed)
            last_boxes.append(box)
    return kept


# -- 5. scoring and suppression ---------------------------------------------------------------------
def unary(tracklet: Tracklet, t: int, selection: SelectionConfig, *, future: bool) -> float:
    """CAMOT's unary without the offset: sum over inliers in [t - W/2, t + W/2] (up to t when not
    ``future``) of exp(-|t - t_i| / tau) (w1 objectness + w2 association)."""
    s, half = selection, selection.window // 2
    total = 0.0
    for f in tracklet.frames.values():
        if f.obs >= 0 and t - half <= f.frame <= (t + half if future else t):
            total += math.exp(-abs(t - f.frame) / s.tau) * (s.w1 * f.objectness + s.w2 * f.association)
    return total


def overlap(a: Tracklet, b: Tracklet, contexts: Mapping[int, FrameContext], frames: Iterable[int] | None = None) -> float:
    """Sum over common inlier frames (of ``frames``, default all) of the observations' mask IoU."""
    common = set(a.frames).intersection(b.frames) if frames is None else frames
    total = 0.0
    for f in common:
        fa, fb = a.frames.get(f), b.frames.get(f)
        if fa is None or fb is None or fa.obs < 0 or fb.obs < 0 or f not in contexts:
            continue
        total += contexts[f].mask_iou(fa.obs, fb.obs)
    return total


def suppress(active: Sequence[Tracklet], index: int, contexts: Mapping[int, FrameContext],
             config: TrackletConfig) -> set[int]:
    """Tracklet NMS over the passive hypotheses (created ``nms_front`` frames before ``index`` or
    earlier), strongest score first: the ids of those that touch a stronger one (box IoU > 0.1
    in their last frames), have a similar length (ratio >= ``nms_length_ratio``) and overlap it
    by more than ``nms_threshold`` of the longer one's length."""
    passive = sorted((t for t in active if t.created <= index - config.nms_front), key=lambda t: (-t.score, t.id))
    if len(passive) < 2:
        return set()
    boxes = np.array([t.last.box for t in passive])
    touching = box_iou_matrix(boxes, boxes) > 0.1
    suppressed: set[int] = set()
    for a_i, a in enumerate(passive):
        if a.id in suppressed:
            continue
        for b_i in np.flatnonzero(touching[a_i]):
            b = passive[b_i]
            if b_i <= a_i or b.id in suppressed:
                continue
            la, lb = len(a.frames), len(b.frames)
            if min(la, lb) / max(la, lb) < config.nms_length_ratio:
                continue
            if overlap(a, b, contexts) / max(la, lb) > config.nms_threshold:
                suppressed.add(b.id)
    return suppressed
