"""The motion likelihood's cap at a disparity (``[tracklets] likelihood_cap_disparity_px``) on a
whole RobotCar drive: its far objects are followed where the cap of 8 m^4 cut them up."""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_the_cap_at_a_disparity_tracks_far_robotcar_objects(tmp_path) -> None:
    """RobotCar tuning seed 10 (12 full-size frames, f b = 236 px m): capped at 10.5 px (22.5 m)
    instead of at 8 m^4 (28 m), more known objects at >= 30 m are tracked (measured 2 -> 4 of 17; the
    test allows one less), and none < 30 m is lost (5 / 7 known, 4 / 4 unknown both ways)."""
    from tests.mining.drives import recall_on_and_off

    recall = recall_on_and_off(tmp_path, kind="robotcar", seed=10, frames=12,
                               off_toml="[tracklets]\nlikelihood_cap_disparity_px = 0.0\n", distance_split=30.0)
    on, off = recall["on"], recall["off"]
    assert on["known_far"][0] >= off["known_far"][0] + 1, (off, on)
    assert on["known_near"][0] >= off["known_near"][0] and on["unknown_near"][0] >= off["unknown_near"][0], (off, on)
