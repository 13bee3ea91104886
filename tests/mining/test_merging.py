"""Merging selected tracklets by the lambda criterion (matches / min(|A|, |B|) >= lambda)."""

from __future__ import annotations

import numpy as np
import pytest

from fleetmine.mining.config import MergeConfig
from fleetmine.mining.kalman import KalmanState
from fleetmine.mining.merging import SelectedTracklet, merge_tracklets
from fleetmine.mining.tracklets import Tracklet, TrackletFrame
from fleetmine.mining.types import Mask


def box_mask(x0: int, w: int = 10) -> Mask:
    full = np.zeros((20, 100), bool)
    full[5:15, x0:x0 + w] = True
    return Mask.from_full(full)


def selected(tid: int, frames: dict[int, int], posterior=None, unary: float = 1.0) -> SelectedTracklet:
    """A selected tracklet whose mask at frame f starts at column frames[f]."""
    states = {f: TrackletFrame(frame=f, timestamp_ns=f, mask=box_mask(x), obs=0, position=np.zeros(3),
                               extent=np.ones(3), objectness=0.9) for f, x in frames.items()}
    tracklet = Tracklet(id=tid, created=min(frames), frames=states, kf=KalmanState(mean=np.zeros(8), cov=np.eye(8)),
                        points=np.zeros((1, 3)), spacing=None, posterior=posterior,  # type: ignore[arg-type]
                        last_inlier=max(frames), n_inliers=len(frames))
    return SelectedTracklet(tracklet=tracklet, unary={f: unary for f in frames})


def test_overlapping_tracklets_merge() -> None:
    a = selected(1, {f: 10 for f in range(0, 10)})
    b = selected(2, {f: 11 for f in range(6, 14)})  # 4 common frames, IoU 9/11 > 0.5; 4 / min(10, 8) = 0.5
    tracks = merge_tracklets([a, b], MergeConfig())
    assert len(tracks) == 1 and tracks[0].members == (1, 2) and sorted(tracks[0].frames) == list(range(14))


def test_lambda_below_threshold_keeps_them_apart() -> None:
    a = selected(1, {f: 10 for f in range(0, 10)})
    b = selected(2, {f: 11 for f in range(7, 15)})  # 3 / 8 < 0.5
    assert len(merge_tracklets([a, b], MergeConfig())) == 2
    assert len(merge_tracklets([a, b], MergeConfig(lambda_min=0.3))) == 1


def test_gamma_counts_only_well_overlapping_frames() -> None:
    a = selected(1, {f: 10 for f in range(0, 6)})
    b = selected(2, {f: 16 for f in range(0, 6)})  # IoU 4/16 = 0.25 < gamma
    assert len(merge_tracklets([a, b], MergeConfig())) == 2
    assert len(merge_tracklets([a, b], MergeConfig(gamma=0.2))) == 1


def test_merging_is_transitive_and_ids_follow_first_frame() -> None:
    a = selected(5, {f: 10 for f in range(10, 16)})
    b = selected(3, {f: 10 for f in range(13, 20)})
    c = selected(9, {f: 10 for f in range(16, 23)})  # 4 common with b: 4 / 7 >= 0.5; none with a
    d = selected(1, {f: 60 for f in range(12, 18)}, posterior=np.array([0.8, 0.2]))
    tracks = merge_tracklets([a, b, c, d], MergeConfig())
    assert [t.members for t in tracks] == [(3, 5, 9), (1,)]
    assert [t.id for t in tracks] == [1, 2]
    assert tracks[1].posterior is not None and tracks[1].posterior[0] == pytest.approx(0.8)


def test_higher_unary_member_gives_the_mask() -> None:
    a = selected(1, {f: 10 for f in range(0, 6)}, unary=1.0)
    b = selected(2, {f: 11 for f in range(0, 6)}, unary=3.0)
    (track,) = merge_tracklets([a, b], MergeConfig())
    assert track.frames[3].mask.x0 == 11


def test_short_tracks_can_be_dropped() -> None:
    a = selected(1, {0: 10, 1: 10})
    assert merge_tracklets([a], MergeConfig(min_track_frames=3)) == []


def test_tracklets_that_take_turns_merge_over_their_unselected_frames() -> None:
    """Two near-duplicates on one object, each selected in only half of their common frames (the
    pairwise penalty makes them exclusive): merged with overlap "tracklet", apart with "selected"."""
    a = selected(1, {f: 10 for f in range(0, 10)})
    b = selected(2, {f: 11 for f in range(0, 10)})
    a.unary.clear()
    a.unary.update({f: 1.0 for f in range(0, 5)})
    b.unary.clear()
    b.unary.update({f: 1.0 for f in range(5, 10)})
    (track,) = merge_tracklets([a, b], MergeConfig())
    assert track.members == (1, 2) and sorted(track.frames) == list(range(10))
    assert len(merge_tracklets([a, b], MergeConfig(overlap="selected"))) == 2
