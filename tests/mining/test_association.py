"""Gated association (tracking.md 2.4) on hand-built frames: each gate is put on both sides of its
threshold, with the expected distances and scores worked out from the definitions.

Observations are rectangles on the synthetic 320 x 120 camera (tests/mining/synth.py) whose
footpoints and covariances are chosen so that one gate decides at a time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleetmine.mining.backend.association import Candidates, FrameContext, associate, gate_many
from fleetmine.mining.config import TrackletConfig
from mining_synth import empty_frame, rect_mask, rect_observation

CONFIG = TrackletConfig()  # gate_mahalanobis 5, min_association_score 0.02, gate_box_iou 0.3,
#                            gate_size_similarity 0.6, gate_mask_iou 0.25
BOX = (100.0, 40.0, 140.0, 80.0)  # 40 x 40 px
UNCAPPED = TrackletConfig(likelihood_max_det=0.0)  # CAMOT's motion likelihood (no range-aware normaliser)


def observation(box=BOX, *, foot_xz=(0.0, 10.0), var: float = 0.3):
    return rect_observation(box, foot_xz=foot_xz, var=var)


def context(observations, cov_prior: float = 0.2) -> FrameContext:
    return FrameContext(frame=empty_frame(), observations=observations, cov_prior=cov_prior)


def gate(ctx: FrameContext, *, box=BOX, foot_xz=(0.0, 10.0), prev=BOX, prediction_cov=None,
         config: TrackletConfig = CONFIG) -> Candidates:
    (out,) = gate_many(np.array([box], float), np.array([foot_xz], float), np.array([prev], float), ctx, config,
                       prediction_cov)
    return out


def test_motion_gate_is_a_mahalanobis_distance_of_5() -> None:
    # ground covariance 1e-5 I (no prior): the likelihood stays far above the minimum score, so
    # only the distance gate d^2 < 25 decides
    ctx = context([observation(var=1e-5)], cov_prior=0.0)
    inside = gate(ctx, foot_xz=(math.sqrt(24 * 1e-5), 10.0))
    assert inside.index.tolist() == [0]
    assert inside.mahalanobis_sq[0] == pytest.approx(24.0)
    assert inside.likelihood[0] == pytest.approx(math.exp(-12.0) / (2 * math.pi * 1e-5))
    outside = gate(ctx, foot_xz=(math.sqrt(26 * 1e-5), 10.0))
    assert math.exp(-13.0) / (2 * math.pi * 1e-5) > CONFIG.min_association_score  # the likelihood would pass
    assert outside.index.tolist() == []


def test_motion_gate_uses_the_prediction_covariance_when_given() -> None:
    ctx = context([observation(var=1e-5)], cov_prior=0.0)
    # with 1e-5 more variance on x the same offset is half the squared distance
    cov = np.array([[[1e-5, 0.0], [0.0, 0.0]]])
    inside = gate(ctx, foot_xz=(math.sqrt(40 * 1e-5), 10.0), prediction_cov=cov)
    assert inside.index.tolist() == [0] and inside.mahalanobis_sq[0] == pytest.approx(20.0)
    assert inside.likelihood[0] == pytest.approx(math.exp(-10.0) / (2 * math.pi * math.sqrt(2e-10)))
    assert gate(ctx, foot_xz=(math.sqrt(40 * 1e-5), 10.0)).index.tolist() == []  # d^2 = 40 without it


def test_motion_likelihood_below_the_minimum_score_fails() -> None:
    # var 0.3 + prior 0.2 = 0.5 I: likelihood = exp(-d2 / 2) / (2 pi 0.5); d2 = 5 gives 0.0261, d2 = 6 0.0158
    ctx = context([observation(var=0.3)])
    norm = 1.0 / (2 * math.pi * 0.5)
    passed = gate(ctx, foot_xz=(math.sqrt(5 * 0.5), 10.0))
    assert passed.index.tolist() == [0] and passed.likelihood[0] == pytest.approx(norm * math.exp(-2.5))
    assert gate(ctx, foot_xz=(math.sqrt(6 * 0.5), 10.0)).index.tolist() == []  # d2 = 6 < 25: the score fails


@pytest.mark.parametrize(("shift", "passes"), [(21, True), (22, False), (-21, True), (-22, False)])
def test_box_iou_gate(shift: int, passes: bool) -> None:
    # a 40 x 40 box moved sideways by s: IoU = 40 (40 - |s|) / (3200 - 40 (40 - |s|)); |s| = 21: 0.311, 22: 0.290
    ctx = context([observation(var=1e-3)])
    moved = (BOX[0] + shift, BOX[1], BOX[2] + shift, BOX[3])
    assert (gate(ctx, box=moved, prev=moved).index.tolist() == [0]) is passes


@pytest.mark.parametrize(("prev_width", "passes"), [(5, True), (4, False)])
def test_size_similarity_gate(prev_width: int, passes: bool) -> None:
    # 1 - |h - h0| / (2 (h + h0)) - |w - w0| / (2 (w + w0)) with h = h0 = w = 40: w0 = 5 gives 0.611, 4 gives 0.591
    ctx = context([observation(var=1e-3)])
    prev = (BOX[0], BOX[1], BOX[0] + prev_width, BOX[3])
    assert (gate(ctx, prev=prev).index.tolist() == [0]) is passes


def candidates(likelihoods: list[float]) -> Candidates:
    return Candidates(index=np.arange(len(likelihoods)), mahalanobis_sq=np.zeros(len(likelihoods)),
                      likelihood=np.array(likelihoods, float))


@pytest.mark.parametrize(("shift", "iou"), [(23, 17 / 63), (24, 16 / 64), (25, 15 / 65)])
def test_mask_iou_gate(shift: int, iou: float) -> None:
    # equal areas (the area-ratio shortcut cannot decide): IoU of 40 x 40 squares moved by s = (40 - s) / (40 + s);
    # s = 24 gives exactly 0.25, which is not above the gate
    ctx = context([observation()])
    predicted = rect_mask(100 + shift, 40, 140 + shift, 80)
    assoc = associate(predicted, candidates([1.0]), ctx, CONFIG)
    if iou > CONFIG.gate_mask_iou:
        assert assoc is not None and assoc.mask_iou == pytest.approx(iou) and assoc.score == pytest.approx(iou)
    else:
        assert assoc is None


def test_association_takes_the_best_mask_iou_times_likelihood() -> None:
    # candidate 0: IoU 1 x 0.1 = 0.1; candidate 1: IoU 30 / 50 = 0.6 x 0.5 = 0.3; candidate 2: IoU 0.6 x 0.03 = 0.018
    # is under the minimum score 0.02 on its own
    ctx = context([observation((100, 40, 140, 80)), observation((110, 40, 150, 80)), observation((110, 40, 150, 80))])
    predicted = rect_mask(100, 40, 140, 80)
    assoc = associate(predicted, Candidates(index=np.array([0, 1]), mahalanobis_sq=np.array([3.0, 1.0]),
                                            likelihood=np.array([0.1, 0.5])), ctx, CONFIG)
    assert assoc is not None and assoc.obs == 1
    assert assoc.mask_iou == pytest.approx(30 / 50) and assoc.score == pytest.approx(0.3)
    assert assoc.likelihood == 0.5 and assoc.mahalanobis_sq == 1.0
    alone = Candidates(index=np.array([2]), mahalanobis_sq=np.array([0.0]), likelihood=np.array([0.03]))
    assert associate(predicted, alone, ctx, CONFIG) is None


def test_area_ratio_shortcut_agrees_with_the_mask_iou_gate() -> None:
    # a 40 x 10 observation inside the 40 x 40 prediction: IoU = area ratio = 0.25, not above the gate
    ctx = context([observation((100, 40, 140, 50))])
    assert associate(rect_mask(100, 40, 140, 80), candidates([1.0]), ctx, CONFIG) is None
    ctx = context([observation((100, 40, 140, 51))])  # 11 rows: 0.275 passes
    assoc = associate(rect_mask(100, 40, 140, 80), candidates([1.0]), ctx, CONFIG)
    assert assoc is not None and assoc.mask_iou == pytest.approx(440 / 1600)


def test_observation_pair_iou_is_symmetric_cached_and_box_gated() -> None:
    # 0 and 1: IoU 36 / 44; 0 and 2: IoU 30 / 50; 3 touches 0 with box IoU exactly 0.1 (not above:
    # treated as 0); 4 is apart
    ctx = context([observation((100, 40, 140, 80)), observation((104, 40, 144, 80)), observation((110, 40, 150, 80)),
                   observation((109, 10, 120, 20)), observation((200, 40, 240, 80))])
    ctx3 = context([observation((100, 10, 111, 20)), observation((109, 10, 120, 20))])
    assert ctx.mask_iou(1, 0) == pytest.approx(36 / 44) and ctx.mask_iou(0, 1) == pytest.approx(36 / 44)
    assert ctx.mask_iou(0, 2) == pytest.approx(30 / 50) and ctx.mask_iou(2, 0) == pytest.approx(30 / 50)
    assert ctx.mask_iou(3, 3) == 1.0 and ctx.mask_iou(0, 4) == 0.0
    assert ctx3.observations[0].mask.iou(ctx3.observations[1].mask) == pytest.approx(0.1)
    assert ctx3.mask_iou(0, 1) == 0.0
    sub = ctx.iou_submatrix(np.array([0, 1, 0, 4]))
    np.testing.assert_allclose(sub, [[1, 36 / 44, 1, 0], [36 / 44, 1, 36 / 44, 0], [1, 36 / 44, 1, 0], [0, 0, 0, 1]])
    assert ctx.iou_submatrix(np.zeros(0, np.int64)).shape == (0, 0)


# -- mask prediction: projection of moved points and the closing (tracking.md 2.5) -------------
def test_projection_keeps_points_in_front_and_inside_the_image() -> None:
    import dataclasses

    from fleetmine.mining.backend.association import project_many

    # the camera stands 5 m along the world x axis; camera point (X, Y, Z) -> u = 16 X / Z * 10 + 160
    pose = np.eye(4)
    pose[0, 3] = 5.0
    ctx = FrameContext(frame=dataclasses.replace(empty_frame(), pose=pose), observations=[], cov_prior=0.2)
    camera = np.array([
        [-10.0, -3.75, 10.0],   # u = 0, v = 0: the image's first pixel (inside)
        [0.0, 0.0, 1.0],        # u = 160, v = 60 at 1 m (inside)
        [9.99, 3.74, 10.0],     # u = 319.84, v = 119.84 (inside)
        [10.0, 0.0, 10.0],      # u = 320 = width (outside)
        [0.0, 3.75, 10.0],      # v = 120 = height (outside)
        [-10.01, 0.0, 10.0],    # u < 0
        [0.0, -3.76, 10.0],     # v < 0
        [0.0, 0.0, 0.1],        # z = 0.1: not in front
        [0.0, 0.0, -5.0],       # behind
    ])
    world = camera + [5.0, 0.0, 0.0]
    (proj, nothing) = project_many([world, world[3:]], ctx)
    assert nothing is None
    assert proj.u.tolist() == [0, 160, 319] and proj.v.tolist() == [0, 60, 119]
    assert proj.box.tolist() == [0.0, 0.0, 320.0, 120.0]
    np.testing.assert_allclose(proj.mean_camera, camera[:3].mean(axis=0))
    assert project_many([], ctx) == []


@pytest.mark.parametrize("n", [10, 100])
def test_projection_mean_uses_at_most_about_50_evenly_strided_points(n: int) -> None:
    from fleetmine.mining.backend.association import project_many

    ctx = context([])
    camera = np.stack([np.linspace(-2.0, 2.0, n) ** 3, np.zeros(n), np.full(n, 10.0)], axis=1)
    (proj,) = project_many([camera], ctx)
    stride = max(1, n // 50)
    np.testing.assert_allclose(proj.mean_camera, camera[::stride].mean(axis=0))
    assert proj.box[0] == int(160 + 16 * camera[0, 0]) and proj.box[2] == int(160 + 16 * camera[-1, 0]) + 1


def _grid_projection(step_u: int, step_v: int, z: float):
    from fleetmine.mining.backend.association import Projection

    us, vs = np.meshgrid(np.arange(40, 40 + 4 * step_u, step_u), np.arange(20, 20 + 4 * step_v, step_v))
    u, v = us.ravel(), vs.ravel()
    box = np.array([u.min(), v.min(), u.max() + 1, v.max() + 1], float)
    return Projection(u=u, v=v, box=box, mean_camera=np.array([0.0, 0.0, z])), int((box[2] - box[0]) * (box[3] - box[1]))


@pytest.mark.parametrize(("step", "run", "rows", "depth", "z", "filled"), [
    ((6, 1), 6.0, 1.0, 10.0, 10.0, True),    # 5 px gaps along rows: half-width ceil(6 / 2) = 3 closes them
    ((6, 1), 6.0, 1.0, 10.0, 20.0, False),   # twice as far: spacing 3 px, half-width 2 closes no 5 px gap
    ((6, 1), 6.0, 1.0, 20.0, 10.0, True),    # twice as near: half-width 6
    ((6, 1), 4.0, 1.0, 10.0, 10.0, False),   # 4 px spacing: half-width 2
    ((1, 6), 1.0, 6.0, 10.0, 10.0, True),    # the same along columns
    ((1, 6), 1.0, 4.0, 10.0, 10.0, False),
    ((6, 6), 6.0, 6.0, 0.0, 10.0, False),    # no depth: only the fixed kernel (half-width 1)
    ((6, 1), 6.0, 1.0, 1.0, 1.0, True),      # 1 m deep, seen at 1 m: scale 1, half-width 3
    ((1, 6), 1.0, 6.0, 20.0, 10.0, True),    # columns twice as near: half-height 6
    ((1, 6), 1.0, 6.0, 10.0, 20.0, False),   # columns twice as far: half-height 2 closes no 5 px gap
])
def test_rasterise_closes_gaps_as_wide_as_the_point_spacing(step, run, rows, depth, z, filled: bool) -> None:
    from fleetmine.mining.backend.association import PointSpacing, rasterise

    proj, box_area = _grid_projection(*step, z)
    mask = rasterise(proj, context([]), kernel=1, spacing=PointSpacing(run=run, rows=rows, depth=depth))
    assert mask.box == tuple(proj.box.tolist()) and mask.image_size == (120, 320)
    assert mask.area == (box_area if filled else 16)  # 4 x 4 points, nothing closed
    plain = rasterise(proj, context([]), kernel=3)  # half-width 3 without spacing closes 5 px gaps
    assert plain.area == box_area


def _points_observation(points, cov_xz, *, box=(100, 40, 140, 50)):
    import dataclasses

    obs = rect_observation(box)
    cov = np.diag([cov_xz[0][0], 0.05, cov_xz[1][1]])
    cov[0, 2] = cov[2, 0] = cov_xz[0][1]
    return dataclasses.replace(obs, points=np.asarray(points, np.float32), position=np.array([0.0, 1.0, 10.0]),
                               covariance=cov)


def test_prediction_points_drop_outliers_by_their_xz_mahalanobis_distance() -> None:
    import dataclasses

    # sxx = szz = 0.02, sxz = 0.015: (1, 1) off the median lies along the correlation (d^2 = 57 < 100),
    # (1, -1) across it (d^2 = 400): dropped; a NaN point is dropped too
    core = [[0.0, 1.0, 10.0], [0.1, 1.0, 10.1], [-0.1, 1.0, 9.9], [0.05, 1.2, 10.0]]
    points = [*core, [1.0, 1.0, 11.0], [1.0, 1.0, 9.0], [np.nan, 1.0, 10.0]]
    obs = _points_observation(points, [[0.02, 0.015], [0.015, 0.02]])
    pose = np.eye(4)
    pose[:3, 3] = [2.0, 0.0, 5.0]
    ctx = FrameContext(frame=dataclasses.replace(empty_frame(), pose=pose), observations=[obs], cov_prior=0.2)
    expected = np.array([*core, [1.0, 1.0, 11.0]]) + [2.0, 0.0, 5.0]
    np.testing.assert_allclose(ctx.points_world(0), expected, rtol=1e-6)
    # with 3 or fewer inliers nothing is filtered
    few = _points_observation([[0.0, 1.0, 10.0], [0.1, 1.0, 10.0], [3.0, 1.0, 7.0], [3.0, 1.0, 13.0]],
                              [[0.02, 0.015], [0.015, 0.02]])
    assert len(FrameContext(frame=empty_frame(), observations=[few], cov_prior=0.2).points_world(0)) == 4
    # without the filter every finite point stays
    off = FrameContext(frame=empty_frame(), observations=[obs], cov_prior=0.2, outlier_distance=0.0)
    assert len(off.points_world(0)) == 6


def test_prediction_points_are_an_even_subsample_and_their_spacing() -> None:
    from fleetmine.mining.backend.association import PointSpacing

    pts = [[0.01 * k, 1.0, 10.0 + 0.01 * k] for k in range(7)]
    obs = _points_observation(pts, [[1.0, 0.0], [0.0, 1.0]])
    ctx = FrameContext(frame=empty_frame(), observations=[obs, obs], cov_prior=0.2, max_points=4)
    np.testing.assert_allclose(ctx.points_world(0), np.array(pts)[[0, 2, 4, 6]], rtol=1e-6)
    ctx.prepare_points([0, 1])
    np.testing.assert_allclose(ctx.points_world(1), ctx.points_world(0))
    # a 40 x 10 mask (400 px) covered by 4 points: one point per 100 px, 40 px per row -> rows 2.5 apart
    spacing = ctx.spacing(0)
    assert spacing == PointSpacing(run=40.0, rows=2.5, depth=pytest.approx(10.03))
    assert PointSpacing.of(obs.mask, 100, 5.0) == PointSpacing(run=4.0, rows=1.0, depth=5.0)
    assert PointSpacing.of(obs.mask, 0, 5.0) == PointSpacing(run=40.0, rows=10.0, depth=5.0)
    # no finite point: the depth is the observation's position
    import dataclasses

    blind = dataclasses.replace(obs, points=np.full((3, 3), np.nan, np.float32))
    assert FrameContext(frame=empty_frame(), observations=[blind], cov_prior=0.2).spacing(0).depth == 10.0


# -- cases derived from the mutants that survived tools/mutation.py ----------------------------
def _with_cov(obs, cov):
    import dataclasses

    return dataclasses.replace(obs, covariance=np.asarray(cov, float))


def test_motion_gate_uses_the_full_xz_covariance() -> None:
    # observation (x, z) covariance [[1.8, 1], [1, 1.8]] + prior 0.2 I = [[2, 1], [1, 2]] (det 3, inverse
    # [[2, -1], [-1, 2]] / 3); offset (dx, dz) = (1, 2): d^2 = (2 - 4 + 8) / 3 = 2
    ctx = context([_with_cov(observation(), [[1.8, 0.0, 1.0], [0.0, 0.05, 0.0], [1.0, 0.0, 1.8]])])
    out = gate(ctx, foot_xz=(-1.0, 8.0), config=UNCAPPED)  # det 3 > likelihood_max_det: CAMOT's density
    assert out.index.tolist() == [0] and out.mahalanobis_sq[0] == pytest.approx(2.0)
    assert out.likelihood[0] == pytest.approx(math.exp(-1.0) / (2 * math.pi * math.sqrt(3.0)))
    capped = gate(ctx, foot_xz=(-1.0, 8.0), config=TrackletConfig(likelihood_max_det=1.0))  # min(det, 1)
    assert capped.likelihood[0] == pytest.approx(math.exp(-1.0) / (2 * math.pi))
    assert gate(ctx, foot_xz=(-1.0, 8.0)).likelihood[0] == pytest.approx(out.likelihood[0])  # det 3 < 8: unchanged
    # the same sum [[2, 1], [1, 2]] split between the observation and the prediction covariance
    ctx = context([_with_cov(observation(), [[0.8, 0.0, 0.5], [0.0, 0.05, 0.0], [0.5, 0.0, 0.8]])])
    out = gate(ctx, foot_xz=(-1.0, 8.0), prediction_cov=np.array([[[1.0, 0.5], [0.5, 1.0]]]), config=UNCAPPED)
    assert out.index.tolist() == [0] and out.mahalanobis_sq[0] == pytest.approx(2.0)
    assert out.likelihood[0] == pytest.approx(math.exp(-1.0) / (2 * math.pi * math.sqrt(3.0)))
    capped = gate(ctx, foot_xz=(-1.0, 8.0), prediction_cov=np.array([[[1.0, 0.5], [0.5, 1.0]]]),
                  config=TrackletConfig(likelihood_max_det=1.0))
    assert capped.likelihood[0] == pytest.approx(math.exp(-1.0) / (2 * math.pi))


def test_motion_gate_rejects_a_distance_of_exactly_5() -> None:
    # tracking.md 2.4: sqrt(d^2) < 5. Variance 2^-16 (no prior) and an x offset of 5 * 2^-8 give d^2 = 25
    # exactly in floating point; the likelihood exp(-12.5) * 2^16 / (2 pi) = 0.039 is above the minimum score
    ctx = context([observation(var=2.0 ** -16)], cov_prior=0.0)
    assert gate(ctx, foot_xz=(-5 * 2.0 ** -8, 10.0)).index.tolist() == []
    import dataclasses

    wider = dataclasses.replace(CONFIG, gate_mahalanobis=5.0 + 1e-9)
    (out,) = gate_many(np.array([BOX], float), np.array([[-5 * 2.0 ** -8, 10.0]]), np.array([BOX], float), ctx, wider)
    assert out.index.tolist() == [0] and out.mahalanobis_sq[0] == 25.0
    assert out.likelihood[0] == pytest.approx(math.exp(-12.5) * 2.0 ** 16 / (2 * math.pi))


def test_gating_ignores_the_caller_floating_point_error_settings() -> None:
    # d^2 ~ 2000: exp(-1000) underflows to 0, which the gate expects (the candidate fails on distance)
    ctx = context([observation(var=1e-3)])
    with np.errstate(under="raise"):
        assert gate(ctx, foot_xz=(20.0, 10.0)).index.tolist() == []


@pytest.mark.parametrize(("box", "passes"), [
    ((100.0, 40.0, 101.0, 80.0), True),   # 1 px wide, on itself: IoU 1
    ((100.0, 40.0, 140.0, 41.0), True),   # 1 px tall, on itself: IoU 1
])
def test_box_iou_gate_on_one_pixel_boxes(box, passes: bool) -> None:
    ctx = context([observation(box)])
    assert (gate(ctx, box=box, prev=box).index.tolist() == [0]) is passes


def test_box_iou_gate_counts_no_overlap_between_touching_pixels() -> None:
    # 1 x 1 px observation at x = 100 and prediction at x = 101: they share no pixel, so IoU 0
    ctx = context([observation((100.0, 40.0, 101.0, 41.0))])
    box = (101.0, 40.0, 102.0, 41.0)
    assert gate(ctx, box=box, prev=box).index.tolist() == []


def test_box_iou_gate_rejects_an_iou_of_exactly_0_3() -> None:
    # tracking.md 2.4: IoU > 0.3. A 6 x 1 px observation and a 7 x 1 px prediction sharing 3 px: 3 / 10 = 0.3;
    # the 6 x 1 px prediction sharing 3 px gives 3 / 9 and passes
    ctx = context([observation((100.0, 40.0, 106.0, 41.0))])
    prev = (100.0, 40.0, 106.0, 41.0)
    assert gate(ctx, box=(103.0, 40.0, 110.0, 41.0), prev=prev).index.tolist() == []
    assert gate(ctx, box=(103.0, 40.0, 109.0, 41.0), prev=prev).index.tolist() == [0]


@pytest.mark.parametrize(("prev_height", "passes"), [(5.0, True), (4.0, False), (4.44, False)])
def test_size_similarity_gate_on_heights(prev_height: float, passes: bool) -> None:
    # h = w = w0 = 40: 1 - |40 - h0| / (2 (40 + h0)); h0 = 5: 0.611, 4: 0.591, 4.44: 0.59991 (just under 0.6)
    ctx = context([observation(var=1e-3)])
    prev = (BOX[0], BOX[1], BOX[2], BOX[1] + prev_height)
    assert (gate(ctx, prev=prev).index.tolist() == [0]) is passes


def test_size_similarity_gate_just_under_the_threshold_on_widths() -> None:
    # w0 = 4.44: 1 - 35.56 / 88.88 = 0.59991, not above 0.6
    ctx = context([observation(var=1e-3)])
    assert gate(ctx, prev=(BOX[0], BOX[1], BOX[0] + 4.44, BOX[3])).index.tolist() == []


def test_gating_without_observations_gives_empty_candidates_of_the_declared_types() -> None:
    ctx = context([])
    out = gate_many(np.array([BOX, BOX], float), np.zeros((2, 2)), np.array([BOX, BOX], float), ctx, CONFIG)
    assert len(out) == 2
    for c in out:
        assert c.index.dtype == np.int64 and c.index.shape == c.mahalanobis_sq.shape == c.likelihood.shape == (0,)
        assert associate(rect_mask(100, 40, 140, 80), c, ctx, CONFIG) is None


def test_association_score_must_exceed_the_minimum() -> None:
    # identical masks (IoU 1) x likelihood 0.02 = 0.02: not above min_association_score 0.02
    ctx = context([observation()])
    assert associate(rect_mask(100, 40, 140, 80), candidates([0.02]), ctx, CONFIG) is None
    assert associate(rect_mask(100, 40, 140, 80), candidates([0.03]), ctx, CONFIG) is not None


def test_association_ties_keep_the_first_candidate() -> None:
    ctx = context([observation(), observation()])
    assoc = associate(rect_mask(100, 40, 140, 80), candidates([0.5, 0.5]), ctx, CONFIG)
    assert assoc is not None and assoc.obs == 0 and assoc.score == pytest.approx(0.5)


@pytest.mark.parametrize("first", [
    (100, 40, 140, 45),   # 40 x 5: area ratio 200 / 1600 under the gate (the shortcut rejects it)
    (130, 40, 170, 80),   # 40 x 40 moved by 30: equal areas, IoU 10 / 70 under the gate
])
def test_a_rejected_candidate_does_not_end_the_search(first) -> None:
    ctx = context([observation(first), observation()])
    assoc = associate(rect_mask(100, 40, 140, 80), candidates([1.0, 0.5]), ctx, CONFIG)
    assert assoc is not None and assoc.obs == 1 and assoc.mask_iou == 1.0


def test_association_refuses_candidates_of_unequal_lengths() -> None:
    ctx = context([observation(), observation()])
    bad = Candidates(index=np.array([0, 1]), mahalanobis_sq=np.array([0.0]), likelihood=np.array([1.0, 1.0]))
    with pytest.raises(ValueError):
        associate(rect_mask(100, 40, 140, 80), bad, ctx, CONFIG)


def test_association_of_empty_masks_is_none() -> None:
    ctx = context([observation((100, 40, 100, 40))])
    assert ctx.areas.tolist() == [0.0]
    assert associate(rect_mask(100, 40, 100, 40), candidates([1.0]), ctx, CONFIG) is None


def test_one_pixel_masks_pass_a_high_mask_iou_gate() -> None:
    # two identical 1 px masks: IoU 1 passes gate_mask_iou 0.6
    import dataclasses

    strict = dataclasses.replace(CONFIG, gate_mask_iou=0.6)
    ctx = context([observation((100, 40, 101, 41))])
    assoc = associate(rect_mask(100, 40, 101, 41), candidates([1.0]), ctx, strict)
    assert assoc is not None and assoc.mask_iou == 1.0


def test_pair_mask_iou_is_computed_once_per_unordered_pair(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from fleetmine.mining.types import Mask

    calls: list[int] = []
    original = Mask.iou

    def counting(self, other):  # type: ignore[no-untyped-def]
        calls.append(1)
        return original(self, other)

    monkeypatch.setattr(Mask, "iou", counting)
    ctx = context([observation((100, 40, 140, 80)), observation((104, 40, 144, 80))])
    for i, j in [(0, 1), (1, 0), (0, 1)]:
        assert ctx.mask_iou(i, j) == pytest.approx(36 / 44)
    np.testing.assert_allclose(ctx.iou_submatrix(np.array([1, 0])), [[1, 36 / 44], [36 / 44, 1]])
    assert len(calls) == 1


def test_point_spacing_is_cached_and_its_depth_is_a_float64_mean() -> None:
    # z = 2^24, 1, 1, 1: a float32 sum loses the ones (2^24 + 1 rounds to 2^24); the float64 mean is exact
    pts = [[0.0, 1.0, 2.0 ** 24], [0.0, 1.0, 1.0], [0.0, 1.0, 1.0], [0.0, 1.0, 1.0]]
    ctx = FrameContext(frame=empty_frame(), observations=[_points_observation(pts, [[1.0, 0.0], [0.0, 1.0]])],
                       cov_prior=0.2)
    first = ctx.spacing(0)
    assert first.depth == (2.0 ** 24 + 3.0) / 4.0
    assert ctx.spacing(0) is first


def test_point_spacing_of_one_pixel_and_one_column_masks() -> None:
    from fleetmine.mining.backend.association import PointSpacing

    # 1 px covered by 1 point: neighbours 1 px apart in both directions
    assert PointSpacing.of(rect_mask(100, 40, 101, 41), 1, 5.0) == PointSpacing(run=1.0, rows=1.0, depth=5.0)
    # a 1 x 10 px column covered by 5 points: one point every 2 px, i.e. every second row
    assert PointSpacing.of(rect_mask(100, 40, 101, 50), 5, 5.0) == PointSpacing(run=1.0, rows=2.0, depth=5.0)


def test_rasterise_without_a_camera_depth_uses_the_fixed_kernel() -> None:
    import dataclasses

    from fleetmine.mining.backend.association import PointSpacing, rasterise

    proj, _ = _grid_projection(6, 1, 10.0)
    flat = dataclasses.replace(proj, mean_camera=np.zeros(3))
    mask = rasterise(flat, context([]), kernel=1, spacing=PointSpacing(run=6.0, rows=1.0, depth=10.0))
    assert mask.area == 16  # half-width 1 closes none of the 5 px gaps


def test_a_single_projected_point_is_a_one_pixel_projection() -> None:
    from fleetmine.mining.backend.association import project_many

    # camera point (0, 0, 10) -> u = 160, v = 60 on the synthetic camera (identity pose)
    (proj,) = project_many([np.array([[0.0, 0.0, 10.0]])], context([]))
    assert proj is not None and proj.u.tolist() == [160] and proj.v.tolist() == [60]
    assert proj.box.tolist() == [160.0, 60.0, 161.0, 61.0]


def test_projection_ignores_the_caller_floating_point_error_settings() -> None:
    from fleetmine.mining.backend.association import project_many

    # points in the camera plane (z = 0): (0, 0, 0) projects to 0 / 0, (1, 1, 0) to x / 0; both are dropped
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 10.0]])
    with np.errstate(divide="raise", invalid="raise"):
        (proj,) = project_many([pts], context([]))
    assert proj is not None and proj.u.tolist() == [160] and proj.v.tolist() == [60]


def _outlier_case(offsets, cov_xz, *, position=(0.0, 1.0, 10.0), outlier_distance: float = 10.0):
    import dataclasses

    pts = np.array([[position[0] + dx, position[1], position[2] + dz] for dx, dz in offsets])
    obs = dataclasses.replace(_points_observation(pts, cov_xz), position=np.array(position))
    ctx = FrameContext(frame=empty_frame(), observations=[obs], cov_prior=0.2, outlier_distance=outlier_distance)
    kept = ctx.points_world(0)
    return [(round(float(p[0] - position[0]), 3), round(float(p[2] - position[2]), 3)) for p in kept]


CORE = [(0.0, 0.0), (0.1, 0.1), (-0.1, -0.1), (0.05, 0.0)]


def test_prediction_point_outliers_by_the_correlated_xz_distance() -> None:
    # sxx = szz = 0.02, sxz = 0.015, det = 0.000175; d^2 = (szz dx^2 - 2 sxz dx dz + sxx dz^2) / det:
    # (0.48, -0.48): 0.2304 * 0.07 / det = 92.2 (kept); (0.6, -0.6): 144 (dropped); (0, 1): 0.02 / det = 114
    # (dropped). The observation stands at x = 2 m, so the offsets are taken from its position.
    kept = _outlier_case([*CORE, (0.48, -0.48), (0.6, -0.6), (0.0, 1.0)], [[0.02, 0.015], [0.015, 0.02]],
                         position=(2.0, 1.0, 10.0))
    assert kept == [*CORE, (0.48, -0.48)]


def test_prediction_point_at_exactly_the_outlier_distance_is_dropped() -> None:
    # tracking.md 2.5: Mahalanobis distance < 10. sxx = szz = 0.25: dx = 5 gives 0.25 * 25 / 0.0625 = 100 exactly
    assert _outlier_case([*CORE, (5.0, 0.0)], [[0.25, 0.0], [0.0, 0.25]]) == CORE
    assert _outlier_case([*CORE, (4.99, 0.0)], [[0.25, 0.0], [0.0, 0.25]]) == [*CORE, (4.99, 0.0)]


def test_prediction_point_filter_needs_more_than_three_inliers() -> None:
    unit = [[1.0, 0.0], [0.0, 1.0]]
    three, far = [(0.0, 0.0), (0.1, 0.0), (0.0, 0.1)], (20.0, 0.0)  # d^2 = 400 for the far point
    assert _outlier_case([*three, far], unit) == [*three, far]                    # 3 inliers: nothing filtered
    assert _outlier_case([*three, (0.1, 0.1), far], unit) == [*three, (0.1, 0.1)]  # 4 inliers: filtered


def test_prediction_point_filter_distance_1_and_off_when_not_positive() -> None:
    unit = [[1.0, 0.0], [0.0, 1.0]]
    four = [(0.0, 0.0), (0.1, 0.0), (0.0, 0.1), (0.1, 0.1)]
    assert _outlier_case([*four, (2.0, 0.0)], unit, outlier_distance=1.0) == four  # d^2 = 4 >= 1
    assert _outlier_case([*four, (20.0, 0.0)], unit, outlier_distance=-10.0) == [*four, (20.0, 0.0)]


def test_prediction_points_of_several_observations_when_the_last_has_no_inlier_or_no_point() -> None:
    import dataclasses

    unit = [[1.0, 0.0], [0.0, 1.0]]
    near = _points_observation([[0.0, 1.0, 10.0], [0.1, 1.0, 10.0], [0.0, 1.0, 10.1], [0.1, 1.0, 10.1]], unit)
    # every point 50 m from the observation's position: no inlier, so the filter leaves them all
    far = dataclasses.replace(near, position=np.array([50.0, 1.0, 10.0]))
    blind = dataclasses.replace(near, points=np.full((4, 3), np.nan, np.float32))
    ctx = FrameContext(frame=empty_frame(), observations=[near, near, far], cov_prior=0.2)
    ctx.prepare_points([0, 1, 2])
    assert [len(ctx.points_world(i)) for i in range(3)] == [4, 4, 4]
    ctx = FrameContext(frame=empty_frame(), observations=[near, near, blind], cov_prior=0.2)
    ctx.prepare_points([0, 1, 2])
    assert [len(ctx.points_world(i)) for i in range(3)] == [4, 4, 0]


def test_far_observations_keep_the_likelihood_of_the_capped_determinant() -> None:
    # a far stereo observation: ground variance 20 m^2 along the ray; its density peak 1 / (2 pi sqrt(det))
    # is below min_association_score / mask IoU, so uncapped (CAMOT) it can never associate
    far = observation(var=20.0)
    ctx = context([far], cov_prior=0.0)
    det = 20.0**2
    off = gate(ctx, config=UNCAPPED)
    assert off.index.tolist() == []  # 1 / (2 pi 20) = 0.008 < 0.02
    assert 1.0 / (2 * math.pi * math.sqrt(det)) < CONFIG.min_association_score
    on = gate(ctx)
    assert on.index.tolist() == [0]
    assert on.likelihood[0] == pytest.approx(1.0 / (2 * math.pi * math.sqrt(CONFIG.likelihood_max_det)))
    assert associate(rect_mask(100, 40, 140, 80), on, ctx, CONFIG) is not None
    # the distance still counts in the full covariance: one sigma off along x is d^2 = 1
    shifted = gate(ctx, foot_xz=(math.sqrt(20.0), 10.0))
    assert shifted.mahalanobis_sq[0] == pytest.approx(1.0)
    assert shifted.likelihood[0] == pytest.approx(math.exp(-0.5) / (2 * math.pi * math.sqrt(8.0)))
    assert gate(ctx, foot_xz=(math.sqrt(26 * 20.0), 10.0)).index.tolist() == []  # d^2 = 26: outside the gate


def test_near_observations_are_unchanged_by_the_cap() -> None:
    ctx = context([observation(var=0.3)])  # det (0.5)^2 = 0.25 < 8
    (got,) = gate_many(np.array([BOX], float), np.array([(0.0, 10.0)]), np.array([BOX], float), ctx, CONFIG)
    (ref,) = gate_many(np.array([BOX], float), np.array([(0.0, 10.0)]), np.array([BOX], float), ctx, UNCAPPED)
    assert got.likelihood[0] == pytest.approx(ref.likelihood[0]) == pytest.approx(1.0 / (2 * math.pi * 0.5))


def test_likelihood_cap_at_a_disparity_follows_the_rig() -> None:
    """``likelihood_cap_disparity_px``: the normaliser's cap is the determinant of the front end's
    covariance (+ prior) of a point straight ahead at that disparity, so a narrower rig (smaller
    f b) reaches it nearer; sensor-depth frames and the setting 0 keep ``likelihood_max_det``."""
    import dataclasses

    from fleetmine.mining.backend.association import likelihood_cap
    from fleetmine.mining.frontend.observations import stereo_covariances

    config = TrackletConfig(likelihood_cap_disparity_px=10.5, likelihood_cap_min_det=0.0)
    frame = dataclasses.replace(empty_frame(), baseline=0.5, disparity_sigma_px=0.5)
    ctx = FrameContext(frame=frame, observations=[], cov_prior=0.2)
    z = frame.calibration.fx * 0.5 / 10.5
    cov = stereo_covariances(np.array([[0.0, 0.0, z]]), frame.calibration, 0.5, pixel_variance=0.5)[0]
    expected = float(np.linalg.det(cov[[0, 2]][:, [0, 2]] + 0.2 * np.eye(2)))
    assert likelihood_cap(ctx, config) == pytest.approx(expected)
    narrow = FrameContext(frame=dataclasses.replace(frame, baseline=0.3), observations=[], cov_prior=0.2)
    assert likelihood_cap(narrow, config) < expected  # nearer, so less noise at the cap
    assert likelihood_cap(ctx, TrackletConfig(likelihood_cap_disparity_px=0.0)) == CONFIG.likelihood_max_det  # setting 0
    sensor = FrameContext(frame=empty_frame(), observations=[], cov_prior=0.2)  # baseline 0: RGB-D
    assert likelihood_cap(sensor, config) == CONFIG.likelihood_max_det
    # the gate's likelihood uses it: an observation noisier than the cap is scored at the cap
    obs = _with_cov(observation(), [[4.0, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 40.0]])
    ctx = FrameContext(frame=frame, observations=[obs], cov_prior=0.2)
    out = gate(ctx, config=config)
    assert out.likelihood[0] == pytest.approx(1.0 / (2 * math.pi * math.sqrt(expected)))
    fresh = lambda: FrameContext(frame=frame, observations=[], cov_prior=0.2)  # noqa: E731 (the cap is cached per frame)
    floored = TrackletConfig(likelihood_cap_disparity_px=10.5, likelihood_cap_min_det=2 * expected, likelihood_max_det=0.0)
    assert likelihood_cap(fresh(), floored) == 2 * expected  # never below likelihood_cap_min_det ...
    bounded = TrackletConfig(likelihood_cap_disparity_px=10.5, likelihood_cap_min_det=0.0, likelihood_max_det=expected / 2)
    assert likelihood_cap(fresh(), bounded) == expected / 2  # ... nor above likelihood_max_det
