"""Mining config: CAMOT defaults, overlays, refusal of unknown keys."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleetmine.core.errors import MiningError
from fleetmine.mining import MiningConfig, load_config

PROPOSALS = {"max_proposals": 100, "quickshift": False, "scales": [0.25, 1.0], "structure_height_m": 2.0,
             "structure_fraction": 0.05, "structure_scales": [0.25], "edge_trim_px": 1, "stray_row_radius": 3,
             "stray_max_px": 5, "detached_gap_px": 8, "detached_sides": True, "split_step": 0.3, "split_max_focal_baseline": 300.0}


NEAR_BOXES = {"near_min_depth_m": 8.0, "near_min_score": 0.4, "near_max_width_m": 1.2, "near_confirm_iou": 0.5,
              "near_dedupe_iou": 0.4}  # the far head's near boxes (session 23)


def test_defaults_are_camot() -> None:
    config = load_config()
    assert config == MiningConfig()  # default.toml and the dataclass defaults agree
    s, t = config.selection, config.tracklets
    assert (s.window, s.tau, s.e1, s.e2, s.w1, s.w2) == (10, 30.0, 2.0, 0.5, 0.8, 0.2)
    assert (t.gate_mahalanobis, t.gate_box_iou, t.gate_size_similarity) == (5.0, 0.3, 0.6)
    # documented deviations from CAMOT (default.toml says why and what they measured)
    assert t.likelihood_max_det == 8.0  # range-aware motion likelihood
    assert (t.likelihood_cap_disparity_px, t.likelihood_cap_min_det) == (10.5, 3.4)  # ... at one disparity on stereo rigs
    assert t.gate_mask_iou == 0.25 and config.merging.overlap == "tracklet" and config.merging.link_gap == 12 and config.merging.link_static
    assert config.frontend == {"depth": {"block_size": 3, "sensor_fill_px": 40, "sensor_fill_colour": 30.0,
                                         "sensor_border_px": 40, "sensor_min_width_px": 10,
                                         "sensor_limit_width_px": 16, "sensor_limit_margin_m": 3.0},
                               "far_proposals": {"enabled": True, "min_depth_m": 20.0, "colour_tol": 45.0, "ground_gap_m": 0.3,
                                                 "refine_min_depth_m": 0.0},
                               "far_split": {"enabled": False, "min_depth_m": 30.0},
                               "far_head": {"enabled": True, "mask": "box-depth", "min_depth_m": 30.0, "dedupe_iou": 0.7,
                                            "max_per_frame": 48, **NEAR_BOXES},
                               "thin": {"enabled": True},  # thin upright proposals narrowed (session 24)
                               "proposals": PROPOSALS}  # the RGB-D hole fill: default.toml says what it measured
    assert (config.merging.gamma, config.merging.lambda_min) == (0.5, 0.5)
    assert s.branching == (10, 5, 2)


def test_overlay_and_digest(tmp_path: Path) -> None:
    path = tmp_path / "my.toml"
    path.write_text("[selection]\ne1 = 3\nbranching = [4, 2]\n[frontend.depth]\nhalf_resolution = true\n")
    config = load_config(path)
    assert config.selection.e1 == 3.0 and config.selection.branching == (4, 2)
    assert config.selection.tau == 30.0
    assert config.frontend == {"proposals": PROPOSALS, "far_proposals": {"enabled": True, "min_depth_m": 20.0, "colour_tol": 45.0,
                                                                          "ground_gap_m": 0.3, "refine_min_depth_m": 0.0},
                               "far_split": {"enabled": False, "min_depth_m": 30.0},
                               "far_head": {"enabled": True, "mask": "box-depth", "min_depth_m": 30.0, "dedupe_iou": 0.7,
                                            "max_per_frame": 48, **NEAR_BOXES},
                               "thin": {"enabled": True},
                               "depth": {"block_size": 3, "sensor_fill_px": 40, "sensor_fill_colour": 30.0,
                                         "sensor_border_px": 40, "sensor_min_width_px": 10,
                                         "sensor_limit_width_px": 16, "sensor_limit_margin_m": 3.0, "half_resolution": True}}
    assert config.digest() != load_config().digest()
    assert config.digest() == load_config(path).digest()



def test_digest_covers_weights_files(tmp_path: Path) -> None:
    """A retrained weights file under the same name changes the digest as a changed setting does;
    the same bytes give the same digest again, and a file the front end does not load does not count."""
    from fleetmine.mining.frontend.far_head import DEFAULT_FAR_HEAD

    packaged = DEFAULT_FAR_HEAD.read_bytes()
    head, overlay = tmp_path / "head.pt", tmp_path / "head.toml"
    head.write_bytes(packaged)
    overlay.write_text(f"[frontend.far_head]\nweights = {str(head)!r}\n")
    first = load_config(overlay).digest()
    head.write_bytes(packaged + b"\0")  # retrained: other bytes, same name
    retrained = load_config(overlay).digest()
    head.write_bytes(packaged)
    assert retrained != first and load_config(overlay).digest() == first
    head.unlink()
    assert load_config(overlay).digest() not in (first, retrained)

    overlay.write_text(f"[frontend.classifier]\nweights = {str(head)!r}\n")
    head.write_bytes(b"one")
    one = load_config(overlay).digest()
    head.write_bytes(b"second")
    assert load_config(overlay).digest() != one

    overlay.write_text(f"[frontend.far_head]\nenabled = false\nweights = {str(head)!r}\n")
    off = load_config(overlay).digest()
    head.write_bytes(b"three")
    assert load_config(overlay).digest() == off  # a head that does not run: its file does not count


@pytest.mark.parametrize("text, match", [
    ("[selection]\nee1 = 3\n", "unknown key 'ee1'"),
    ("[selektion]\ne1 = 3\n", "unknown config section"),
    ("[selection]\ne1 = 'high'\n", "must be a float"),
    ("[selection]\nwindow = 9\n", "must be even"),
    ("[output]\nannotation = 'circle'\n", "annotation"),
    ("[selection\n", "not valid TOML"),
])
def test_bad_configs_are_refused(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(MiningError, match=match):
        load_config(path)
