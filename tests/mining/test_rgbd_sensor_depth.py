"""Mining's RGB-D depth path on structured-light sensor depth: hole filling and the median."""

from __future__ import annotations

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.mining.frontend.depth import DepthConfig, fill_holes, median_depth
from tests.mining.drives import recall_on_and_off

NAN = np.float32(np.nan)


def _row(values: list[float]) -> np.ndarray:
    return np.array([values], np.float32)


def test_border_band_is_filled_from_the_object_when_the_colour_continues() -> None:
    depth = _row([5.0, 5.0, 3.0, 3.0, NAN, NAN, NAN])  # right border band of 3 px
    colour = np.zeros((1, 7, 3), np.uint8)
    colour[0, 2:] = 200  # the object (200) runs on to the image edge
    out = fill_holes(depth, colour, max_px=4, colour_tol=10.0)
    np.testing.assert_array_equal(out, _row([5.0, 5.0, 3.0, 3.0, 3.0, 3.0, 3.0]))


def test_fill_stops_where_the_colour_changes() -> None:
    depth = _row([3.0, 3.0, 3.0, NAN, NAN, NAN, NAN, NAN, NAN, NAN])
    colour = np.zeros((1, 10, 3), np.uint8)
    colour[0, :5] = 200  # the object ends two pixels into the band; then the background colour
    out = fill_holes(depth, colour, max_px=8, colour_tol=10.0)
    # 3x3 smoothing mixes the pixels next to the change (a blur of 1 px each side)
    assert np.isfinite(out[0, :4]).all() and np.isnan(out[0, 6:]).all()


def test_long_runs_stay_empty_and_the_nearer_colour_wins() -> None:
    long = _row([4.0] + [NAN] * 6 + [4.0])
    colour = np.full((1, 8, 3), 100, np.uint8)
    assert np.isnan(fill_holes(long, colour, max_px=5, colour_tol=10.0)[0, 1:7]).all()  # 6 > 5: beyond range
    shadow = _row([6.0, 6.0, NAN, NAN, NAN, 2.0, 2.0])  # a projector shadow left of a near object
    colour = np.zeros((1, 7, 3), np.uint8)
    colour[0, :5] = 50  # the shadow shows the background
    colour[0, 5:] = 220
    out = fill_holes(shadow, colour, max_px=4, colour_tol=10.0)
    np.testing.assert_array_equal(out[0, 2:4], [6.0, 6.0])  # the background's depth, not the object's
    assert np.isnan(out[0, 4])  # its 3x3 colour mixes both: neither side within 10


def test_fill_off_and_valid_pixels_untouched() -> None:
    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 9, (20, 30)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = np.nan
    colour = rng.integers(0, 255, (20, 30, 3), dtype=np.uint8)
    assert fill_holes(depth, colour, max_px=0, colour_tol=30.0) is depth
    out = fill_holes(depth, colour, max_px=5, colour_tol=300.0)
    ok = np.isfinite(depth)
    np.testing.assert_array_equal(out[ok], depth[ok])
    assert np.isfinite(out).all()  # any colour passes at 300: every short hole takes a neighbour's depth
    assert set(np.unique(out[~ok])) <= set(np.unique(depth[ok]))


def test_median_removes_quantisation_noise_and_keeps_holes() -> None:
    rng = np.random.default_rng(1)
    truth = np.full((40, 40), 8.0, np.float32)
    noisy = truth + rng.choice([-0.22, 0.0, 0.22], truth.shape).astype(np.float32)  # 8 m steps are 22 cm
    noisy[10:12, 10:12] = np.nan
    out = median_depth(noisy, 5)
    assert np.isnan(out[10:12, 10:12]).all()
    assert np.nanstd(out[3:-3, 3:-3]) < 0.5 * np.nanstd(noisy[3:-3, 3:-3])
    assert median_depth(noisy, 0) is noisy


@pytest.mark.parametrize(("field", "value", "message"), [
    ("sensor_median", 4, "sensor_median must be 0"), ("sensor_fill_px", -1, "sensor_fill_px"),
])
def test_config_is_checked(field: str, value: int, message: str) -> None:
    with pytest.raises(MiningError, match=message):
        DepthConfig(**{field: value})


def test_packaged_config_fills_rgbd_holes() -> None:
    from fleetmine.mining import load_config
    from fleetmine.mining.frontend.frame import FrontEndConfig

    depth = FrontEndConfig.from_mapping(load_config(None).frontend).depth
    assert depth.sensor_fill_px == 40 and depth.sensor_fill_colour == 30.0 and depth.sensor_median == 0


@pytest.mark.slow
def test_fill_recovers_an_object_on_the_rgbd_tuning_drive(tmp_path) -> None:
    """RGB-D tuning seed 1 (30 full-size frames, the Xtion model): within 10 m the fill raises the
    unknown objects recalled from 1 to 2 of 3 (known 3 / 3 either way; benchmarks/mining.py --per-kind).
    Coasting through the border band is held off in both runs: with it the third unknown object is
    recalled and the fill-off run reaches 3 / 3 too, which would hide a broken fill."""
    recall = recall_on_and_off(tmp_path, kind="rgbd", seed=1, frames=30,
                               off_toml="[frontend.depth]\nsensor_fill_px = 0\n", distance_split=10.0,
                               base_toml="[merging]\nband_coast_frames = 0\n")
    assert recall["on"]["known_near"] == recall["off"]["known_near"] == (3, 3)
    assert recall["off"]["unknown_near"] == (1, 3) and recall["on"]["unknown_near"] == (2, 3)
