"""Frame types that cross stage boundaries: images, stereo pairs and RGB-D frames.

Pixel arrays are (H, W) for single-channel and (H, W, 3) RGB for colour, row-major. Depth arrays
from ``RGBDFrame.depth_m`` are float32 metres with NaN where invalid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration, StereoRig
from fleetmine.core.errors import ContractError
from fleetmine.core.imagesize import MAX_PIXELS, claimed_size

__all__ = ["COMPRESSED_FORMATS", "RAW_ENCODINGS", "Image", "RGBDFrame", "StereoFrame"]

COMPRESSED_FORMATS = frozenset({"png", "jpeg", "webp", "avif"})
# encoding -> (numpy dtype, channels)
RAW_ENCODINGS: dict[str, tuple[str, int]] = {
    "mono8": ("u1", 1), "8UC1": ("u1", 1), "rgb8": ("u1", 3), "bgr8": ("u1", 3), "8UC3": ("u1", 3),
    "rgba8": ("u1", 4), "bgra8": ("u1", 4), "mono16": ("<u2", 1), "16UC1": ("<u2", 1),
    "32FC1": ("<f4", 1), "bayer_gbrg8": ("u1", 1), "bayer_rggb8": ("u1", 1),
    "bayer_bggr8": ("u1", 1), "bayer_grbg8": ("u1", 1),
}


@dataclass(frozen=True, kw_only=True, eq=False)
class Image:
    """One image message: compressed bytes (png/jpeg) or raw pixels with their encoding.

    Attributes:
        camera: camera name; the image lives on topic ``/<camera>/image`` (or ``/depth``).
        log_time_ns: sensor time, int ns UTC.
        frame_id: optical frame of the camera.
        encoding: ``png``/``jpeg`` for compressed data, else a raw encoding of RAW_ENCODINGS.
        data: the compressed file bytes or the raw row-major pixel bytes.
        width, height, step: raw images only (0 for compressed).
    """

    camera: str
    log_time_ns: int
    frame_id: str
    encoding: str
    data: bytes
    width: int = 0
    height: int = 0
    step: int = 0

    @property
    def compressed(self) -> bool:
        return self.encoding in COMPRESSED_FORMATS

    @classmethod
    def from_array(cls, array: npt.NDArray, *, camera: str, log_time_ns: int, encoding: str,
                   frame_id: str | None = None) -> Image:
        """Wrap a numpy array as a raw image (``encoding`` from RAW_ENCODINGS) or encode it
        losslessly when ``encoding`` is ``png`` (RGB arrays are stored as RGB PNG)."""
        frame_id = frame_id or camera
        if encoding == "png":
            import cv2

            pixels = array[..., ::-1] if array.ndim == 3 else array
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(pixels), [cv2.IMWRITE_PNG_COMPRESSION, 1])
            if not ok:
                raise ContractError(f"could not PNG-encode an array of shape {array.shape} for {camera!r}")
            return cls(camera=camera, log_time_ns=log_time_ns, frame_id=frame_id, encoding="png", data=buf.tobytes())
        if encoding not in RAW_ENCODINGS:
            raise ContractError(f"unknown image encoding {encoding!r} for camera {camera!r}")
        dtype, channels = RAW_ENCODINGS[encoding]
        arr = np.ascontiguousarray(array, dtype=np.dtype(dtype))
        if (arr.ndim == 2 and channels != 1) or (arr.ndim == 3 and arr.shape[2] != channels) or arr.ndim not in (2, 3):
            raise ContractError(f"array of shape {array.shape} does not match encoding {encoding!r}")
        h, w = arr.shape[:2]
        return cls(camera=camera, log_time_ns=log_time_ns, frame_id=frame_id, encoding=encoding,
                   data=arr.tobytes(), width=w, height=h, step=w * channels * arr.dtype.itemsize)

    def to_array(self) -> npt.NDArray:
        """Decode to pixels: RGB (H, W, 3) uint8 for colour, (H, W) for one channel.

        Raw ``bgr8`` is returned as RGB too; Bayer encodings are returned undemosaiced (H, W).
        Raises ContractError when the bytes do not decode.
        """
        if self.compressed:
            import cv2

            if not self.data:
                raise ContractError(f"{self.encoding} image of {self.camera!r} at {self.log_time_ns} holds no bytes")
            size = claimed_size(bytes(self.data[:65536]))
            if size is not None and size[0] * size[1] > MAX_PIXELS:
                raise ContractError(f"{self.encoding} image of {self.camera!r} at {self.log_time_ns} claims "
                                    f"{size[0]}x{size[1]} pixels, more than {MAX_PIXELS}: a damaged header?")
            try:
                decoded = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_UNCHANGED)
            except cv2.error as err:  # empty bytes fail an assertion instead of returning None
                raise ContractError(f"{self.encoding} image of {self.camera!r} at {self.log_time_ns} does not "
                                    f"decode: {str(err).strip().splitlines()[-1]}") from err
            if decoded is None:
                raise ContractError(f"{self.encoding} image of {self.camera!r} at {self.log_time_ns} does not decode")
            if decoded.ndim == 3:
                code = cv2.COLOR_BGRA2RGB if decoded.shape[2] == 4 else cv2.COLOR_BGR2RGB
                decoded = cv2.cvtColor(decoded, code)
            return decoded
        if self.encoding not in RAW_ENCODINGS:
            raise ContractError(f"unknown image encoding {self.encoding!r} for camera {self.camera!r}")
        dtype, channels = RAW_ENCODINGS[self.encoding]
        itemsize = np.dtype(dtype).itemsize
        row = self.width * channels * itemsize
        step = self.step or row
        if step < row or len(self.data) < step * self.height:
            raise ContractError(
                f"raw {self.encoding} image of {self.camera!r} at {self.log_time_ns} has {len(self.data)} bytes, "
                f"{step * self.height} expected for {self.width}x{self.height}")
        rows = np.frombuffer(self.data, np.uint8, count=step * self.height).reshape(self.height, step)[:, :row]
        pixels = np.ascontiguousarray(rows).view(np.dtype(dtype)).reshape(self.height, self.width, channels)
        if self.encoding in ("bgr8", "bgra8"):
            pixels = pixels[..., 2::-1]
        return pixels[..., 0] if channels == 1 else pixels


@dataclass(frozen=True, kw_only=True, eq=False)
class StereoFrame:
    """A rectified stereo pair taken at one time."""

    log_time_ns: int
    left: Image
    right: Image
    rig: StereoRig


@dataclass(frozen=True, kw_only=True, eq=False)
class RGBDFrame:
    """A colour image with a registered depth image (16UC1 mm, 0 invalid; or 32FC1 m, NaN invalid)."""

    log_time_ns: int
    color: Image
    depth: Image
    calibration: CameraCalibration

    def depth_m(self) -> npt.NDArray[np.float32]:
        """Depth in metres as float32 (H, W), NaN where invalid."""
        raw = self.depth.to_array()
        if self.depth.encoding in ("16UC1", "mono16"):
            out = raw.astype(np.float32) / 1000.0
            out[raw == 0] = np.nan
            return out
        if self.depth.encoding == "32FC1":
            out = raw.astype(np.float32, copy=True)
            out[~np.isfinite(out) | (out <= 0)] = np.nan
            return out
        raise ContractError(f"depth of {self.depth.camera!r} has unsupported encoding {self.depth.encoding!r}")
