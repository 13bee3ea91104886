"""ROS bags -> unified MCAP: SPENCER-like RGB-D profile, split bags, ROS2, topic maps, bad bags."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from rosbuild import DEPTH, RGB, write_spencer_ros1, write_spencer_ros2

from fleetmine.core.check import validate
from fleetmine.core.errors import IngestError
from fleetmine.core.mcapio import RecordingReader
from fleetmine.ingest import IngestOptions, detect_format, ingest_path
from fleetmine.ingest.ros_convert import decode_compressed_depth
from fleetmine.ingest.ros_topics import camera_from_topic

ROSBAG2 = "rosbag2_mcap"


def _errors(path: Path) -> list[str]:
    return [str(p) for p in validate(path) if p.severity == "error"]


def _check_rgbd(out: Path, bag) -> None:
    with RecordingReader(out) as reader:
        frames = list(reader.rgbd_frames("rgbd_front"))
        assert [f.log_time_ns for f in frames] == bag.times  # header stamps, shared by colour and depth
        for frame, jpeg, depth in zip(frames, bag.jpegs, bag.depths_mm, strict=True):
            assert frame.color.encoding == "jpeg" and frame.color.data == jpeg  # passthrough
            assert frame.depth.encoding == "16UC1"
            np.testing.assert_array_equal(frame.depth.to_array(), depth)
        cal = reader.calibration("rgbd_front")
        assert cal.frame_id == "rgbd_front_top_rgb_optical_frame" and cal.K[0, 0] == 52.5
        poses = list(reader.transforms())
        assert [(t.parent, t.child) for t in poses[:1]] == [("odom", "base_footprint")]
        assert poses[-1].translation[0] == pytest.approx(0.1 * (len(bag.times) - 1))


def test_split_ros1_bags_are_merged_with_the_rgbd_profile(tmp_path: Path) -> None:
    bag = write_spencer_ros1(tmp_path / "bags", n=4)
    assert detect_format(tmp_path / "bags") == "rosbag" and detect_format(bag.paths[0]) == "rosbag"
    out = tmp_path / "spencer.mcap"
    summary = ingest_path(tmp_path / "bags", out, vehicle="spencer")
    assert summary.frames == {"/rgbd_front/image": 4, "/rgbd_front/depth": 4, "/rgbd_front/calibration": 1, "/tf": 4}
    assert summary.ignored == {"/chatter": "std_msgs/msg/String",
                               "/spencer/sensors/rgbd_front_top/depth/camera_info": "sensor_msgs/msg/CameraInfo"}
    assert _errors(out) == []
    _check_rgbd(out, bag)


def test_rosbag2_mcap_folder(tmp_path: Path) -> None:
    bag = write_spencer_ros2(tmp_path / "ros2bag", n=3)
    assert detect_format(bag.paths[0]) == "rosbag"
    out = tmp_path / "r2.mcap"
    summary = ingest_path(bag.paths[0], out)
    assert summary.frames["/rgbd_front/depth"] == 3 and summary.skipped == {}
    assert _errors(out) == []
    _check_rgbd(out, bag)


def test_corrupt_jpeg_is_skipped_and_strict_fails(tmp_path: Path) -> None:
    write_spencer_ros1(tmp_path / "bags", n=3, corrupt=(1,))
    summary = ingest_path(tmp_path / "bags", tmp_path / "a.mcap")
    assert summary.skipped == {f"{RGB}: corrupt image": 1} and summary.frames["/rgbd_front/image"] == 2
    with pytest.raises(IngestError, match="does not start with a JPEG or PNG signature"):
        ingest_path(tmp_path / "bags", tmp_path / "b.mcap", strict=True)
    assert not (tmp_path / "b.mcap").exists()


def test_truncated_bag_is_an_error(tmp_path: Path) -> None:
    bag = write_spencer_ros1(tmp_path / "bags", n=3)
    data = bag.paths[0].read_bytes()
    bag.paths[0].write_bytes(data[: len(data) // 2])
    with pytest.raises(IngestError, match=r"front_rgbd_0.bag.*truncated"):
        ingest_path(tmp_path / "bags", tmp_path / "t.mcap")
    assert not (tmp_path / "t.mcap").exists()


def test_topic_map_toml_and_json(tmp_path: Path) -> None:
    write_spencer_ros1(tmp_path / "bags", n=2)
    toml = tmp_path / "map.toml"
    toml.write_text(f'auto = false\n[topics."{RGB}"]\nkind = "image"\ncamera = "kinect"\n'
                    f'[topics."{DEPTH}"]\nkind = "depth"\ncamera = "kinect"\n')
    summary = ingest_path(tmp_path / "bags", tmp_path / "m.mcap", options=IngestOptions(topic_map=toml))
    assert summary.frames == {"/kinect/image": 2, "/kinect/depth": 2}
    as_json = tmp_path / "map.json"
    as_json.write_text(json.dumps({"topics": {"/tf": {"kind": "ignore"}}}))
    summary = ingest_path(tmp_path / "bags", tmp_path / "j.mcap", options=IngestOptions(topic_map=as_json))
    assert "/tf" not in summary.frames and summary.frames["/rgbd_front/image"] == 2


def test_bad_topic_maps(tmp_path: Path) -> None:
    write_spencer_ros1(tmp_path / "bags", n=1)
    bad = tmp_path / "bad.toml"
    bad.write_text('[topics."/tf"]\nkind = "pointcloud"\n')
    with pytest.raises(IngestError, match=r"bad.toml'.*needs kind = one of"):
        ingest_path(tmp_path / "bags", tmp_path / "a.mcap", options=IngestOptions(topic_map=bad))
    bad.write_text('[topics."/tf"]\nkind = "image"\ncamera = "x"\n')
    with pytest.raises(IngestError, match=r"tf2_msgs/msg/TFMessage' cannot become that"):
        ingest_path(tmp_path / "bags", tmp_path / "a.mcap", options=IngestOptions(topic_map=bad))
    bad.write_text("[topics\n")
    with pytest.raises(IngestError, match="is not valid TOML"):
        ingest_path(tmp_path / "bags", tmp_path / "a.mcap", options=IngestOptions(topic_map=bad))
    assert not (tmp_path / "a.mcap").exists()


def test_compressed_depth_32fc1_inverse_depth_decoding() -> None:
    depth_max, q = 10.0, 100.0
    a = q * (q + 1.0)
    b = 1.0 - a / depth_max
    metres = np.array([[0.5, 1.0], [2.5, np.nan]], np.float32)
    with np.errstate(invalid="ignore"):
        v = np.where(np.isnan(metres), 0, np.round(a / metres + b)).astype(np.uint16)
    ok, png = cv2.imencode(".png", v)
    msg = SimpleNamespace(format="32FC1; compressedDepth png", data=struct.pack("<iff", 0, a, b) + png.tobytes(),
                          header=None)
    out = decode_compressed_depth(msg, "cam", 5)
    decoded = np.frombuffer(out.data, "<f4").reshape(2, 2)
    np.testing.assert_allclose(decoded[:1], metres[:1], rtol=1e-3)
    assert decoded[1, 0] == pytest.approx(2.5, rel=1e-2) and np.isnan(decoded[1, 1])
    assert out.encoding == "32FC1" and out.step == 8


def test_camera_names_from_topics() -> None:
    assert camera_from_topic("/spencer/sensors/rgbd_front_top/rgb/image_raw/compressed") == "rgbd_front"
    assert camera_from_topic("/spencer/sensors/rgbd_rear_top/depth/image_raw/compressedDepth") == "rgbd_rear"
    assert camera_from_topic("/camera/color/image_raw") == "camera"
    assert camera_from_topic("/kinect2/hd/image_color/compressed") == "hd"


def test_fleetmine_mcap_is_not_taken_for_a_ros_bag(tmp_path: Path) -> None:
    bag = write_spencer_ros2(tmp_path / "ros2bag", n=1)
    ours = tmp_path / "ours.mcap"
    ingest_path(bag.paths[0], ours)
    with pytest.raises(IngestError, match="not a recording fleetmine recognises"):
        detect_format(ours)


# -- real rosbag2 MCAP files (ROS 2 tooling; test messages, no images) -----------------------
@pytest.mark.realdata
def test_real_rosbag2_files_are_read_and_unconvertible_types_named(real_data: Path, tmp_path: Path) -> None:
    talker = real_data / ROSBAG2 / "rosbag2_py/test/resources/mcap/talker"
    assert detect_format(talker) == "rosbag" and detect_format(talker / "talker.mcap") == "rosbag"
    with pytest.raises(IngestError, match=r"topics found: .*/topic \(std_msgs/msg/String\)"):
        ingest_path(talker / "talker.mcap", tmp_path / "t.mcap")
    cdr = real_data / ROSBAG2 / "rosbag2_tests/resources/mcap/cdr_test"
    with pytest.raises(IngestError, match=r"test_msgs/msg/BasicTypes"):
        ingest_path(cdr, tmp_path / "c.mcap")
    assert not any(tmp_path.iterdir())


@pytest.mark.realdata
def test_real_rosbag2_with_service_events_and_truncation(real_data: Path, tmp_path: Path) -> None:
    events = real_data / ROSBAG2 / "rosbag2_tests/resources/mcap/bag_with_topics_and_service_events"
    with pytest.raises(IngestError, match="skipped, their definitions do not parse: /test_service"):
        ingest_path(events, tmp_path / "e.mcap", format="rosbag")  # opens; no convertible topic is left
    src = real_data / ROSBAG2 / "rosbag2_cpp/test/rosbag2_cpp/bags/only_topics.mcap"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:-200])
    with pytest.raises(IngestError):
        ingest_path(cut, tmp_path / "o.mcap", format="rosbag")
    shutil.copy(src, tmp_path / "whole.mcap")
    with pytest.raises(IngestError, match=r"rcl_interfaces/msg/ParameterEvent"):
        ingest_path(tmp_path / "whole.mcap", tmp_path / "o.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap", "whole.mcap"]


@pytest.mark.realdata
def test_real_kinect_rgbd_frames_in_a_bag(real_data: Path, tmp_path: Path) -> None:
    from rosbuild import write_rgbd_bag

    src = real_data / "rgbd_frames" / "ch5" / "rgbd"
    colors = [(src / "color" / f"{i}.png").read_bytes() for i in range(1, 6)]
    depths = [cv2.imread(str(src / "depth" / f"{i}.pgm"), cv2.IMREAD_UNCHANGED) for i in range(1, 6)]  # uint16 mm
    poses = [[float(v) for v in line.split()] for line in (src / "pose.txt").read_text().splitlines()[:5]]
    stamps = write_rgbd_bag(tmp_path / "kinect.bag", colors=colors, depths_mm=depths, poses=poses,
                            fx=518.0, fy=519.0, cx=325.5, cy=253.5)
    out = tmp_path / "kinect.mcap"
    summary = ingest_path(tmp_path / "kinect.bag", out)
    assert summary.frames["/rgbd_front/image"] == 5 and summary.skipped == {}
    assert _errors(out) == []
    with RecordingReader(out) as reader:
        frames = list(reader.rgbd_frames("rgbd_front"))
        assert [f.log_time_ns for f in frames] == stamps
        for frame, color, depth in zip(frames, colors, depths, strict=True):
            assert frame.color.encoding == "png" and frame.color.data == color
            np.testing.assert_array_equal(frame.depth.to_array(), depth)
            metres = frame.depth_m()
            assert np.isnan(metres[depth == 0]).all()
            np.testing.assert_allclose(metres[depth > 0], depth[depth > 0] / 1000.0, rtol=1e-6)
        poses_out = list(reader.transforms())
        np.testing.assert_allclose(poses_out[2].translation, poses[2][:3])
        np.testing.assert_allclose(np.abs(poses_out[2].rotation), np.abs(np.array(poses[2][3:])) / np.linalg.norm(poses[2][3:]),
                                   atol=1e-9)
