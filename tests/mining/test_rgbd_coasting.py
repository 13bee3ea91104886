"""RGB-D tracks coasted through the depth border band (``fleetmine.mining.backend.coasting``)."""

from __future__ import annotations

import numpy as np
import pytest

from fleetmine.mining import MiningConfig, load_config
from fleetmine.mining.backend.coasting import BandFrame, coast_tracks
from fleetmine.mining.backend.merging import MinedTrack
from fleetmine.mining.backend.tracklet_types import TrackletFrame
from fleetmine.mining.types import Mask

W, H, LEFT, RIGHT = 640, 480, 23, 21


def _frames(n: int = 20, left: int = LEFT, right: int = RIGHT) -> dict[int, BandFrame]:
    return {t: BandFrame(timestamp_ns=t * 66_666_667, width=W, height=H, left=left, right=right) for t in range(n)}


def _state(t: int, box: tuple[int, int, int, int]) -> TrackletFrame:
    x0, y0, x1, y1 = box
    mask = Mask(x0=x0, y0=y0, crop=np.ones((y1 - y0, x1 - x0), bool), image_size=(H, W))
    return TrackletFrame(frame=t, timestamp_ns=t * 66_666_667, mask=mask, obs=0, position=np.array([3.0, 0.5, 6.0]),
                         extent=np.array([0.5, 1.7, 0.5]))


def _track(boxes: dict[int, tuple[int, int, int, int]]) -> MinedTrack:
    return MinedTrack(id=1, frames={t: _state(t, b) for t, b in boxes.items()}, members=(1,), posterior=None, score=1.0)


def _leaving_right(first: int = 0, last: int = 9, speed: int = 3) -> MinedTrack:
    """A pedestrian whose left edge moves right 3 px a frame, its box cut at the right band (619)."""
    return _track({t: (560 + speed * t, 200, W - RIGHT, 350) for t in range(first, last + 1)})


def test_a_track_leaving_through_the_right_band_coasts_out_of_the_image() -> None:
    out = coast_tracks([_leaving_right()], _frames(), max_frames=8, min_speed_px=0.5)[0]
    assert sorted(out.frames) == list(range(18))  # 8 more frames (its left edge at 590 ... 611)
    for t in range(10, 18):
        state = out.frames[t]
        assert state.obs == -1 and state.box == (560.0 + 3 * t, 200.0, float(W), 350.0)
        assert state.timestamp_ns == t * 66_666_667
        np.testing.assert_array_equal(state.position, [3.0, 0.5, 6.0])
    short = coast_tracks([_leaving_right()], _frames(14), max_frames=8, min_speed_px=0.5)[0]
    assert max(short.frames) == 13  # not past the recording's last frame
    narrow = coast_tracks([_leaving_right(speed=6)], _frames(30), max_frames=20, min_speed_px=0.5)[0]
    assert max(narrow.frames) == 12  # left edge 632 at frame 12; 638 at 13 leaves a box under 4 px


def test_a_track_entering_through_the_left_band_coasts_back_to_its_first_frames() -> None:
    track = _track({t: (0, 200, LEFT + 2 + 4 * (t - 10), 350) for t in range(10, 16)})  # right edge moves in 4 px/frame
    out = coast_tracks([track], _frames(), max_frames=8, min_speed_px=0.5)[0]
    assert sorted(out.frames) == list(range(5, 16))  # frames 9 .. 5: right edge 21, 17, 13, 9, 5; 1 at 4 is too narrow
    assert out.frames[7].box == (0.0, 200.0, 13.0, 350.0) and out.frames[7].obs == -1


def test_no_coasting_without_a_band_inwards_motion_or_a_band_contact() -> None:
    frames = _frames()
    assert coast_tracks([_leaving_right()], _frames(right=0, left=0), max_frames=8, min_speed_px=0.5)[0].frames.keys() \
        == set(range(10))  # stereo: no band
    standing = _leaving_right(speed=0)
    assert coast_tracks([standing], frames, max_frames=8, min_speed_px=0.5)[0] is standing  # not moving out
    inside = _track({t: (300 + 3 * t, 200, 350 + 3 * t, 350) for t in range(10)})
    assert coast_tracks([inside], frames, max_frames=8, min_speed_px=0.5)[0] is inside  # nowhere near the band
    assert coast_tracks([_leaving_right()], frames, max_frames=8, min_speed_px=4.0)[0].frames.keys() == set(range(10))
    track = _leaving_right()
    assert coast_tracks([track], frames, max_frames=0, min_speed_px=0.5) == [track]  # off


def test_config() -> None:
    merging = load_config(None).merging
    assert (merging.band_coast_frames, merging.band_coast_min_speed_px) == (8, 0.5)
    assert MiningConfig().merging.band_coast_frames == 8


@pytest.mark.slow
def test_coasting_recovers_a_pedestrian_leaving_the_image_on_the_rgbd_tuning_drive(tmp_path) -> None:
    """RGB-D tuning seed 7 (30 full-size frames, the Xtion model): a pedestrian 2.8 m away leaves the
    image on the right, almost wholly inside the 21 px band; within 10 m coasting raises the known
    objects recalled from 0 to 1 of 1 (benchmarks/mining_rgbd_diagnose.py)."""
    from tests.mining.drives import recall_on_and_off

    recall = recall_on_and_off(tmp_path, kind="rgbd", seed=7, frames=30,
                               off_toml="[merging]\nband_coast_frames = 0\n", distance_split=10.0)
    assert recall["off"]["known_near"] == (0, 1) and recall["on"]["known_near"] == (1, 1)
