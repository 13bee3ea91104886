"""`fleetmine check` passes good files and names the fault on broken ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer
from typer.testing import CliRunner

from fleetmine.cli import app
from fleetmine.core import contract as c
from fleetmine.core.camera import CameraCalibration
from fleetmine.core.check import info, validate
from fleetmine.core.frames import Image
from fleetmine.core.mcapio import RecordingInfo, RecordingReader, RecordingWriter

T0 = 1_600_000_000_000_000_000
CAL = CameraCalibration.pinhole(frame_id="cam_left", width=32, height=16, fx=30, cx=16, cy=8)
INFO = RecordingInfo(source_format="test", source_path="x")


def _image(t: int, shape=(16, 32, 3)) -> Image:
    return Image.from_array(np.full(shape, t % 251, np.uint8), camera="cam_left", log_time_ns=t, encoding="png")


def _good(path: Path, *, times=None, calibration=True, metadata=True, shape=(16, 32, 3)) -> Path:
    times = times or [T0 + i * 10 for i in range(4)]
    with RecordingWriter(path, recording=INFO if metadata else None) as w:
        for t in times:
            w.write_image(_image(t, shape))
            if calibration:
                w.write_calibration("cam_left", CAL, t)
    return path


def _errors(path: Path) -> list[str]:
    return [str(p) for p in validate(path) if p.severity == "error"]


def test_good_file_passes(tmp_path: Path) -> None:
    assert validate(_good(tmp_path / "ok.mcap")) == []


def test_wrong_schema_name_is_named(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    _good(path)
    # a second file whose image topic carries a ROS-style schema name
    bad = tmp_path / "schema.mcap"
    with open(bad, "wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata(c.RECORDING_METADATA, INFO.to_metadata())
        sid = w.register_schema("sensor_msgs/CompressedImage", "protobuf", c.protobuf_schema_bytes("foxglove.CompressedImage"))
        cid = w.register_channel("/cam_left/image", "protobuf", sid)
        msg = _image(T0)
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        w.add_message(cid, T0, CompressedImage(data=msg.data, format="png").SerializeToString(), T0)
        sid2 = w.register_schema("foxglove.CameraCalibration", "protobuf", c.protobuf_schema_bytes("foxglove.CameraCalibration"))
        cid2 = w.register_channel("/cam_left/calibration", "protobuf", sid2)
        w.add_message(cid2, T0, CAL.to_foxglove(T0).SerializeToString(), T0)
        w.finish()
    errors = _errors(bad)
    assert any("/cam_left/image" in e and "'sensor_msgs/CompressedImage' is not allowed" in e for e in errors), errors


def test_missing_calibration_is_named(tmp_path: Path) -> None:
    errors = _errors(_good(tmp_path / "nocal.mcap", calibration=False))
    assert errors == ["error [/cam_left/image]: camera 'cam_left' has no '/cam_left/calibration' messages"]


def test_unordered_times_are_named(tmp_path: Path) -> None:
    errors = _errors(_good(tmp_path / "order.mcap", times=[T0, T0 + 20, T0 + 10, T0 + 30]))
    assert any("[/cam_left/image]" in e and "1 message(s) have a log time earlier" in e for e in errors), errors
    assert any("[/cam_left/calibration]" in e and "earlier" in e for e in errors), errors


def test_truncated_file_is_named(tmp_path: Path) -> None:
    path = _good(tmp_path / "full.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    errors = _errors(cut)
    assert any("truncated or corrupt" in e for e in errors), errors


def test_image_size_mismatch_and_missing_metadata(tmp_path: Path) -> None:
    errors = _errors(_good(tmp_path / "size.mcap", shape=(10, 32, 3), metadata=False))
    assert "error [/cam_left/image]: image is 32x10 but '/cam_left/calibration' says 32x16" in errors
    assert "error: the recording has no 'fleetmine.recording' metadata record" in errors


def test_corrupt_message_bytes_are_named(tmp_path: Path) -> None:
    path = tmp_path / "garbage.mcap"
    with RecordingWriter(path, recording=INFO) as w:
        w.write_bytes("/cam_left/calibration", "foxglove.CameraCalibration", b"\xff\xff\xff", T0)
    errors = _errors(path)
    assert any("does not parse as foxglove.CameraCalibration" in e for e in errors), errors


def test_not_an_mcap(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello world, not mcap at all")
    assert any("not a readable MCAP" in e for e in _errors(path))


def test_cli_check_exit_codes_and_info(tmp_path: Path) -> None:
    good = _good(tmp_path / "ok.mcap")
    bad = _good(tmp_path / "nocal.mcap", calibration=False)
    runner = CliRunner()
    ok = runner.invoke(app, ["check", str(good)])
    assert ok.exit_code == 0 and "OK" in ok.output
    fail = runner.invoke(app, ["check", str(good), str(bad)])
    assert fail.exit_code == 1 and "has no '/cam_left/calibration'" in fail.output
    out = runner.invoke(app, ["info", str(good)])
    assert out.exit_code == 0 and "/cam_left/image" in out.output and "fleetmine.recording" in out.output
    summary = info(good)
    assert summary.message_count == 8 and summary.start_ns == T0 and summary.end_ns == T0 + 30
    assert {ch.topic: ch.count for ch in summary.channels} == {"/cam_left/image": 4, "/cam_left/calibration": 4}


def test_reader_rejects_non_mcap(tmp_path: Path) -> None:
    from fleetmine.core.errors import ContractError

    path = tmp_path / "x.mcap"
    path.write_bytes(b"\0" * 100)
    with pytest.raises(ContractError, match="not a readable MCAP"):
        RecordingReader(path)


def test_info_rate_is_intervals_over_each_channels_own_span(tmp_path: Path) -> None:
    """A 10 Hz stream of 4 messages is 10 Hz (3 intervals / 0.3 s), not 4 / 0.3 s = 13.33 Hz; a
    2 Hz stream in the same file is 2 Hz although the file lasts longer than it."""
    path = tmp_path / "rates.mcap"
    with RecordingWriter(path, recording=INFO) as w:
        for i in range(4):
            w.write_image(_image(T0 + i * 100_000_000, (16, 32, 3)))
        for i in range(3):
            w.write_calibration("cam_left", CAL, T0 + 200_000_000 + i * 500_000_000)
        w.write_location(latitude=49.0, longitude=8.4, altitude=100.0, log_time_ns=T0)
    summary = info(path)
    span = summary.end_ns - summary.start_ns
    assert span == 1_200_000_000
    rates = {ch.topic: ch.rate_hz(span) for ch in summary.channels}
    assert rates["/cam_left/image"] == pytest.approx(3 / 0.3)
    assert rates["/cam_left/calibration"] == pytest.approx(2 / 1.0)
    assert rates["/gps"] == 0.0  # one message: no interval
    out = CliRunner().invoke(app, ["info", str(path)])
    assert out.exit_code == 0
    row = next(line for line in out.output.splitlines() if "/cam_left/image" in line)
    assert "10.00" in row and "13.33" not in row


def test_info_rate_without_message_indexes_uses_the_file_span(tmp_path: Path) -> None:
    from fleetmine.core.check import ChannelInfo

    ch = ChannelInfo(topic="/a", schema="x", message_encoding="json", count=5)
    assert ch.rate_hz(2_000_000_000) == pytest.approx(4 / 2.0)
    assert ChannelInfo(topic="/a", schema="x", message_encoding="json", count=5, span_ns=0).rate_hz(10) == 0.0
