"""A second, independent MCAP implementation reads our output: TypeScript @mcap/core + protobufjs."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from helpers_ts import decode_with_ts, node_available, summary_with_ts
from ingest_builders import write_kitti

from fleetmine.ingest import ingest_path

pytestmark = pytest.mark.skipif(not node_available(), reason="node/npm not installed")


def test_typescript_reader_decodes_images_calibration_and_metadata(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=3)
    out = tmp_path / "d.mcap"
    summary = ingest_path(tree.drive, out, vehicle="car-7")
    ts = summary_with_ts(out)
    assert {c["topic"]: c["schema"] for c in ts["channels"]}["/cam_left/image"] == "foxglove.CompressedImage"
    assert {k: int(v) for k, v in ts["counts"].items()} == dict(summary.frames)
    assert ts["metadata"]["fleetmine.recording"]["vehicle"] == "car-7"
    assert "calib_cam_to_cam.txt" in {a["name"] for a in ts["attachments"]}

    rows = decode_with_ts(out, ["/cam_left/image", "/cam_right/calibration", "/gps"])
    images = [r for r in rows if r["topic"] == "/cam_left/image"]
    assert [int(r["logTime"]) for r in images] == tree.times["image_02"]
    for row, png in zip(images, tree.images["image_02"], strict=True):
        data = row["message"]["data"]
        assert data["$bytes"] == len(png) and data["sha256"] == hashlib.sha256(png).hexdigest()
        assert row["message"]["format"] == "png"
        stamp = row["message"]["timestamp"]
        assert int(stamp["seconds"]) * 10**9 + stamp["nanos"] == int(row["logTime"])
    calib = next(r for r in rows if r["topic"] == "/cam_right/calibration")["message"]
    assert calib["P"][3] == pytest.approx(-339.5242) and calib["K"][0] == pytest.approx(721.5377)
    assert (calib["width"], calib["height"]) == (48, 16) and calib["frame_id"] == "cam_right"
    fix = next(r for r in rows if r["topic"] == "/gps")["message"]
    assert fix["latitude"] == pytest.approx(49.015003823272)


def test_typescript_reader_decodes_raw_bayer_and_depth_images(tmp_path: Path) -> None:
    from ingest_builders import write_robotcar
    from rosbuild import write_spencer_ros2

    from fleetmine.core.mcapio import RecordingReader

    tree = write_robotcar(tmp_path / "rc", frames=1, size=(64, 48), folders=("left",))
    bag = write_spencer_ros2(tmp_path / "bag", n=1)
    for src, topic in ((tree.session, "/cam_left/image"), (bag.paths[0], "/rgbd_front/depth")):
        out = tmp_path / f"{src.name}.mcap"
        ingest_path(src, out)
        with RecordingReader(out) as reader:
            ours = next(reader.messages([topic])).decode()
        theirs = decode_with_ts(out, [topic])[0]["message"]
        assert theirs["encoding"] == ours.encoding and theirs["width"] == ours.width and theirs["step"] == ours.step
        assert theirs["data"]["sha256"] == hashlib.sha256(ours.data).hexdigest()


@pytest.mark.realdata
def test_typescript_reader_on_real_euroc_and_kitti_output(real_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "mh01.mcap"
    ingest_path(real_data / "euroc_mh01_stereo", out)
    rows = decode_with_ts(out, ["/cam_right/image", "/cam_right/calibration"])
    image = next(r for r in rows if r["topic"] == "/cam_right/image")
    first = (real_data / "euroc_mh01_stereo" / "mav0" / "cam1" / "data.csv").read_text().splitlines()[1].split(",")
    png = (real_data / "euroc_mh01_stereo" / "mav0" / "cam1" / "data" / first[1].strip()).read_bytes()
    assert image["logTime"] == first[0] and image["message"]["data"]["sha256"] == hashlib.sha256(png).hexdigest()
    calib = next(r for r in rows if r["topic"] == "/cam_right/calibration")["message"]
    assert calib["distortion_model"] == "plumb_bob" and calib["K"][0] == pytest.approx(457.587)
    assert calib["P"][3] < 0  # -fx' * baseline of the rectified pair
