"""RGB-D proposals at the registered depth's border band (``fleetmine.mining.frontend.border``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.mining.frontend.border import (
    drop_slivers,
    extend_into_border,
    extend_mask,
    sensor_border,
)
from fleetmine.mining.frontend.depth import DepthConfig
from tests.mining.drives import recall_on_and_off
from tests.mining.front_scene import FixedProposals
from tests.mining.synth import (
    CALIB,
    GROUND,
    HEIGHT,
    WIDTH,
    empty_frame,
    rect_observation,
)

NAN = np.float32(np.nan)
BORDER = (8, 2, 10, 6)  # top, bottom, left, right
GROUND_ROW_10M = 87  # the synthetic camera (f 160 px, cy 60, 1.65 m high) sees the floor 10 m away at row 86.4


def _sensor_depth() -> np.ndarray:
    depth = np.full((HEIGHT, WIDTH), 7.0, np.float32)
    depth[:BORDER[0]], depth[HEIGHT - BORDER[1]:] = NAN, NAN
    depth[:, :BORDER[2]], depth[:, WIDTH - BORDER[3]:] = NAN, NAN
    return depth


def test_sensor_border_measures_the_band_without_depth() -> None:
    depth = _sensor_depth()
    depth[40:50, 10:30] = NAN  # a hole inside the view is no band
    assert sensor_border(depth, 40) == BORDER
    assert sensor_border(depth, 5) == (5, 2, 5, 5)  # at most max_px
    assert sensor_border(depth, 0) == (0, 0, 0, 0)  # off
    assert sensor_border(np.full((HEIGHT, WIDTH), NAN, np.float32), 40) == (40, 40, 40, 40)


def _torso(full_rows: slice = slice(40, 60), cols: slice = slice(0, 20)) -> np.ndarray:
    mask = np.zeros((HEIGHT, WIDTH), bool)
    mask[full_rows, cols] = True
    return mask


def test_band_columns_run_down_to_the_ground_row() -> None:
    mask = _torso()  # a torso whose depth the row fill carried into the left band; its legs are in the band
    depth = _sensor_depth()
    depth[:, 10:13] = NAN  # beside the band: a projector shadow (no reading)
    before = mask.copy()
    assert extend_mask(mask, BORDER, GROUND_ROW_10M, depth=depth, object_depth=10.0)
    assert mask[60:GROUND_ROW_10M, :10].all()  # the band's columns reach the floor at the footpoint
    assert not mask[GROUND_ROW_10M:].any()
    np.testing.assert_array_equal(mask[:, 10:], before[:, 10:])  # columns with depth are not touched
    unchanged = _torso()
    assert not extend_mask(unchanged, BORDER, None, depth=depth, object_depth=10.0)  # no footpoint row: as it was
    assert not extend_mask(_torso(cols=slice(30, 50)), BORDER, GROUND_ROW_10M, depth=depth, object_depth=10.0)


def test_extension_stops_at_depth_in_the_band_and_at_a_nearer_occluder() -> None:
    depth = _sensor_depth()
    depth[:, 10:13] = NAN
    depth[70:, :10] = 9.0  # the fill gave the band the floor's depth from row 70 on
    mask = _torso()
    extend_mask(mask, BORDER, GROUND_ROW_10M, depth=depth, object_depth=10.0)
    assert mask[60:70, :10].all() and not mask[70:, :10].any()
    depth = _sensor_depth()
    depth[:, 10:13] = NAN
    depth[65:, 10:13] = 8.0  # a crate 2 m in front of the object beside the band, from row 65
    mask = _torso()
    extend_mask(mask, BORDER, GROUND_ROW_10M, depth=depth, object_depth=10.0)
    assert mask[60:65, :10].all() and not mask[65:, :10].any()
    depth[65:, 10:13] = 30.0  # the far background there instead: no occluder
    mask = _torso()
    extend_mask(mask, BORDER, GROUND_ROW_10M, depth=depth, object_depth=10.0)
    assert mask[60:GROUND_ROW_10M, :10].all()


def test_the_objects_own_pixels_beside_the_band_do_not_stop_it() -> None:
    # legs just outside the band (the object's own depth, +-0.3 m) below the torso: not an occluder
    for own in (10.0, 9.7, 10.3):
        depth = _sensor_depth()
        depth[:, 10:13] = NAN
        depth[60:75, 10:13] = own
        mask = _torso()
        assert extend_mask(mask, BORDER, GROUND_ROW_10M, depth=depth, object_depth=10.0)
        assert mask[60:GROUND_ROW_10M, :10].all(), own
    depth[60:75, 10:13] = 9.4  # 0.6 m in front of it: an occluder (margin 0.5 m)
    mask = _torso()
    extend_mask(mask, BORDER, GROUND_ROW_10M, depth=depth, object_depth=10.0)
    assert not mask[60:, :10].any()


def test_right_band_too() -> None:
    depth = _sensor_depth()
    depth[:, WIDTH - 9:WIDTH - 6] = NAN
    mask = _torso(cols=slice(WIDTH - 20, WIDTH))
    assert extend_mask(mask, BORDER, GROUND_ROW_10M, depth=depth, object_depth=10.0)
    assert mask[60:GROUND_ROW_10M, WIDTH - 6:].all() and not mask[60:, :WIDTH - 6].any()


def _frame(border: tuple[int, int, int, int]):
    depth = _sensor_depth()
    depth[:, 10:13] = NAN
    return dataclasses.replace(empty_frame(), depth=depth, depth_border=border)


def test_observations_at_the_band_get_their_box_to_the_floor() -> None:
    at_band = rect_observation((0.0, 40.0, 20.0, 60.0), foot_xz=(-5.0, 10.0))
    inside = rect_observation((100.0, 40.0, 140.0, 60.0), foot_xz=(0.0, 10.0))
    out = extend_into_border([at_band, inside], _frame(BORDER), BORDER)
    assert out[0].mask.box == (0.0, 40.0, 20.0, float(GROUND_ROW_10M))
    np.testing.assert_array_equal(out[0].position, at_band.position)  # the measured 3D stays
    assert out[1] is inside
    stereo = extend_into_border([at_band, inside], _frame((0, 0, 0, 0)), (0, 0, 0, 0))
    assert stereo[0] is at_band and stereo[1] is inside  # no band (stereo frames): nothing changes


def test_footpoint_row_follows_the_ground_plane() -> None:
    assert GROUND.offset == pytest.approx(1.65) and CALIB.fy == pytest.approx(160.0)
    near = rect_observation((0.0, 40.0, 20.0, 60.0), foot_xz=(-2.0, 5.0))  # the floor 5 m away: row 112.8
    out = extend_into_border([near], _frame(BORDER), BORDER)
    assert out[0].mask.box[3] == 113.0


def test_slivers_are_dropped_by_their_width_at_640_px() -> None:
    thin = rect_observation((100.0, 40.0, 104.0, 80.0))  # 4 px wide
    wide = rect_observation((120.0, 40.0, 130.0, 80.0))  # 10 px wide
    assert drop_slivers([thin, wide], 8, 640) == [wide]
    assert drop_slivers([thin, wide], 8, 320) == [thin, wide]  # 4 px at half the resolution
    assert drop_slivers([thin, wide], 0, 640) == [thin, wide]


def test_slivers_near_the_range_limit_need_the_wider_width() -> None:
    at_limit = rect_observation((100.0, 40.0, 112.0, 80.0), foot_xz=(0.0, 9.5))  # 12 px, 9.5 m: a slice at 10 m
    inside = rect_observation((100.0, 40.0, 112.0, 80.0), foot_xz=(0.0, 6.0))  # 12 px, 6 m
    assert drop_slivers([at_limit, inside], 10, 640, limit_width_px=16, limit_depth_m=9.99) == [inside]
    assert drop_slivers([at_limit, inside], 10, 640, limit_width_px=16, limit_depth_m=9.99,
                        limit_margin_m=4.0) == []  # 6 m is within 4 m of the limit
    # exact depth out to 60 m: 9.5 m is far from the frame's farthest depth, narrow objects stay
    assert drop_slivers([at_limit, inside], 10, 640, limit_width_px=16, limit_depth_m=60.0) == [at_limit, inside]
    assert drop_slivers([at_limit, inside], 10, 640) == [at_limit, inside]  # no limit width
    assert drop_slivers([at_limit], 0, 640, limit_width_px=16, limit_depth_m=9.99) == []


def test_config_and_packaged_default() -> None:
    for field in ("sensor_border_px", "sensor_min_width_px", "sensor_limit_width_px", "sensor_limit_margin_m"):
        with pytest.raises(MiningError, match=field):
            DepthConfig(**{field: -1})
    assert DepthConfig().sensor_border_px == 0 and DepthConfig().sensor_min_width_px == 0  # off unless configured
    from fleetmine.mining import load_config
    from fleetmine.mining.frontend.frame import FrontEndConfig

    depth = FrontEndConfig.from_mapping(load_config(None).frontend).depth
    assert depth.sensor_border_px == 40 and depth.sensor_min_width_px == 10
    assert (depth.sensor_limit_width_px, depth.sensor_limit_margin_m) == (16, 3.0)


def test_stereo_frames_keep_their_proposals() -> None:
    """The front end applies the band and the sliver filter to sensor depth only: a stereo frame's
    thin proposals at the image edge pass untouched."""
    from fleetmine.mining.frontend.frame import FrontEnd, FrontEndConfig

    thin = rect_observation((0.0, 40.0, 4.0, 60.0), foot_xz=(-5.0, 10.0))
    config = FrontEndConfig(depth=DepthConfig(sensor_border_px=40, sensor_min_width_px=10), classifier="uniform")
    front = FrontEnd(config, calibration=CALIB)
    front.generator = FixedProposals([thin])
    stereo = dataclasses.replace(_frame(BORDER), baseline=0.54, depth_border=(0, 0, 0, 0))
    assert front.observe(stereo)[0].mask.box == thin.mask.box
    assert front.observe(_frame(BORDER)) == []  # sensor depth: the 4 px sliver goes


def test_the_front_end_takes_the_range_limit_from_the_frames_farthest_depth() -> None:
    from fleetmine.mining.frontend.frame import FrontEnd, FrontEndConfig

    # 6 px at 320 px width = 12 px at 640: under 16 (the limit width), over 10; the frame's depth ends at 7 m
    near_limit = rect_observation((100.0, 40.0, 106.0, 60.0), foot_xz=(0.0, 6.0))
    nearer = rect_observation((150.0, 40.0, 156.0, 60.0), foot_xz=(0.0, 3.0))
    config = FrontEndConfig(depth=DepthConfig(sensor_min_width_px=10, sensor_limit_width_px=16), classifier="uniform")
    front = FrontEnd(config, calibration=CALIB)
    front.generator = FixedProposals([near_limit, nearer])
    kept = front.observe(_frame(BORDER))  # sensor depth 7 m everywhere: 6 m is within 3 m of its limit
    assert [o.mask.box for o in kept] == [nearer.mask.box]


@pytest.mark.slow
def test_border_recovers_a_pedestrian_leaving_the_image_on_the_rgbd_tuning_drive(tmp_path) -> None:
    """RGB-D tuning seed 9 (30 full-size frames, the Xtion model): a pedestrian 3 m away leaves the
    image on the left, its legs inside the 23 px border band; within 10 m the extension raises the
    known objects recalled from 0 to 1 of 1 (benchmarks/mining_rgbd_diagnose.py)."""
    recall = recall_on_and_off(tmp_path, kind="rgbd", seed=9, frames=30,
                               off_toml="[frontend.depth]\nsensor_border_px = 0\n", distance_split=10.0)
    assert recall["off"]["known_near"] == (0, 1) and recall["on"]["known_near"] == (1, 1)
