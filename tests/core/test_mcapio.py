"""Round trips through the contract writer: our reader, mcap's own reader, chunking, atomicity."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from fleetmine.core import contract as c
from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import ContractError
from fleetmine.core.frames import Image
from fleetmine.core.geometry import Transform
from fleetmine.core.mcapio import RecordingInfo, RecordingReader, RecordingWriter
from fleetmine.core.time import TimeWindow

T0 = 1_700_000_000_000_000_000
DT = 100_000_000


def _calibs() -> tuple[CameraCalibration, CameraCalibration]:
    left = CameraCalibration.pinhole(frame_id="cam_left", width=48, height=24, fx=40, cx=24, cy=12)
    right = CameraCalibration.pinhole(frame_id="cam_right", width=48, height=24, fx=40, cx=24, cy=12, tx=-40 * 0.54)
    return left, right


def _frames(n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(7)
    return [(rng.integers(0, 256, (24, 48, 3), dtype=np.uint8), rng.integers(0, 256, (24, 48), dtype=np.uint8),
             rng.integers(0, 5000, (24, 48), dtype=np.uint16)) for _ in range(n)]


def _write(path: Path, frames) -> None:
    left, right = _calibs()
    info = RecordingInfo(source_format="test", source_path="/nowhere", vehicle="v1", sequence="s")
    with RecordingWriter(path, recording=info) as w:
        w.add_attachment("calib_cam_to_cam.txt", b"P_rect_00: 1 2 3")
        w.write_transforms([Transform.from_matrix(parent="base", child="cam_left", timestamp_ns=T0, matrix=np.eye(4))],
                           T0, static=True)
        for i, (rgb, mono, depth) in enumerate(frames):
            t = T0 + i * DT
            w.write_image(Image.from_array(rgb, camera="cam_left", log_time_ns=t, encoding="png"))
            w.write_image(Image.from_array(mono, camera="cam_right", log_time_ns=t, encoding="mono8"))
            w.write_depth(Image.from_array(depth, camera="cam_left", log_time_ns=t, encoding="16UC1"))
            w.write_calibration("cam_left", left, t)
            w.write_calibration("cam_right", right, t)
            w.write_location(latitude=49.0 + i * 1e-5, longitude=8.4, altitude=116.0, log_time_ns=t)


def test_frames_come_back_identical_through_our_reader(tmp_path: Path) -> None:
    frames = _frames(6)
    path = tmp_path / "rec.mcap"
    _write(path, frames)
    with RecordingReader(path) as r:
        pairs = list(r.stereo_frames())
        assert len(pairs) == 6
        for (rgb, mono, _), pair in zip(frames, pairs, strict=True):
            np.testing.assert_array_equal(pair.left.to_array(), rgb)
            np.testing.assert_array_equal(pair.right.to_array(), mono)
        assert pairs[0].rig.baseline == pytest.approx(0.54)
        depths = [f.depth_m() for f in r.rgbd_frames("cam_left")]
        np.testing.assert_allclose(depths[2][frames[2][2] > 0], frames[2][2][frames[2][2] > 0] / 1000.0, rtol=1e-6)
        assert np.isnan(depths[2][frames[2][2] == 0]).all()
        assert r.recording_info() == RecordingInfo(source_format="test", source_path="/nowhere", vehicle="v1", sequence="s")
        assert r.attachments() == {"calib_cam_to_cam.txt": b"P_rect_00: 1 2 3"}
        assert r.time_range() == (T0, T0 + 5 * DT)
        assert [t.child for t in r.transforms(static=True)] == ["cam_left"]


def test_frames_come_back_identical_through_mcap_reader(tmp_path: Path) -> None:
    from mcap_protobuf.decoder import DecoderFactory

    frames = _frames(4)
    path = tmp_path / "rec.mcap"
    _write(path, frames)
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        got = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=["/cam_left/image", "/cam_right/image"]):
            got.setdefault(channel.topic, []).append((message.log_time, decoded))
            assert schema.name == ("foxglove.CompressedImage" if channel.topic == "/cam_left/image" else "foxglove.RawImage")
    import cv2

    for i, (rgb, mono, _) in enumerate(frames):
        t, msg = got["/cam_left/image"][i]
        assert msg.DESCRIPTOR.full_name == "foxglove.CompressedImage" and msg.format == "png" and t == T0 + i * DT
        assert msg.timestamp.ToNanoseconds() == t
        np.testing.assert_array_equal(cv2.cvtColor(cv2.imdecode(np.frombuffer(msg.data, np.uint8), 1), cv2.COLOR_BGR2RGB), rgb)
        _, raw = got["/cam_right/image"][i]
        assert raw.DESCRIPTOR.full_name == "foxglove.RawImage" and raw.encoding == "mono8" and (raw.width, raw.height, raw.step) == (48, 24, 48)
        np.testing.assert_array_equal(np.frombuffer(raw.data, np.uint8).reshape(24, 48), mono)


def test_chunking_policy_separates_images_from_small_messages(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    _write(path, _frames(5))
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    by_channel = {ch.topic: cid for cid, ch in summary.channels.items()}
    png = {by_channel["/cam_left/image"]}
    small = {by_channel[t] for t in ("/cam_left/calibration", "/cam_right/calibration", "/gps", "/tf_static")}
    for index in summary.chunk_indexes:
        ids = set(index.message_index_offsets)
        if ids & png:
            assert ids <= png and index.compression == ""
        if ids & small:
            assert ids <= small and index.compression == "zstd"


def test_window_and_topic_subset(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    _write(path, _frames(6))
    with RecordingReader(path) as r:
        times = [m.log_time_ns for m in r.messages([c.GPS], TimeWindow(start_ns=T0 + DT, stop_ns=T0 + 4 * DT))]
        assert times == [T0 + DT, T0 + 2 * DT, T0 + 3 * DT]
        assert {m.topic for m in r.messages(["/cam_right/image"])} == {"/cam_right/image"}
        assert r.cameras() == ["cam_left", "cam_right"]


def test_writer_refuses_existing_file_and_leaves_nothing_on_error(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    path.write_bytes(b"keep")
    with pytest.raises(FileExistsError):
        RecordingWriter(path)
    assert path.read_bytes() == b"keep"
    other = tmp_path / "other.mcap"
    with pytest.raises(KeyboardInterrupt), RecordingWriter(other) as w:
        w.write_location(latitude=1, longitude=2, altitude=3, log_time_ns=T0)
        raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.mcap"]


def test_writer_creates_missing_parent_folders(tmp_path: Path) -> None:
    path = tmp_path / "new" / "dir" / "rec.mcap"
    with RecordingWriter(path) as w:
        w.write_location(latitude=1, longitude=2, altitude=3, log_time_ns=T0)
    with RecordingReader(path) as r:
        assert [m.topic for m in r.messages([c.GPS])] == [c.GPS]
    assert [p.name for p in path.parent.iterdir()] == ["rec.mcap"]


def test_topic_schema_is_fixed_once_written(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "x.mcap") as w:
        w.write_image(Image.from_array(np.zeros((2, 2), np.uint8), camera="a", log_time_ns=1, encoding="mono8"))
        with pytest.raises(ContractError, match="already carries"):
            w.write_image(Image(camera="a", log_time_ns=2, frame_id="a", encoding="png", data=b""))


def test_raw_image_too_short_is_a_contract_error() -> None:
    img = Image(camera="a", log_time_ns=1, frame_id="a", encoding="rgb8", data=b"\0" * 10, width=4, height=4, step=12)
    with pytest.raises(ContractError, match="48 expected"):
        img.to_array()
