"""mine_recording end to end on small synthetic drives, sensor detection, and the CLI verbs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fleetmine.core.check import validate
from fleetmine.core.errors import MiningError
from fleetmine.core.frames import Image
from fleetmine.core.mcapio import RecordingInfo, RecordingReader, RecordingWriter
from fleetmine.mining import mine_recording
from fleetmine.mining.pipeline import detect_sensors

from mining_synth import CALIB


@pytest.fixture(scope="module")
def rgbd(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from fleetmine.samples import GroundTruthSink, McapSink, feed, generate

    root = tmp_path_factory.mktemp("rgbd")
    d = generate(kind="rgbd", frames=8, seed=2, size="small")
    feed(d, [McapSink(d, root / "airport.mcap"), GroundTruthSink(d, root / "gt")])
    return root / "airport.mcap", root / "gt"


def test_rgbd_recording_is_mined(rgbd: tuple[Path, Path], tmp_path: Path) -> None:
    mcap, _ = rgbd
    seen: list[tuple[int, int]] = []
    result = mine_recording(mcap, tmp_path, progress=lambda done, total: seen.append((done, total)))
    assert result.sensors is not None and result.sensors.kind == "rgbd"
    assert result.sidecar == tmp_path / "airport.tracks.mcap" and validate(result.sidecar) == []
    assert result.statistics.frames == 8 and seen[-1] == (8, 8)
    assert {"tracklets", "selection", "merging", "writeback", "total"} <= set(result.seconds)
    assert any(k.startswith("frontend.") for k in result.seconds)
    with RecordingReader(result.sidecar) as reader:
        assert reader.metadata()["fleetmine.mining"]["config_digest"] == result.config_digest


def _mono(path: Path) -> Path:
    with RecordingWriter(path, recording=RecordingInfo(source_format="test", source_path="x")) as writer:
        writer.write_calibration("cam_left", CALIB, 1)
        writer.write_image(Image.from_array(np.zeros((CALIB.height, CALIB.width), np.uint8), camera="cam_left",
                                            log_time_ns=1, encoding="mono8"))
    return path


def test_mono_recording_is_refused(tmp_path: Path) -> None:
    mcap = _mono(tmp_path / "mono.mcap")
    with pytest.raises(MiningError, match="mono recordings are not mined"):
        mine_recording(mcap, tmp_path / "out")
    with RecordingReader(mcap) as reader, pytest.raises(MiningError, match="no camera 'cam_x'"):
        detect_sensors(reader, "cam_x")


def test_missing_recording(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        mine_recording(tmp_path / "nope.mcap", tmp_path)


def test_cli_mine_eval_merge(rgbd: tuple[Path, Path], tmp_path: Path) -> None:
    from fleetmine.cli import app

    mcap, gt = rgbd
    runner = CliRunner()
    out = runner.invoke(app, ["mine", str(mcap), "-o", str(tmp_path)])
    assert out.exit_code == 0, out.output
    assert "mining statistics" in out.output and "time per stage" in out.output
    sidecar = tmp_path / "airport.tracks.mcap"
    out = runner.invoke(app, ["eval", "tracking", str(sidecar), str(gt)])
    assert out.exit_code == 0, out.output
    assert "HOTA" in out.output and "track recall" in out.output
    out = runner.invoke(app, ["eval", "tracking", str(tmp_path / "collection"), str(gt)])
    assert out.exit_code == 0, out.output
    out = runner.invoke(app, ["merge", str(mcap), str(sidecar), "-o", str(tmp_path / "one.mcap")])
    assert out.exit_code == 0, out.output
    assert [p for p in validate(tmp_path / "one.mcap") if p.severity == "error"] == []
    out = runner.invoke(app, ["mine", str(mcap), "-o", str(tmp_path)])
    assert out.exit_code == 1 and "exists" in out.output


def test_cli_egomotion_option(rgbd: tuple[Path, Path], tmp_path: Path) -> None:
    from fleetmine.cli import app

    runner = CliRunner()
    out = runner.invoke(app, ["mine", str(rgbd[0]), "-o", str(tmp_path / "vo"), "--egomotion", "vo"])
    assert out.exit_code == 0, out.output
    assert "ego-motion from visual odometry" in out.output
    out = runner.invoke(app, ["mine", str(rgbd[0]), "-o", str(tmp_path / "gps"), "--egomotion", "gps"])
    assert out.exit_code == 1 and "/gps" in out.output  # the airport bag has no GPS fixes
    assert not (tmp_path / "gps" / "airport.tracks.mcap").exists()
    out = runner.invoke(app, ["mine", str(rgbd[0]), "-o", str(tmp_path / "x"), "--egomotion", "galileo"])
    assert out.exit_code == 1 and "galileo" in out.output


def test_cli_bad_config(rgbd: tuple[Path, Path], tmp_path: Path) -> None:
    from fleetmine.cli import app

    bad = tmp_path / "bad.toml"
    bad.write_text("[selection]\nnope = 1\n")
    out = CliRunner().invoke(app, ["mine", str(rgbd[0]), "-o", str(tmp_path), "--config", str(bad)])
    assert out.exit_code == 1 and "[selection]" in out.output and "'nope'" in out.output
