"""Gated association (tracking.md 2.4) on hand-built frames: each gate is put on both sides of its
threshold, with the expected distances and scores worked out from the definitions.

Observations are rectangles on the synthetic 320 x 120 camera (tests/mining/synth.py) whose
footpoints and covariances are chosen so that one gate decides at a time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleetmine.mining.association import Candidates, FrameContext, associate, gate_many
from fleetmine.mining.config import TrackletConfig
from mining_synth import empty_frame, rect_mask, rect_observation

CONFIG = TrackletConfig()  # gate_mahalanobis 5, min_association_score 0.02, gate_box_iou 0.3,
#                            gate_size_similarity 0.6, gate_mask_iou 0.25
BOX = (100.0, 40.0, 140.0, 80.0)  # 40 x 40 px


def observation(box=BOX, *, foot_xz=(0.0, 10.0), var: float = 0.3):
    return rect_observation(box, foot_xz=foot_xz, var=var)


def context(observations, cov_prior: float = 0.2) -> FrameContext:
    return FrameContext(frame=empty_frame(), observations=observations, cov_prior=cov_prior)


def gate(ctx: FrameContext, *, box=BOX, foot_xz=(0.0, 10.0), prev=BOX, prediction_cov=None) -> Candidates:
    (out,) = gate_many(np.array([box], float), np.array([foot_xz], float), np.array([prev], float), ctx, CONFIG,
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


@pytest.mark.parametrize(("shift", "passes"), [(21, True), (22, False)])
def test_box_iou_gate(shift: int, passes: bool) -> None:
    # a 40 x 40 box moved sideways by s: IoU = 40 (40 - s) / (3200 - 40 (40 - s)); s = 21: 0.311, s = 22: 0.290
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


@pytest.mark.parametrize(("shift", "iou"), [(23, 17 / 63), (25, 15 / 65)])
def test_mask_iou_gate(shift: int, iou: float) -> None:
    # equal areas (the area-ratio shortcut cannot decide): IoU of 40 x 40 squares moved by s = (40 - s) / (40 + s)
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

    from fleetmine.mining.association import project_many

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
    from fleetmine.mining.association import project_many

    ctx = context([])
    camera = np.stack([np.linspace(-2.0, 2.0, n) ** 3, np.zeros(n), np.full(n, 10.0)], axis=1)
    (proj,) = project_many([camera], ctx)
    stride = max(1, n // 50)
    np.testing.assert_allclose(proj.mean_camera, camera[::stride].mean(axis=0))
    assert proj.box[0] == int(160 + 16 * camera[0, 0]) and proj.box[2] == int(160 + 16 * camera[-1, 0]) + 1


def _grid_projection(step_u: int, step_v: int, z: float):
    from fleetmine.mining.association import Projection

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
])
def test_rasterise_closes_gaps_as_wide_as_the_point_spacing(step, run, rows, depth, z, filled: bool) -> None:
    from fleetmine.mining.association import PointSpacing, rasterise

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
    from fleetmine.mining.association import PointSpacing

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
