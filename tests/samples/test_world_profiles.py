"""The ``real-calibrated`` street profile: the default world unchanged, scenery that is background,
and object statistics closer to KITTI's real labels than the default's (held-out seeds)."""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fleetmine.core.errors import SamplesError
from fleetmine.samples import generate
from fleetmine.samples.render import render
from fleetmine.samples.statistics import (
    distance_gap,
    drive_object_frames,
    kitti_object_frames,
    statistics,
)
from fleetmine.samples.street_real import KITTI_DIMENSIONS

# Computed with main's code before the profile existed (8aceea5): the default world's layout.
DEFAULT_LAYOUTS = {
    ("kitti", 3): "e3377f879f543ed0236fb0740ba8df762b06f9ebafd3f204e46ffb039e383912",
    ("robotcar", 1): "6be7a7e1a4e7e5307113a736bb31dc550bb7236bc9acdbd5a1e6e3e5d263d74f",
    ("rgbd", 2): "22c5dba90b183fb44566209106ebc25eab549c4a3b9d217265f24a367b16ece1",
}
SCENERY = {"tree", "hedge", "bush", "mound"}


def _layout_digest(kind: str, seed: int, **kw: str) -> str:
    d = generate(kind=kind, frames=30, seed=seed, size="small", **kw)
    rows: list[object] = [(o.track_id, o.model.cls, tuple(round(v, 9) for v in o.model.dimensions),
                           round(o.mover.x, 9), round(o.mover.z, 9), round(o.mover.vz, 9), round(o.mover.yaw, 9))
                          for o in d.world.objects]
    rows.append(tuple((round(w.at, 9), round(w.lo, 9), round(w.hi, 9)) for w in d.world.walls))
    rows.append(round(d.ego.speed, 9))
    return hashlib.sha256(repr(rows).encode()).hexdigest()


@pytest.mark.parametrize(("kind", "seed"), list(DEFAULT_LAYOUTS))
def test_default_world_is_unchanged(kind: str, seed: int) -> None:
    assert _layout_digest(kind, seed) == DEFAULT_LAYOUTS[(kind, seed)]
    assert _layout_digest(kind, seed, world="default") == DEFAULT_LAYOUTS[(kind, seed)]
    assert generate(kind=kind, frames=2, seed=seed).world.scenery == ()


def test_profile_names_are_checked() -> None:
    with pytest.raises(SamplesError, match="unknown world profile 'city'"):
        generate(kind="kitti", frames=2, world="city")
    with pytest.raises(SamplesError, match="airport scene has only the default"):
        generate(kind="rgbd", frames=2, world="real-calibrated")


def test_calibrated_street_scenery_is_background() -> None:
    drive = generate(kind="kitti", frames=30, seed=11, size="small", world="real-calibrated")
    kinds = {o.model.cls for o in drive.world.scenery}
    assert SCENERY <= kinds and all(o.track_id == 0 for o in drive.world.scenery)
    assert drive.world.ground.verge is not None and drive.profile == "real-calibrated"
    t, pose = drive.time_s(10), drive.pose(10)
    with_scenery = render(drive.world, drive.setup.view, pose, t, drive.domain, None)
    bare = render(replace(drive.world, scenery=()), drive.setup.view, pose, t, drive.domain, None)
    changed = np.any(with_scenery.colour != bare.colour, axis=-1)
    assert changed.mean() > 0.05  # vegetation and mounds fill image regions
    # scenery pixels are background; where an object still shows, it is the same object
    shown = with_scenery.ids > 0
    assert np.array_equal(with_scenery.ids[shown], bare.ids[shown])
    assert (with_scenery.ids[changed] == 0).mean() > 0.9
    frame = drive.frame(10)
    assert not {o.cls for o in frame.objects} & SCENERY


def test_calibrated_vehicles_have_kitti_sizes() -> None:
    drive = generate(kind="kitti", frames=40, seed=12, size="small", world="real-calibrated")
    cars = np.array([o.model.dimensions for o in drive.world.objects if o.model.cls == "car"])
    mean, std = KITTI_DIMENSIONS["car"]
    assert len(cars) >= 10
    assert np.all(np.abs(cars.mean(axis=0) - mean) < [0.08, 0.08, 0.3])
    assert np.all(cars.std(axis=0) < 2.5 * np.asarray(std))


@pytest.mark.slow  # ~40 s: renders 20 frames of four drives
def test_calibrated_street_is_closer_to_kitti_on_held_out_seeds(real_data: Path) -> None:
    """Seeds 0-2 were used to choose the profile's parameters; 20, 21 were not."""
    rows, frames = kitti_object_frames(real_data / "kitti_tracking_labels")
    kitti = statistics("kitti", rows, frames)
    sides = {}
    for profile in ("default", "real-calibrated"):
        objs, n = [], 0
        for seed in (20, 21):
            r, k = drive_object_frames(generate(kind="kitti", frames=30, seed=seed, size="small", world=profile),
                                       stride=3)
            objs += r
            n += k
        sides[profile] = statistics(profile, objs, n)
    default, calibrated = sides["default"], sides["real-calibrated"]
    assert kitti.tracks > 700 and abs(kitti.classes["car"] - 0.66) < 0.02  # the real labels as described
    assert abs(calibrated.classes["car"] - kitti.classes["car"]) < abs(default.classes["car"] - kitti.classes["car"])
    assert abs(calibrated.classes["person"] - kitti.classes["person"]) < abs(
        default.classes["person"] - kitti.classes["person"])
    assert distance_gap(kitti, calibrated) < distance_gap(kitti, default)
    assert abs(calibrated.sizes["car"][2] - kitti.sizes["car"][2]) < abs(default.sizes["car"][2] - kitti.sizes["car"][2])


def test_samples_make_with_the_calibrated_world(tmp_path: Path) -> None:
    from fleetmine.cli import app

    result = CliRunner().invoke(app, ["samples", "make", "kitti", "-o", str(tmp_path / "d"), "--frames", "2",
                                      "--seed", "4", "--size", "small", "--world", "real-calibrated", "--no-mcap"])
    assert result.exit_code == 0, result.output
    meta = (tmp_path / "d" / "ground_truth" / "drive.json").read_text()
    assert '"world": "real-calibrated"' in meta
    assert (tmp_path / "d" / "kitti_raw").is_dir()
