"""Thin upright proposals narrowed to their columns (``frontend/thin.py``): a pole in front of a
facade at nearly its own depth, whose stereo proposal took facade columns on both sides."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import box_iou_matrix
from fleetmine.mining.frontend.depth import point_cloud
from fleetmine.mining.frontend.frame import FrontEndConfig
from fleetmine.mining.frontend.observations import ObservationBuilder
from fleetmine.mining.frontend.thin import ThinConfig, best_band, narrow_thin
from fleetmine.mining.types import FrameData, GroundPlane, Mask

THIN = ThinConfig(enabled=True)


def _scene(pole_grey: float = 60.0):
    """A 0.15 m pole 3 m tall at 40 m in front of a facade at 40.5 m, KITTI's focal length; the
    facade textured in light greys, the pole painted ``pole_grey``. (frame, the pole's box, the
    pixels of a proposal fattened by 5 columns on each side: pole and facade at one depth)."""
    import front_scene as fs  # registered by tests/conftest.py

    rig = fs.rig(width=1242, height=375, f=721.5377)
    _, _, depth, ids = fs.render(rig, [fs.Box(x=1.0, z=40.7, w=6.0, h=6.0, l=0.4),
                                       fs.Box(x=0.6, z=40.0, w=0.15, h=3.0, l=0.15)])
    rng = np.random.default_rng(3)
    grey = rng.integers(140, 200, size=depth.shape).astype(np.float32)
    grey = np.where(ids == 2, pole_grey, grey)
    image = np.stack([grey, grey, grey], axis=-1).astype(np.uint8)
    depth = np.where(depth < 80, depth, np.nan).astype(np.float32)
    frame = FrameData(index=0, timestamp_ns=0, camera="cam_left", calibration=rig.left, image=image, depth=depth,
                      points=point_cloud(depth, rig.left), ground=GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=1.65),
                      baseline=0.54)
    pole = ids == 2
    fat = np.zeros_like(pole)
    ys, xs = np.nonzero(pole)
    for dx in range(-5, 6):
        fat[ys, np.clip(xs + dx, 0, pole.shape[1] - 1)] = True
    return frame, np.array(Mask.from_full(pole).box, float), np.flatnonzero(fat & (ids > 0))


def _build(frame, pixels):
    return ObservationBuilder(None).build_many(frame, [pixels], [0.8])


def _iou(obs, box) -> float:
    return float(box_iou_matrix(box[None], np.asarray([obs.box], float))[0, 0])


def test_a_fattened_pole_is_narrowed_to_its_columns():
    frame, pole, pixels = _scene()
    (obs,) = _build(frame, pixels)
    assert _iou(obs, pole) < 0.4  # the stereo proposal: pole and facade
    (out,) = narrow_thin([obs], frame, THIN)
    assert _iou(out, pole) >= 0.6  # 3 columns padded by one on each side
    assert out.box[0] >= obs.box[0] and out.box[2] <= obs.box[2] and out.box[2] - out.box[0] <= pole[2] - pole[0] + 2
    assert out.box[1] == obs.box[1] and out.box[3] == obs.box[3]  # its rows stay
    np.testing.assert_allclose(out.position, np.median(out.points, axis=0), atol=1e-6)  # the pole's own points
    assert abs(out.position[2] - 40.0) < 0.2 and abs(out.position[2] - 40.0) <= abs(obs.position[2] - 40.0)
    assert abs(float(frame.ground.distance(out.footpoint))) < 1e-9
    u = frame.calibration.fx * out.points[:, 0] / out.points[:, 2] + frame.calibration.cx
    assert len(out.points) < len(obs.points) and (u >= out.box[0] - 0.5).all() and (u < out.box[2] - 0.5).all()


def test_the_band_is_the_pole_and_the_padding_widens_it():
    frame, pole, pixels = _scene()
    (obs,) = _build(frame, pixels)
    a, b, contrast, whole, texture = best_band(frame.image, tuple(int(v) for v in obs.box), 2)
    assert (a, b) == (int(pole[0]), int(pole[2]))  # the painted columns exactly
    assert contrast > 80 and contrast > 2 * whole and contrast > 2 * texture
    (padded,) = narrow_thin([obs], frame, THIN)
    (tight,) = narrow_thin([obs], frame, replace(THIN, pad_px=0))
    assert (tight.box[0], tight.box[2]) == (pole[0], pole[2])
    assert (padded.box[0], padded.box[2]) == (pole[0] - 1, pole[2] + 1)


def test_no_contrast_no_narrowing():
    frame, _, pixels = _scene(pole_grey=170.0)  # painted like the facade: nothing in the image marks it
    (obs,) = _build(frame, pixels)
    (out,) = narrow_thin([obs], frame, THIN)
    assert out is obs


def test_a_box_that_fits_its_object_is_kept():
    frame, pole, _ = _scene()
    h, w = frame.depth.shape
    x0, y0, x1, y1 = (int(v) for v in pole)
    fitted = np.flatnonzero(np.isfinite(frame.depth).reshape(-1)
                            & np.isin(np.arange(h * w) % w, np.arange(x0, x1))
                            & np.isin(np.arange(h * w) // w, np.arange(y0, y1)))
    (obs,) = _build(frame, fitted)
    assert _iou(obs, pole) > 0.9
    (out,) = narrow_thin([obs], frame, THIN)
    assert out is obs  # its whole box is the band: no gain


@pytest.mark.parametrize("change", [{"max_width_m": 0.3}, {"min_aspect": 20.0}, {"min_gain": 50.0}, {"min_depth_m": 45.0},
                                    {"min_band_aspect": 30.0},
                                    {"min_contrast": 300.0}, {"min_texture_ratio": 10.0},
                                    {"enabled": False}])
def test_each_limit_keeps_the_proposal(change):
    frame, _, pixels = _scene()
    (obs,) = _build(frame, pixels)
    (out,) = narrow_thin([obs], frame, replace(THIN, **change))
    assert out is obs


def test_sensor_depth_is_not_narrowed():
    frame, _, pixels = _scene()
    (obs,) = _build(frame, pixels)
    (out,) = narrow_thin([obs], replace(frame, baseline=0.0), THIN)
    assert out is obs


def test_off_by_default_and_read_from_the_frontend_section():
    assert not ThinConfig().enabled and not FrontEndConfig().thin.enabled
    c = ThinConfig()  # the tuned settings (default.toml, [frontend.thin]) are the defaults but for enabled
    assert (c.min_depth_m, c.max_width_m, c.min_aspect, c.min_band_aspect, c.halves) == (30.0, 1.2, 4.0, 5.0, True)
    assert (c.flank_px, c.min_contrast, c.min_texture_ratio, c.min_gain, c.pad_px) == (2, 15.0, 2.0, 1.5, 1)
    cfg = FrontEndConfig.from_mapping({"thin": {"enabled": True, "max_width_m": 0.9}})
    assert cfg.thin.enabled and cfg.thin.max_width_m == 0.9


@pytest.mark.parametrize("bad", [{"max_width_m": 0.0}, {"flank_px": 0}, {"min_cut_px": 0.5}, {"min_gain": 0.9},
                                 {"pad_px": -1}, {"max_width_px": 2},
                                 {"min_texture_ratio": -1.0}])
def test_invalid_settings_are_refused(bad):
    with pytest.raises(MiningError, match=r"\[frontend.thin\]"):
        ThinConfig(**bad)


def test_a_leg_band_is_not_a_pole_when_both_halves_must_stand_out():
    """A walker at 35 m: a dark body 9 px wide over the upper 40 % of its box, two dark legs with the
    facade between them below. Searched over all rows, a leg stands out as a thin band;
    with ``halves`` the band must stand out in the upper half too, and the walker keeps its box."""
    frame, _, _ = _scene()
    image = frame.image.copy()
    x0, x1, y0, y1 = 600, 609, 160, 200
    image[y0:y1, x0:x1] = 50
    image[176:y1, x0 + 3:x1 - 3] = frame.image[176:y1, x0 + 3:x1 - 3]  # the gap between the legs (60 % of the rows)
    frame = replace(frame, image=image)
    a, b, *_ = best_band(image, (x0 - 3, y0, x1 + 3, y1), 2)
    assert b - a <= 3  # a leg
    a, b, contrast, whole, _ = best_band(image, (x0 - 3, y0, x1 + 3, y1), 2, halves=True)
    assert (a, b) == (x0, x1)  # the body: it stands out in both halves


def test_the_front_end_narrows_stereo_proposals_when_configured():
    import front_scene as fs  # registered by tests/conftest.py

    from fleetmine.mining.frontend.frame import FrontEnd

    frame, pole, pixels = _scene()
    (obs,) = _build(frame, pixels)
    fronts = {}
    for enabled in (True, False):
        fronts[enabled] = FrontEnd(FrontEndConfig(thin=ThinConfig(enabled=enabled), classifier="uniform"),
                                   calibration=frame.calibration)
        fronts[enabled].generator = fs.FixedProposals([obs])
    (on,) = fronts[True].observe(frame)
    (off,) = fronts[False].observe(frame)
    assert _iou(on, pole) >= 0.6 and off.mask is obs.mask
    (rgbd,) = fronts[True].observe(replace(frame, baseline=0.0))  # sensor depth: the front end leaves it
    assert rgbd.mask is obs.mask
