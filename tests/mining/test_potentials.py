"""CAMOT's potentials and the tracklet life cycle on hand-built tracklets: the unary with its time
decay, the pairwise overlap penalty that alone decides a selection, online tracklet NMS and the
allowed hole. Expected values are written out from the definitions (tracking.md 2.6-2.7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleetmine.mining.backend import tracklet_steps
from fleetmine.mining.backend.association import FrameContext
from fleetmine.mining.config import MergeConfig, MiningConfig, SelectionConfig, TrackletConfig
from fleetmine.mining.backend.selection import pairwise_matrix, select_frame
from fleetmine.mining.backend.session import MiningSession
from fleetmine.mining.backend.tracklet_steps import allowed_hole, frame_dt, min_pixels, terminate
from fleetmine.mining.backend.tracklet_types import fold_posterior
from fleetmine.mining.backend.tracklets import Tracklet, TrackletFrame, TrackletTracker

from mining_synth import Box, empty_frame, rect_observation, scene


def tracker_with(frames: range, boxes: list[tuple[int, int, int, int]], config: TrackletConfig | None = None,
                 selection: SelectionConfig | None = None) -> TrackletTracker:
    """A tracker whose frame contexts hold one rectangular observation per box in every frame."""
    tracker = TrackletTracker(config or TrackletConfig(), selection or SelectionConfig())
    for f in frames:
        tracker.contexts[f] = FrameContext(frame=empty_frame(f), observations=[rect_observation(b) for b in boxes], cov_prior=0.2)
    return tracker


def tracklet(tid: int, tracker: TrackletTracker, obs: int, frames, *, objectness: float = 0.9, association: float = 0.5,
             predicted=(), created: int = 0) -> Tracklet:
    out = {}
    for f in frames:
        o = tracker.contexts[f].observations[obs]
        miss = f in predicted
        out[f] = TrackletFrame(frame=f, timestamp_ns=f * 100_000_000, mask=o.mask, obs=-1 if miss else obs,
                               position=o.position, extent=o.extent, objectness=0.0 if miss else objectness,
                               association=0.0 if miss else association)
    inliers = [f for f in frames if f not in predicted]
    return Tracklet(id=tid, created=created, frames=out, kf=None, points=np.zeros((0, 3)), spacing=None,  # type: ignore[arg-type]
                    posterior=None, last_inlier=max(inliers), n_inliers=len(inliers))


def test_unary_decays_with_the_distance_to_the_frame() -> None:
    tracker = tracker_with(range(0, 16), [(100, 40, 140, 80)])
    t = tracklet(1, tracker, 0, [0, 2, 5, 7, 9, 10, 11, 15], predicted={7}, objectness=0.6, association=0.4)
    s = SelectionConfig()  # window 10 (+-5 frames), tau 30, w1 0.8, w2 0.2
    per_inlier = s.w1 * 0.6 + s.w2 * 0.4
    # t = 10: inliers 5, 9, 10, 11, 15 lie in [5, 15]; 7 is predicted (no inlier data), 0 and 2 are outside
    expected = per_inlier * sum(math.exp(-abs(10 - f) / s.tau) for f in (5, 9, 10, 11, 15))
    assert tracker.unary(t, 10) == pytest.approx(expected)
    past_only = per_inlier * sum(math.exp(-abs(10 - f) / s.tau) for f in (5, 9, 10))
    assert tracker.unary(t, 10, future=False) == pytest.approx(past_only)
    faster = TrackletTracker(TrackletConfig(), SelectionConfig(tau=2.0))
    faster.contexts = tracker.contexts
    assert faster.unary(t, 10) == pytest.approx(per_inlier * sum(math.exp(-abs(10 - f) / 2.0) for f in (5, 9, 10, 11, 15)))


def test_pairwise_penalty_is_the_summed_mask_iou_of_common_inlier_frames() -> None:
    # two 30 x 40 rectangles 10 px apart: IoU 20 / 40 = 0.5; in frames 0-10 both are inliers, except 3 (b predicted)
    tracker = tracker_with(range(0, 11), [(100, 40, 130, 80), (110, 40, 140, 80)])
    a = tracklet(1, tracker, 0, range(0, 11))
    b = tracklet(2, tracker, 1, range(0, 11), predicted={3})
    b.frames[3] = TrackletFrame(frame=3, timestamp_ns=0, mask=b.frames[2].mask, obs=-1, position=np.zeros(3),
                                extent=np.ones(3))
    q = pairwise_matrix([a, b], 5, tracker, SelectionConfig())
    common = 10  # frames 0..10 in the window [0, 10], without 3
    assert q[0, 1] == q[1, 0] == pytest.approx(-0.5 * 0.5 * common * 0.5)
    assert q[0, 0] == q[1, 1] == 0.0


def _decays(t: int, frames) -> float:
    return sum(math.exp(-abs(t - f) / 30.0) for f in frames)


@pytest.mark.parametrize(("boxes", "both"), [
    ([(100, 40, 130, 80), (100, 40, 130, 80)], False),   # the same mask: the penalty decides
    ([(100, 40, 130, 80), (110, 40, 140, 80)], False),   # IoU 0.5
    ([(100, 40, 130, 80), (200, 40, 230, 80)], True),    # apart: no penalty
])
def test_only_the_pairwise_term_keeps_two_overlapping_tracklets_apart(boxes, both: bool) -> None:
    tracker = tracker_with(range(0, 11), boxes)
    a = tracklet(1, tracker, 0, range(0, 11), objectness=0.32, association=0.2)
    b = tracklet(2, tracker, 1, range(0, 11), objectness=0.3, association=0.2)
    chosen, unary = select_frame([a, b], 5, tracker, SelectionConfig())
    # each alone: unary = decays * (0.8 objectness + 0.2 association) - e1 > 0
    expected = [_decays(5, range(0, 11)) * (0.8 * o + 0.2 * 0.2) - 2.0 for o in (0.32, 0.3)]
    assert unary.tolist() == pytest.approx(expected) and min(expected) > 0
    assert [t.id for t in chosen] == ([1, 2] if both else [1])


def test_negative_unaries_are_never_selected() -> None:
    tracker = tracker_with(range(0, 11), [(100, 40, 130, 80)])
    weak = tracklet(1, tracker, 0, range(0, 11), objectness=0.1, association=0.0)
    chosen, unary = select_frame([weak], 5, tracker, SelectionConfig())
    assert chosen == [] and unary[0] == pytest.approx(_decays(5, range(0, 11)) * 0.08 - 2.0)


def _nms_tracker(boxes, lengths, scores, *, created=(0, 0), threshold: float = 0.8) -> tuple[TrackletTracker, list[Tracklet]]:
    tracker = tracker_with(range(0, 12), boxes, TrackletConfig(nms_threshold=threshold))
    tracklets = []
    for k, (n, score) in enumerate(zip(lengths, scores, strict=True)):
        t = tracklet(k + 1, tracker, k, range(12 - n, 12), created=created[k])
        t.score = score
        tracklets.append(t)
    tracker.active = list(tracklets)
    return tracker, tracklets


def test_nms_suppresses_the_weaker_of_two_overlapping_hypotheses() -> None:
    # IoU 36 / 44 = 0.818 in each of 10 common frames: summed IoU / longer length 0.818 > 0.8
    tracker, (a, b) = _nms_tracker([(100, 40, 140, 80), (104, 40, 144, 80)], (10, 10), (1.0, 2.0))
    tracker._suppress(11)
    assert tracker.active == [b] and tracker.suppressed == 1


@pytest.mark.parametrize("case", ["overlap below the threshold", "lengths too different", "one is still young"])
def test_nms_keeps_hypotheses_it_must_not_compare(case: str) -> None:
    boxes, lengths, created = [(100, 40, 140, 80), (104, 40, 144, 80)], (10, 10), (0, 0)
    if case == "overlap below the threshold":
        boxes = [(100, 40, 140, 80), (105, 40, 145, 80)]  # IoU 35 / 45 = 0.778
    elif case == "lengths too different":
        lengths = (10, 6)  # 6 / 10 < nms_length_ratio 0.7
    else:
        created = (0, 8)  # created 8 > 11 - nms_front (4): not passive yet
    tracker, both = _nms_tracker(boxes, lengths, (1.0, 2.0), created=created)
    tracker._suppress(11)
    assert tracker.active == both and tracker.suppressed == 0


def test_nms_in_the_tracker_removes_near_duplicate_hypotheses() -> None:
    # two proposals per frame on one object, 0.2 m apart: two hypotheses start together in frame 2;
    # once passive (4 frames later) NMS drops the weaker one, which without NMS lives to the end
    frames = scene([Box(x=-2.0, z=10), Box(x=-2.2, z=10)], 20)

    def run_tracker(nms: bool) -> TrackletTracker:
        tracker = TrackletTracker(TrackletConfig(nms=nms), SelectionConfig())
        for frame, obs in frames:
            tracker.update(frame, obs)
        return tracker

    with_nms, without = run_tracker(True), run_tracker(False)
    assert with_nms.suppressed >= 1 and without.suppressed == 0
    assert sorted(t.id for t in without.active) == [1, 2]
    assert 2 not in {t.id for t in with_nms.active} and 1 in {t.id for t in with_nms.active}


@pytest.mark.parametrize(("inliers", "allowed"), [(1, 1), (4, 1), (8, 2), (12, 2), (13, 3), (18, 4), (40, 5)])
def test_allowed_hole_grows_with_the_inliers(inliers: int, allowed: int) -> None:
    # min(max_hole 5, max(1, round(0.2 n)))
    assert allowed_hole(inliers, TrackletConfig()) == allowed


def run(frames, config: MiningConfig):
    session = MiningSession(config)
    for frame, obs in frames:
        session.update(frame, obs)
    return session.finish()


@pytest.mark.parametrize(("hole", "tracks"), [(2, 1), (3, 2)])
def test_a_hole_within_the_allowed_length_is_bridged_without_gap_linking(hole: int, tracks: int) -> None:
    # 12 inliers before the hole: allowed hole round(0.2 x 12) = 2; gap linking off, so only the
    # tracklet's own prediction can bridge it
    drop = {(k, 0) for k in range(12, 12 + hole)}
    config = MiningConfig(merging=MergeConfig(link_gap=0))
    result = run(scene([Box(x=-2, z=10)], 30, ego_speed=1.0, drop=drop), config)
    assert len(result.tracks) == tracks
    if tracks == 1:
        (track,) = result.tracks
        assert [track.frames[k].obs for k in range(12, 12 + hole)] == [-1] * hole and track.frames[12 + hole].obs >= 0


# -- the tracker's small rules, each on both sides ------------------------------------------------
def _ctx_at(camera_z: float = 0.0, index: int = 0, timestamp_ns: int | None = None) -> FrameContext:
    import dataclasses

    frame = empty_frame(index)
    pose = np.eye(4)
    pose[2, 3] = camera_z
    frame = dataclasses.replace(frame, pose=pose, timestamp_ns=frame.timestamp_ns if timestamp_ns is None else timestamp_ns)
    return FrameContext(frame=frame, observations=[], cov_prior=0.2)


def _state(x: float, z: float):
    from fleetmine.mining.backend.kalman import KalmanState

    return KalmanState(mean=np.array([x, 1.65, z, 0.0, 0.0, 1.0, 1.5, 1.0]), cov=np.eye(8))


@pytest.mark.parametrize(("x", "z", "outside"), [
    (0.0, 1.3, False), (0.0, 1.29, True),        # exit_rear 1.3 m in front of the camera
    (0.0, 80.0, False), (0.0, 80.01, True),      # exit_far 80 m
    (10.2, 10.0, False), (10.4, 10.0, True),     # right image edge at x = z (cx 160, fx 160) + 0.3 m
    (-10.2, 10.0, False), (-10.4, 10.0, True),   # left edge at x = -z
])
def test_exit_zones_in_the_camera_frame(x: float, z: float, outside: bool) -> None:
    # the camera stands 10 m along the world z axis: the footpoint is given in the world frame
    assert tracklet_steps.outside(_state(x, z + 10.0), _ctx_at(camera_z=10.0), TrackletConfig()) is outside


def test_time_steps_and_minimum_mask_size() -> None:
    config = TrackletConfig(dt=0.05, min_mask_pixels=100)
    assert frame_dt(_ctx_at(index=3), _ctx_at(index=4), config) == 0.1  # 100 ms between the log times
    assert frame_dt(_ctx_at(index=4), _ctx_at(index=3), config) == -0.1  # backwards in time
    # two frames with one timestamp: config.dt per frame step
    same = frame_dt(_ctx_at(index=3, timestamp_ns=7), _ctx_at(index=6, timestamp_ns=7), config)
    assert same == pytest.approx(0.15)
    # min_mask_pixels (here 100) is at KITTI's 1242 x 375; the 320 x 120 camera scales it by the area ratio
    assert min_pixels(_ctx_at(), config) == pytest.approx(100 * 320 * 120 / (1242 * 375))


def test_posterior_folding() -> None:
    assert fold_posterior(None, None) is None
    first = fold_posterior(None, [0.5, 0.25, 0.25])
    assert first.dtype == np.float64 and first.tolist() == [0.5, 0.25, 0.25]
    assert fold_posterior(first, np.array([0.0, 1.0, 0.0])).tolist() == [0.25, 0.625, 0.125]
    # a miss pulls the posterior half way to uniform
    assert fold_posterior(np.array([1.0, 0.0]), None).tolist() == [0.75, 0.25]
    source = np.array([0.2, 0.8])
    assert fold_posterior(None, source) is not source


def test_inliers_overlap_and_termination() -> None:
    tracker = tracker_with(range(0, 6), [(100, 40, 140, 80), (104, 40, 144, 80)])
    a = tracklet(1, tracker, 0, range(0, 6), predicted={2})
    b = tracklet(2, tracker, 1, range(1, 6), predicted={4})
    assert [f.frame for f in a.inliers()] == [0, 1, 3, 4, 5]  # observation index 0 is an inlier
    iou = 36 / 44
    # common inlier frames: 1, 3, 5 (2: a predicted, 4: b predicted, 0: b absent)
    assert tracker.overlap(a, b) == pytest.approx(3 * iou)
    assert tracker.overlap(a, b, frames=[3, 5]) == pytest.approx(2 * iou)
    assert tracker.overlap(a, b, frames=[0, 2, 4]) == 0.0
    del tracker.contexts[5]  # a released frame context does not count
    assert tracker.overlap(a, b) == pytest.approx(2 * iou)
    a.last_inlier = 3
    terminate(a)
    assert a.active is False and sorted(a.frames) == [0, 1, 2, 3]


def test_finish_counts_and_release_before() -> None:
    frames = scene([Box(x=-2.0, z=10)], 8)
    tracker = TrackletTracker(TrackletConfig(), SelectionConfig())
    for frame, obs in frames:
        tracker.update(frame, obs)
    tracker.exported = 5
    ended = tracker.finish()
    assert len(ended) == 1 and tracker.exported == 6 and tracker.active == []
    tracker.release_before(4)
    assert sorted(tracker.contexts) == [4, 5, 6, 7]


def test_a_constant_class_posterior_survives_seeding_refiltering_and_merging() -> None:
    # every observation says (0.7, 0.2, 0.1): folding (p + p_obs) / 2 keeps it; a frame folded as a
    # miss would pull it towards uniform
    result = run(scene([Box(x=-2, z=12, posterior=(0.7, 0.2, 0.1))], 15), MiningConfig())
    (track,) = result.tracks
    assert track.posterior is not None and track.posterior.tolist() == pytest.approx([0.7, 0.2, 0.1])


def test_a_repeated_frame_index_is_refused() -> None:
    from fleetmine.core.errors import MiningError

    tracker = TrackletTracker(TrackletConfig(), SelectionConfig())
    frames = scene([Box(x=-2, z=10)], 2)
    tracker.update(*frames[0])
    with pytest.raises(MiningError, match="frames must increase"):
        tracker.update(*frames[0])


def test_tracklets_that_end_are_counted_as_they_end() -> None:
    # the object is seen in frames 0-9 only; its hypothesis ends once the allowed hole is used up
    frames = scene([Box(x=-2, z=10)], 20, drop={(k, 0) for k in range(10, 20)})
    tracker = TrackletTracker(TrackletConfig(), SelectionConfig())
    ended = []
    for frame, obs in frames:
        ended += tracker.update(frame, obs)
    assert len(ended) == 1 and tracker.exported == 1 and tracker.active == []
    assert max(ended[0].frames) == 9 and ended[0].active is False
    assert tracker.finish() == [] and tracker.exported == 1


def test_pairwise_counts_only_the_window_around_the_frame() -> None:
    # frames 0-20, t = 10, window 10: frames 5..15 count; frame 7 has no context (released); b is absent after 13
    tracker = tracker_with(range(0, 21), [(100, 40, 130, 80), (110, 40, 140, 80)])
    a = tracklet(1, tracker, 0, range(0, 21))
    b = tracklet(2, tracker, 1, range(0, 14))
    del tracker.contexts[7]
    q = pairwise_matrix([a, b], 10, tracker, SelectionConfig())
    common = len([s for s in range(5, 16) if s != 7 and s <= 13])  # 5, 6, 8, ..., 13
    assert q[0, 1] == pytest.approx(-0.5 * 0.5 * common * 0.5)


def test_selection_skips_negative_candidates_among_positive_ones() -> None:
    tracker = tracker_with(range(0, 11), [(100, 40, 130, 80), (200, 40, 230, 80), (150, 10, 160, 20)])
    strong = tracklet(1, tracker, 0, range(0, 11), objectness=0.32, association=0.2)
    weak = tracklet(2, tracker, 2, range(0, 11), objectness=0.1, association=0.0)
    other = tracklet(3, tracker, 1, range(0, 11), objectness=0.3, association=0.2)
    for full in (False, True):
        chosen, unary = select_frame([strong, weak, other], 5, tracker, SelectionConfig(full_camot_branching=full))
        assert [t.id for t in chosen] == [1, 3] and unary[1] < 0


def test_brute_force_prefers_the_empty_selection_on_ties_and_takes_16() -> None:
    from fleetmine.mining.backend.selection import brute_force

    m, e = brute_force(np.zeros((3, 3)))
    assert m.tolist() == [False, False, False] and e == 0.0
    m, e = brute_force(np.eye(16))
    assert m.all() and e == 16.0
    with pytest.raises(Exception, match="limited to 16 candidates, not 17"):
        brute_force(np.eye(17))


def test_the_pairwise_window_ends_half_a_window_after_the_frame() -> None:
    # both tracklets overlap (IoU 0.5) in every frame 0-20; at t = 10 with window 10 exactly the frames
    # 5..15 count (11 frames), not 16: the window is [t - W/2, t + W/2]
    tracker = tracker_with(range(0, 21), [(100, 40, 130, 80), (110, 40, 140, 80)])
    a = tracklet(1, tracker, 0, range(0, 21))
    b = tracklet(2, tracker, 1, range(0, 21))
    q = pairwise_matrix([a, b], 10, tracker, SelectionConfig())
    assert q[0, 1] == pytest.approx(-0.5 * 0.5 * 11 * 0.5)
    q_narrow = pairwise_matrix([a, b], 10, tracker, SelectionConfig(window=4))  # frames 8..12
    assert q_narrow[0, 1] == pytest.approx(-0.5 * 0.5 * 5 * 0.5)


@pytest.mark.parametrize("full", [False, True])
def test_full_camot_branching_finds_the_pair_that_greedy_misses(full: bool) -> None:
    # A (60 px wide) overlaps B and C (30 px each, side by side) with mask IoU 0.5 each; B and C do not
    # overlap. Over frames 0-10 at t = 5: q_AB = q_AC = -0.5 e2 * 11 frames * 0.5 = -1.375.
    # Unaries u = D (0.8 o + 0.2 * 0.5) - e1 with D = sum_f exp(-|5 - f| / 30) = 10.058:
    # o_A = 0.6206 -> u_A = 4.0, o_B = o_C = 0.4342 -> u_B = u_C = 2.5.
    # Greedy (branching 1) takes A first (largest gain); B or C then gains 2.5 + 2 (-1.375) < 0: {A}, 4.0.
    # CAMOT's table for 3 candidates branches 50 wide: B first, then C (gain 2.5): {B, C}, 5.0 > 4.0.
    tracker = tracker_with(range(0, 11), [(100, 40, 160, 80), (100, 40, 130, 80), (130, 40, 160, 80)])
    a = tracklet(1, tracker, 0, range(0, 11), objectness=0.6206431, association=0.5)
    b = tracklet(2, tracker, 1, range(0, 11), objectness=0.4342323, association=0.5)
    c = tracklet(3, tracker, 2, range(0, 11), objectness=0.4342323, association=0.5)
    config = SelectionConfig(branching=(1,), full_camot_branching=full)
    chosen, unary = select_frame([a, b, c], 5, tracker, config)
    assert unary.tolist() == pytest.approx([4.0, 2.5, 2.5], abs=1e-5)
    assert pairwise_matrix([a, b, c], 5, tracker, config)[0, 1:].tolist() == pytest.approx([-1.375, -1.375])
    assert sorted(t.id for t in chosen) == ([2, 3] if full else [1])
