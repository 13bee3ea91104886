"""ROS bags built in code for the ingest tests: SPENCER-like RGB-D topics (ROS1, split into
``front_rgbd_*.bag`` + ``tf_odom_*.bag``) and the same in a rosbag2 MCAP folder."""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

NS = "/spencer/sensors/rgbd_front_top"
RGB = f"{NS}/rgb/image_raw/compressed"
DEPTH = f"{NS}/depth/image_raw/compressedDepth"
RGB_INFO = f"{NS}/rgb/camera_info"
DEPTH_INFO = f"{NS}/depth/camera_info"
T0_NS = 1_386_341_550_123_456_789
PERIOD_NS = 33_333_333


def ros1_store():
    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


@dataclass
class RgbdBag:
    paths: list[Path]
    times: list[int]
    jpegs: list[bytes]
    depths_mm: list[np.ndarray]
    extra: dict[str, Any] = field(default_factory=dict)


def _header(ts, t_ns: int, frame: str, ros1: bool):
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    if ros1:
        return ts.types["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
    return ts.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def compressed_depth_payload(depth_mm: np.ndarray) -> bytes:
    ok, png = cv2.imencode(".png", depth_mm.astype(np.uint16))
    assert ok
    return struct.pack("<iff", 0, 0.0, 0.0) + png.tobytes()


def frames(n: int, size: tuple[int, int], seed: int) -> tuple[list[bytes], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    w, h = size
    jpegs, depths = [], []
    for _ in range(n):
        ok, jpg = cv2.imencode(".jpg", rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
        assert ok
        jpegs.append(jpg.tobytes())
        depths.append(rng.integers(0, 8000, (h, w)).astype(np.uint16))
    return jpegs, depths


def _messages(ts, ros1: bool, n: int, size: tuple[int, int], jpegs, depths,
              corrupt: Sequence[int]) -> list[tuple[str, str, int, Any]]:
    w, h = size
    cam = ts.types["sensor_msgs/msg/CameraInfo"]
    names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    roi = ts.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    out = []
    for i in range(n):
        t = T0_NS + i * PERIOD_NS
        frame = "rgbd_front_top_rgb_optical_frame"
        data = b"\x00garbage" if i in corrupt else jpegs[i]
        img = ts.types["sensor_msgs/msg/CompressedImage"](header=_header(ts, t, frame, ros1),
                                                          format="rgb8; jpeg compressed bgr8",
                                                          data=np.frombuffer(data, np.uint8))
        dep = ts.types["sensor_msgs/msg/CompressedImage"](header=_header(ts, t, frame, ros1), format="16UC1; compressedDepth",
                                                          data=np.frombuffer(compressed_depth_payload(depths[i]), np.uint8))
        k = np.array([52.5, 0, w / 2, 0, 52.5, h / 2, 0, 0, 1.0])
        values = dict(zip(names, (np.zeros(5), k, np.eye(3).ravel(), np.array([52.5, 0, w / 2, 0, 0, 52.5, h / 2, 0, 0, 0, 1, 0.0])),
                          strict=True))
        info = cam(header=_header(ts, t, frame, ros1), height=h, width=w, distortion_model="plumb_bob",
                   binning_x=0, binning_y=0, roi=roi, **values)
        bag_t = t + 5_000_000
        out += [(RGB, "sensor_msgs/msg/CompressedImage", bag_t, img),
                (DEPTH, "sensor_msgs/msg/CompressedImage", bag_t + 1000, dep),
                (RGB_INFO, "sensor_msgs/msg/CameraInfo", bag_t + 2000, info),
                (DEPTH_INFO, "sensor_msgs/msg/CameraInfo", bag_t + 3000, info)]
    return out


def _tf_messages(ts, ros1: bool, n: int) -> list[tuple[str, str, int, Any]]:
    g = ts.types
    out = []
    for i in range(n):
        t = T0_NS + i * PERIOD_NS + 1_000_000
        tr = g["geometry_msgs/msg/Transform"](translation=g["geometry_msgs/msg/Vector3"](x=0.1 * i, y=0.0, z=0.0),
                                              rotation=g["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        stamped = g["geometry_msgs/msg/TransformStamped"](header=_header(ts, t, "odom", ros1),
                                                          child_frame_id="base_footprint", transform=tr)
        out.append(("/tf", "tf2_msgs/msg/TFMessage", t, g["tf2_msgs/msg/TFMessage"](transforms=[stamped])))
    return out


def write_spencer_ros1(folder: Path, *, n: int = 4, size: tuple[int, int] = (32, 24), seed: int = 0,
                       corrupt: Sequence[int] = (), extra: Callable[[Any], list] | None = None) -> RgbdBag:
    """``folder/front_rgbd_0.bag`` (RGB, depth, camera_info) and ``folder/tf_odom_0.bag`` (/tf, a String)."""
    from rosbags.rosbag1 import Writer

    ts = ros1_store()
    jpegs, depths = frames(n, size, seed)
    folder.mkdir(parents=True, exist_ok=True)
    bags = {folder / "front_rgbd_0.bag": _messages(ts, True, n, size, jpegs, depths, corrupt),
            folder / "tf_odom_0.bag": _tf_messages(ts, True, n)}
    string = ts.types["std_msgs/msg/String"](data="hello")
    bags[folder / "tf_odom_0.bag"].append(("/chatter", "std_msgs/msg/String", T0_NS, string))
    for path, messages in bags.items():
        with Writer(path) as writer:
            conns: dict[str, Any] = {}
            for topic, msgtype, t, msg in sorted(messages, key=lambda m: m[2]):
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
                writer.write(conns[topic], t, ts.serialize_ros1(msg, msgtype))
    return RgbdBag(paths=sorted(bags), times=[T0_NS + i * PERIOD_NS for i in range(n)], jpegs=jpegs, depths_mm=depths)


def write_spencer_ros2(folder: Path, *, n: int = 3, size: tuple[int, int] = (32, 24), seed: int = 0) -> RgbdBag:
    """A rosbag2 folder (MCAP storage) with the same RGB-D topics and /tf."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = get_typestore(Stores.LATEST)
    jpegs, depths = frames(n, size, seed)
    messages = _messages(ts, False, n, size, jpegs, depths, ()) + _tf_messages(ts, False, n)
    with Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns: dict[str, Any] = {}
        for topic, msgtype, t, msg in sorted(messages, key=lambda m: m[2]):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], t, ts.serialize_cdr(msg, msgtype))
    return RgbdBag(paths=[folder], times=[T0_NS + i * PERIOD_NS for i in range(n)], jpegs=jpegs, depths_mm=depths)


def write_rgbd_bag(path: Path, *, colors: Sequence[bytes], depths_mm: Sequence[np.ndarray],
                   poses: Sequence[Sequence[float]], fx: float, fy: float, cx: float, cy: float) -> list[int]:
    """One ROS1 bag of given colour files (PNG/JPEG bytes), depth images (mm) and poses
    (tx ty tz qx qy qz qw, odom -> camera) on the SPENCER topics; returns the stamps."""
    from rosbags.rosbag1 import Writer

    ts = ros1_store()
    g = ts.types
    h, w = depths_mm[0].shape
    roi = g["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    frame = "rgbd_front_top_rgb_optical_frame"
    stamps = [T0_NS + i * PERIOD_NS for i in range(len(colors))]
    with Writer(path) as writer:
        conns = {topic: writer.add_connection(topic, msgtype, typestore=ts) for topic, msgtype in (
            (RGB, "sensor_msgs/msg/CompressedImage"), (DEPTH, "sensor_msgs/msg/CompressedImage"),
            (RGB_INFO, "sensor_msgs/msg/CameraInfo"), ("/tf", "tf2_msgs/msg/TFMessage"))}
        for t, color, depth, pose in zip(stamps, colors, depths_mm, poses, strict=True):
            kind = "png" if color[:4] == b"\x89PNG" else "jpeg"
            img = g["sensor_msgs/msg/CompressedImage"](header=_header(ts, t, frame, True), format=f"rgb8; {kind} compressed bgr8",
                                                      data=np.frombuffer(color, np.uint8))
            dep = g["sensor_msgs/msg/CompressedImage"](header=_header(ts, t, frame, True), format="16UC1; compressedDepth",
                                                      data=np.frombuffer(compressed_depth_payload(depth), np.uint8))
            info = g["sensor_msgs/msg/CameraInfo"](
                header=_header(ts, t, frame, True), height=h, width=w, distortion_model="plumb_bob", D=np.zeros(5),
                K=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]), R=np.eye(3).ravel(),
                P=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0.0]), binning_x=0, binning_y=0, roi=roi)
            tx, ty, tz, qx, qy, qz, qw = pose
            tr = g["geometry_msgs/msg/Transform"](translation=g["geometry_msgs/msg/Vector3"](x=tx, y=ty, z=tz),
                                                  rotation=g["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
            tf = g["tf2_msgs/msg/TFMessage"](transforms=[g["geometry_msgs/msg/TransformStamped"](
                header=_header(ts, t, "odom", True), child_frame_id=frame, transform=tr)])
            for topic, msg, dt in ((RGB, img, 0), (DEPTH, dep, 1), (RGB_INFO, info, 2), ("/tf", tf, 3)):
                writer.write(conns[topic], t + 1_000_000 + dt, ts.serialize_ros1(msg, conns[topic].msgtype))
    return stamps
