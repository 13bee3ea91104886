"""Stereo realism floor (SGBM on the rendered pair) and the ``fleetmine samples`` CLI."""

from __future__ import annotations

import cv2
import numpy as np
from typer.testing import CliRunner

from fleetmine.samples import generate, load_ground_truth


def _d1(domain: str) -> tuple[float, float]:
    bs = 5
    matcher = cv2.StereoSGBM_create(minDisparity=0, numDisparities=64, blockSize=bs, P1=8 * bs * bs,
                                    P2=32 * bs * bs, disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100,
                                    speckleRange=2, preFilterCap=63, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    bad = both = valid = 0
    for f in generate(kind="kitti", frames=3, seed=0, size="small", domain=domain).frames():
        disp = matcher.compute(cv2.cvtColor(f.left, cv2.COLOR_RGB2GRAY),
                               cv2.cvtColor(f.right, cv2.COLOR_RGB2GRAY)).astype(np.float32) / 16
        gt = f.disparity
        ok = (gt > 0) & (disp > 0)
        err = np.abs(disp - gt)
        bad += int((ok & (err > 3) & (err > 0.05 * gt)).sum())
        both += int(ok.sum())
        valid += int((gt > 0).sum())
    return bad / both, both / valid


def test_sgbm_matches_the_rendered_pairs():
    d1, density = _d1("default")
    assert 0.0 < d1 < 0.08  # textured surfaces: SGBM works, but noise and blur keep it from being perfect
    assert density > 0.6


def test_cli_make_and_domains(tmp_path):
    from fleetmine.cli import app

    runner = CliRunner()
    result = runner.invoke(app, ["samples", "make", "kitti", "-o", str(tmp_path), "--frames", "2", "--seed", "3",
                                  "--size", "small"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "kitti_street_seed3.mcap").is_file()
    drive_dir = tmp_path / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0001_sync"
    assert len(list((drive_dir / "image_02" / "data").glob("*.png"))) == 2
    assert len(load_ground_truth(tmp_path / "ground_truth")) == 2
    again = runner.invoke(app, ["samples", "make", "kitti", "-o", str(tmp_path), "--frames", "2", "--size", "small"])
    assert again.exit_code == 1 and "exists" in again.output
    assert not [p for p in tmp_path.rglob(".*partial*")]  # nothing half-written left behind
    result = runner.invoke(app, ["samples", "make", "rgbd", "-o", str(tmp_path / "bag"), "--frames", "1", "--no-mcap",
                                  "--size", "small"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "bag" / "rgbd_airport_seed0.bag").is_file() and not list((tmp_path / "bag").glob("*.mcap"))
    listing = runner.invoke(app, ["samples", "domains"])
    assert listing.exit_code == 0 and "dusk" in listing.output and "overcast_blue" in listing.output
