"""The whole mining pipeline on the real samples in ../shared/data/real (skipped when absent):
EuRoC MH_01 stereo is ingested and mined; the KITTI sample has the left colour camera only, which
mining refuses with a clear MiningError (CAMOT-style observations need metric depth)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from fleetmine.core.check import validate
from fleetmine.core.errors import MiningError
from fleetmine.mining import mine_recording

pytestmark = [pytest.mark.realdata, pytest.mark.slow]


def test_euroc_stereo_is_mined(real_data: Path, tmp_path: Path) -> None:
    from fleetmine.ingest import ingest_path

    mcap = tmp_path / "euroc.mcap"
    ingest_path(real_data / "euroc_mh01_stereo", mcap)
    result = mine_recording(mcap, tmp_path / "out")
    assert result.sensors is not None and result.sensors.kind == "stereo"
    assert result.statistics.frames == 40 and result.statistics.proposals > 0
    assert validate(result.sidecar) == []


def _kitti_left_drive(real: Path, base: Path) -> Path:
    """A KITTI Raw tree around the real left images, calibration and timestamps."""
    meta = real / "kitti_raw_2011_09_26_meta"
    day = base / "2011_09_26"
    drive = day / "2011_09_26_drive_0001_sync"
    (drive / "image_02").mkdir(parents=True)
    for calib in (meta / "2011_09_26_calib" / "2011_09_26").glob("calib_*.txt"):
        shutil.copy(calib, day / calib.name)
    stamps = meta / "2011_09_26_drive_0001_sync/2011_09_26/2011_09_26_drive_0001_sync/image_02/timestamps.txt"
    (drive / "image_02" / "timestamps.txt").write_text("".join(stamps.read_text().splitlines(keepends=True)[:40]))
    (drive / "image_02" / "data").symlink_to(real / "kitti_raw_2011_09_26_left" / "image_02" / "data")
    return drive


def test_kitti_left_only_is_refused_clearly(real_data: Path, tmp_path: Path) -> None:
    from fleetmine.ingest import ingest_path

    mcap = tmp_path / "kitti.mcap"
    ingest_path(_kitti_left_drive(real_data, tmp_path), mcap)
    with pytest.raises(MiningError, match="no stereo pair .* mono recordings are not mined"):
        mine_recording(mcap, tmp_path / "out")
    assert not (tmp_path / "out" / "kitti.tracks.mcap").exists()
