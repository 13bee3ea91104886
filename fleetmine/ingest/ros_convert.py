"""Deserialised ROS messages (ROS1 or ROS2, as rosbags returns them) -> contract messages.

Times: images, depth, calibration and GPS use the header stamp (sensor time; the bag's receive
time when the stamp is zero) as log time and the receive time as publish time, so a colour image
and its registered depth image share a log time. ``/tf`` messages carry several stamps and use
the receive time as log time; each transform keeps its own stamp.

compressedDepth (image_transport_plugins ``compressed_depth_image_transport/codec.cpp``):
``format`` is ``"16UC1; compressedDepth[ png]"`` or ``"32FC1; compressedDepth[ png]"``; ``data`` is a
12-byte ``ConfigHeader {int32 format; float depthParam[2]}`` followed by a PNG. 16UC1 PNGs hold
millimetres; 32FC1 PNGs hold quantised inverse depth ``v``, decoded as ``A / (v - B)``, 0 -> NaN.
"""

from __future__ import annotations

import struct
from typing import Any

import cv2
import numpy as np

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.contract import calibration_topic, depth_topic, image_topic
from fleetmine.core.errors import ContractError, IngestError
from fleetmine.core.frames import RAW_ENCODINGS
from fleetmine.core.geometry import Transform
from fleetmine.core.time import from_sec_nsec

__all__ = [
    "DecodeSkip",
    "calibration_from_info",
    "compressed_image",
    "decode_compressed_depth",
    "frame_id",
    "raw_image",
    "stamp_ns",
    "topics_for",
    "transforms_from_tf",
]

_CONFIG_HEADER = struct.Struct("<iff")
_PNG = b"\x89PNG\r\n\x1a\n"


class DecodeSkip(Exception):  # noqa: N818 - a signal, not an error: the caller counts a skip
    """This message cannot be converted but the recording can go on.

    ``reason`` is the short key counted in the summary, the message the full explanation.
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def _get(msg: Any, *names: str) -> Any:
    """A field by its ROS2 (lowercase) or ROS1 (uppercase) name."""
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise AttributeError(names[0])


def stamp_ns(msg: Any, fallback_ns: int) -> int:
    """The header stamp in ns (ROS1 ``secs/nsecs`` or ROS2 ``sec/nanosec``), else ``fallback_ns``."""
    header = getattr(msg, "header", None)
    if header is None:
        return fallback_ns
    stamp = header.stamp
    sec = _get(stamp, "sec", "secs")
    nsec = _get(stamp, "nanosec", "nsecs")
    t = from_sec_nsec(int(sec), int(nsec))
    return t if t > 0 else fallback_ns


def frame_id(msg: Any, default: str) -> str:
    header = getattr(msg, "header", None)
    return (header.frame_id if header is not None else "") or default


def _jpeg_or_png(fmt: str, data: bytes) -> str:
    lowered = fmt.lower()
    if data[:8] == _PNG:
        return "png"
    if data[:2] == b"\xff\xd8":
        return "jpeg"
    if "jpeg" in lowered or "jpg" in lowered or "png" in lowered:
        raise DecodeSkip("corrupt image", f"its {fmt!r} data does not start with a JPEG or PNG signature (corrupt)")
    raise IngestError(f"compressed image format {fmt!r} is neither JPEG nor PNG; fleetmine cannot pass it through")


def compressed_image(msg: Any, camera: str, log_time_ns: int):  # -> foxglove CompressedImage
    """A foxglove.CompressedImage with the JPEG/PNG bytes untouched."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    data = bytes(msg.data)
    out = CompressedImage(frame_id=frame_id(msg, camera), data=data, format=_jpeg_or_png(msg.format, data))
    out.timestamp.FromNanoseconds(log_time_ns)
    return out


def _raw(camera_frame: str, log_time_ns: int, width: int, height: int, encoding: str, step: int, data: bytes):
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    out = RawImage(frame_id=camera_frame, width=width, height=height, encoding=encoding, step=step, data=data)
    out.timestamp.FromNanoseconds(log_time_ns)
    return out


def decode_compressed_depth(msg: Any, camera: str, log_time_ns: int):  # -> foxglove RawImage
    """compressedDepth -> RawImage 16UC1 (mm) or 32FC1 (m, NaN invalid)."""
    fmt = msg.format
    data = bytes(msg.data)
    if "rvl" in fmt.lower():
        raise IngestError(f"compressedDepth format {fmt!r} (RVL) is not supported; only the PNG variant is")
    depth_type = fmt.split(";", 1)[0].strip()
    if depth_type not in ("16UC1", "32FC1"):
        raise IngestError(f"compressedDepth format {fmt!r} has depth type {depth_type!r}, not 16UC1 or 32FC1")
    header = data[:_CONFIG_HEADER.size] if data[:8] != _PNG else b""
    png = data[len(header):]
    pixels = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED) if png[:8] == _PNG else None
    if pixels is None or pixels.ndim != 2 or pixels.dtype != np.uint16:
        raise DecodeSkip("corrupt depth", "its compressedDepth payload is not a 12-byte header plus a 16-bit PNG (corrupt)")
    h, w = pixels.shape
    if depth_type == "16UC1":
        return _raw(frame_id(msg, camera), log_time_ns, w, h, "16UC1", 2 * w, pixels.astype("<u2").tobytes())
    if len(header) != _CONFIG_HEADER.size:
        raise DecodeSkip("corrupt depth", "its 32FC1 compressedDepth payload lacks the 12-byte quantisation header")
    _, quant_a, quant_b = _CONFIG_HEADER.unpack(header)
    v = pixels.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        metres = np.where(pixels == 0, np.nan, quant_a / (v - quant_b)).astype("<f4")
    return _raw(frame_id(msg, camera), log_time_ns, w, h, "32FC1", 4 * w, metres.tobytes())


def raw_image(msg: Any, camera: str, log_time_ns: int, *, depth: bool):  # -> foxglove RawImage
    """sensor_msgs/Image -> RawImage (little-endian; big-endian multi-byte data is byte-swapped)."""
    encoding = msg.encoding
    if encoding not in RAW_ENCODINGS:
        raise IngestError(f"image encoding {encoding!r} is not one fleetmine converts ({', '.join(sorted(RAW_ENCODINGS))})")
    if depth and encoding not in ("16UC1", "32FC1", "mono16"):
        raise IngestError(f"depth image encoding {encoding!r} is not 16UC1 or 32FC1")
    dtype, channels = RAW_ENCODINGS[encoding]
    width, height, step = int(msg.width), int(msg.height), int(msg.step)
    data = bytes(msg.data)
    itemsize = np.dtype(dtype).itemsize
    if step < width * channels * itemsize or len(data) < step * height:
        raise DecodeSkip("truncated image", f"its {width}x{height} {encoding} data has {len(data)} bytes for step {step} (truncated)")
    if int(getattr(msg, "is_bigendian", 0)) and itemsize > 1:
        rows = np.frombuffer(data, np.uint8, count=step * height).reshape(height, step)[:, :width * channels * itemsize]
        data = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(">")).astype(dtype).tobytes()
        step = width * channels * itemsize
    out_encoding = "16UC1" if encoding == "mono16" and depth else encoding
    return _raw(frame_id(msg, camera), log_time_ns, width, height, out_encoding, step, data)


def calibration_from_info(msg: Any, camera: str) -> CameraCalibration:
    """sensor_msgs/CameraInfo -> CameraCalibration (K, D, R, P, distortion model, size)."""
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise DecodeSkip("camera_info without size", f"its camera_info has no image size ({width}x{height})")
    try:
        k, p, r, d = (np.asarray(_get(msg, n.lower(), n), dtype=np.float64) for n in ("K", "P", "R", "D"))
        return CameraCalibration(frame_id=frame_id(msg, camera), width=width, height=height, K=k, P=p, R=r, D=d,
                                 distortion_model=msg.distortion_model or "plumb_bob")
    except ContractError as err:
        raise DecodeSkip("incomplete camera_info", f"its camera_info is incomplete: {err}") from err


def transforms_from_tf(msg: Any, fallback_ns: int) -> list[Transform]:
    """tf2_msgs/TFMessage -> Transforms (parent = header.frame_id, child = child_frame_id)."""
    out = []
    for ts in msg.transforms:
        tr, rot = ts.transform.translation, ts.transform.rotation
        q = np.array([rot.x, rot.y, rot.z, rot.w], dtype=np.float64)
        if not np.all(np.isfinite(q)) or np.linalg.norm(q) == 0:
            raise DecodeSkip("invalid transform", f"its transform {ts.header.frame_id!r} -> {ts.child_frame_id!r} has an invalid rotation")
        out.append(Transform(parent=ts.header.frame_id.lstrip("/"), child=ts.child_frame_id.lstrip("/"),
                             timestamp_ns=stamp_ns(ts, fallback_ns), translation=np.array([tr.x, tr.y, tr.z]),
                             rotation=q / np.linalg.norm(q)))
    return out


def topics_for(kind: str, camera: str) -> str:
    """The contract topic of a converted stream."""
    return {"image": image_topic, "depth": depth_topic, "calibration": calibration_topic}[kind](camera)
