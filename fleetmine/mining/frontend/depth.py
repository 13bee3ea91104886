"""Depth for mining: OpenCV StereoSGBM on a rectified pair, sensor depth, organised point clouds.

Parameters follow research/tracking.md 4.2 (the KITTI-standard SGBM table) and CAMOT's point
cloud limits (2.1 step 2: NaN where Z <= 0.1 m or Z >= 60 m). Depth arrays are float32 metres,
(H, W), NaN where invalid; point clouds are (H, W, 3) float32 in the camera frame (x right,
y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import ContractError, MiningError
from fleetmine.core.frames import Image, RGBDFrame, StereoFrame

__all__ = ["BAYER_TO_RGB", "DepthConfig", "StereoDepth", "decode_pixels", "depth_from_rgbd", "fill_holes", "median_depth",
           "point_cloud", "to_grey"]

FloatImage = npt.NDArray[np.float32]


@dataclass(frozen=True, kw_only=True)
class DepthConfig:
    """StereoSGBM settings (tracking.md 4.2) and the valid depth range.

    ``num_disparities`` is for the full-resolution image; ``None`` picks it from the rig so that
    depths down to ``min_stereo_depth_m`` are matched (128 for KITTI: f b = 389 px m, 3 m), which
    keeps the unmatched left band narrow on smaller images. With ``half_resolution`` the pair is
    matched at half size with half the disparities and the disparity is scaled back up, which
    is several times faster at the price of disparity precision (benchmarks/mining_frontend.py).

    ``sensor_fill_px`` (RGB-D only; 0 = off) fills holes of sensor depth along image rows from the
    nearest valid pixel up to that many pixels away, while the colour stays within
    ``sensor_fill_colour`` (mean absolute RGB difference, 0-255) of that pixel's (``fill_holes``);
    before that ``sensor_median`` (0 = off, 3 or 5) median-filters the valid sensor depth
    (``median_depth``) against its random error and quantisation steps. ``sensor_border_px`` (RGB-D
    only; 0 = off) measures the band without any depth along each image edge, up to that many pixels
    (``border.sensor_border``), and extends the proposals that reach it into it (``border.extend_into_border``);
    ``sensor_min_width_px`` (RGB-D only; 0 = off) drops proposals narrower than that (at 640 px image
    width, ``border.drop_slivers``), and narrower than ``sensor_limit_width_px`` within ``sensor_limit_margin_m``
    of the frame's farthest valid depth (the sensor's range limit).
    """

    num_disparities: int | None = None
    min_stereo_depth_m: float = 3.0
    block_size: int = 5
    p1_factor: int = 8
    p2_factor: int = 32
    disp12_max_diff: int = 1
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    pre_filter_cap: int = 63
    mode: str = "3way"
    half_resolution: bool = False
    pad_left: bool = True
    min_depth_m: float = 0.1
    max_depth_m: float = 60.0
    sensor_fill_px: int = 0
    sensor_fill_colour: float = 12.0
    sensor_median: int = 0
    sensor_border_px: int = 0
    sensor_min_width_px: float = 0.0
    sensor_limit_width_px: float = 0.0
    sensor_limit_margin_m: float = 3.0

    def __post_init__(self) -> None:
        if self.num_disparities is not None and (self.num_disparities <= 0 or self.num_disparities % 16):
            raise MiningError(f"num_disparities must be a positive multiple of 16, got {self.num_disparities}.")
        if self.half_resolution and self.num_disparities is not None and self.num_disparities % 32:
            raise MiningError(
                f"half_resolution needs num_disparities to be a multiple of 32, got {self.num_disparities}.")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise MiningError(f"block_size must be a positive odd number, got {self.block_size}.")
        if self.mode not in _MODES:
            raise MiningError(f"SGBM mode {self.mode!r} is unknown; use one of {sorted(_MODES)}.")
        if self.min_stereo_depth_m <= 0:
            raise MiningError(f"min_stereo_depth_m must be positive, got {self.min_stereo_depth_m}.")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise MiningError(f"depth range [{self.min_depth_m}, {self.max_depth_m}] m is empty.")
        if self.sensor_median not in (0, 3, 5):
            raise MiningError(f"sensor_median must be 0 (off), 3 or 5, got {self.sensor_median}.")
        if self.sensor_limit_width_px < 0 or self.sensor_limit_margin_m < 0:
            raise MiningError(f"sensor_limit_width_px and sensor_limit_margin_m must be >= 0, got "
                              f"{self.sensor_limit_width_px} and {self.sensor_limit_margin_m}.")
        if self.sensor_border_px < 0 or self.sensor_min_width_px < 0:
            raise MiningError(f"sensor_border_px and sensor_min_width_px must be >= 0 (0 = off), got "
                              f"{self.sensor_border_px} and {self.sensor_min_width_px}.")
        if self.sensor_fill_px < 0 or self.sensor_fill_colour < 0:
            raise MiningError(f"sensor_fill_px and sensor_fill_colour must be >= 0, got {self.sensor_fill_px} "
                              f"and {self.sensor_fill_colour}.")


_MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
          "hh": cv2.STEREO_SGBM_MODE_HH, "hh4": cv2.STEREO_SGBM_MODE_HH4}


def to_grey(pixels: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """(H, W) uint8 grey from RGB (H, W, 3) or grey input."""
    if pixels.ndim == 2:
        return pixels
    return cv2.cvtColor(np.ascontiguousarray(pixels), cv2.COLOR_RGB2GRAY)


# Bayer encodings (ROS / foxglove names: the colour of the top-left 2x2 cell, row by row) -> OpenCV's
# demosaicing code of that pattern. RobotCar's Bumblebee XB3 writes GBRG (row 0: G B, row 1: R G).
BAYER_TO_RGB: dict[str, int] = {
    "bayer_gbrg8": cv2.COLOR_BayerGBRG2RGB, "bayer_rggb8": cv2.COLOR_BayerRGGB2RGB,
    "bayer_bggr8": cv2.COLOR_BayerBGGR2RGB, "bayer_grbg8": cv2.COLOR_BayerGRBG2RGB,
}


def decode_pixels(image: Image) -> npt.NDArray:
    """The pixels mining works on: ``Image.to_array``, with Bayer mosaics demosaiced to RGB.

    ``to_array`` returns a ``bayer_*`` image as its raw (H, W) mosaic; read as grey, the mosaic's
    2x2 colour pattern is a fine texture that SGBM matches and the classifier sees instead of the
    scene. Raises ContractError when the bytes do not decode."""
    pixels = image.to_array()
    code = BAYER_TO_RGB.get(image.encoding)
    if code is None:
        return pixels
    return cv2.cvtColor(np.ascontiguousarray(pixels), code)


class StereoDepth:
    """Dense depth from a rectified stereo pair with OpenCV StereoSGBM (grey images, C = 1)."""

    def __init__(self, config: DepthConfig | None = None) -> None:
        self.config = config or DepthConfig()
        self._matchers: dict[int, cv2.StereoSGBM] = {}
        self._tables: dict[float, FloatImage] = {}

    def num_disparities(self, focal_baseline: float | None) -> int:
        """Full-resolution disparity range: the configured one, or f b / min_stereo_depth_m rounded
        to a multiple of 16 (32 with half resolution), at least 32 and at most 256."""
        c = self.config
        if c.num_disparities is not None:
            return c.num_disparities
        if focal_baseline is None:
            return 128
        unit = 32 if c.half_resolution else 16
        return int(np.clip(unit * round(focal_baseline / c.min_stereo_depth_m / unit), 32, 256))

    def matcher(self, num_disparities: int) -> cv2.StereoSGBM:
        if num_disparities not in self._matchers:
            c = self.config
            disparities = num_disparities // 2 if c.half_resolution else num_disparities
            area = c.block_size * c.block_size
            self._matchers[num_disparities] = cv2.StereoSGBM.create(
                minDisparity=0, numDisparities=disparities, blockSize=c.block_size,
                P1=c.p1_factor * area, P2=c.p2_factor * area, disp12MaxDiff=c.disp12_max_diff,
                uniquenessRatio=c.uniqueness_ratio, speckleWindowSize=c.speckle_window_size,
                speckleRange=c.speckle_range, preFilterCap=c.pre_filter_cap, mode=_MODES[c.mode])
        return self._matchers[num_disparities]

    def disparity(self, left: npt.NDArray[np.uint8], right: npt.NDArray[np.uint8], *,
                  focal_baseline: float | None = None) -> FloatImage:
        """(H, W) float32 disparity in full-resolution pixels, NaN where unmatched."""
        h, w = left.shape[:2]
        return self._disparity_from_raw(self._raw(left, right, focal_baseline), (w, h))

    def _raw(self, left: npt.NDArray[np.uint8], right: npt.NDArray[np.uint8],
             focal_baseline: float | None) -> npt.NDArray[np.int16]:
        """SGBM's fixed-point (x16) disparity of the grey pair, at matching resolution."""
        grey_l, grey_r = to_grey(left), to_grey(right)
        if grey_l.shape != grey_r.shape:
            raise MiningError(f"stereo images differ in size: {grey_l.shape} vs {grey_r.shape}.")
        if self.config.half_resolution:
            h, w = grey_l.shape
            size = (w // 2, h // 2)
            grey_l = cv2.resize(grey_l, size, interpolation=cv2.INTER_AREA)
            grey_r = cv2.resize(grey_r, size, interpolation=cv2.INTER_AREA)
        ndisp = self.num_disparities(focal_baseline)
        pad = (ndisp // 2 if self.config.half_resolution else ndisp) if self.config.pad_left else 0
        if pad:  # SGBM leaves the first numDisparities columns unmatched; padding lets x >= d match
            grey_l = cv2.copyMakeBorder(grey_l, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
            grey_r = cv2.copyMakeBorder(grey_r, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        return self.matcher(ndisp).compute(grey_l, grey_r)[:, pad:]

    def _disparity_from_raw(self, raw: npt.NDArray[np.int16], size: tuple[int, int]) -> FloatImage:
        disp = raw.astype(np.float32) * (1.0 / 16.0)
        disp[raw <= 0] = np.nan
        if self.config.half_resolution:
            disp = cv2.resize(disp, size, interpolation=cv2.INTER_NEAREST) * 2.0
        return disp

    def depth_and_disparity(self, left: npt.NDArray[np.uint8], right: npt.NDArray[np.uint8], *,
                            focal_baseline: float, disparity: bool = True) -> tuple[FloatImage, FloatImage | None]:
        """(depth_m, disparity) as ``depth_from_disparity(disparity(...))`` gives them (the same
        values); without ``disparity`` (None returned) at full resolution the depth comes from a
        table over SGBM's 16-bit output, one pass instead of the float passes."""
        h, w = left.shape[:2]
        raw = self._raw(left, right, focal_baseline)
        if disparity or self.config.half_resolution:
            disp = self._disparity_from_raw(raw, (w, h))
            return self.depth_from_disparity(disp, focal_baseline), disp if disparity else None
        return self._depth_table(focal_baseline)[raw.view(np.uint16)], None

    def _depth_table(self, focal_baseline: float) -> FloatImage:
        """Depth of every 16-bit SGBM output value (indexed by its uint16 bit pattern), NaN where
        unmatched or out of range: the float32 arithmetic of ``depth_from_disparity``, tabulated."""
        key = float(focal_baseline)
        table = self._tables.get(key)
        if table is None:
            raw = np.arange(65536, dtype=np.uint16).view(np.int16)
            disp = raw.astype(np.float32) * (1.0 / 16.0)
            disp[raw <= 0] = np.nan
            table = self._tables[key] = self.depth_from_disparity(disp, focal_baseline)
        return table

    def compute(self, frame: StereoFrame) -> tuple[FloatImage, FloatImage]:
        """(depth_m, disparity) of a stereo frame, both float32 (H, W), NaN invalid."""
        try:
            left, right = decode_pixels(frame.left), decode_pixels(frame.right)
        except ContractError as err:
            raise MiningError(f"the stereo frame at {frame.log_time_ns} ns does not decode: {err}") from err
        disp = self.disparity(left, right, focal_baseline=frame.rig.focal_baseline)
        return self.depth_from_disparity(disp, frame.rig.focal_baseline), disp

    def depth_from_disparity(self, disparity: FloatImage, focal_baseline: float) -> FloatImage:
        """Z = f b / d, NaN outside [min_depth_m, max_depth_m]."""
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = (np.float32(focal_baseline) / disparity).astype(np.float32)
        return clip_depth(depth, self.config.min_depth_m, self.config.max_depth_m)


def clip_depth(depth: FloatImage, min_m: float, max_m: float) -> FloatImage:
    """NaN where depth is not finite or outside (min_m, max_m); returns ``depth`` (modified)."""
    with np.errstate(invalid="ignore"):
        depth[~((depth > min_m) & (depth < max_m))] = np.nan
    return depth


def depth_from_rgbd(frame: RGBDFrame, *, min_depth_m: float = 0.1, max_depth_m: float = 60.0) -> FloatImage:
    """Sensor depth of an RGB-D frame in metres, NaN where invalid or out of range."""
    try:
        depth = frame.depth_m()
    except ContractError as err:
        raise MiningError(f"the depth image at {frame.log_time_ns} ns does not decode: {err}") from err
    expected = (frame.calibration.height, frame.calibration.width)
    if depth.shape != expected:
        raise MiningError(f"depth image at {frame.log_time_ns} ns is {depth.shape[1]}x{depth.shape[0]} "
                          f"but the calibration says {expected[1]}x{expected[0]}.")
    return clip_depth(np.array(depth, dtype=np.float32), min_depth_m, max_depth_m)


def median_depth(depth_m: FloatImage, ksize: int) -> FloatImage:
    """Median of the valid depth in a ``ksize`` x ``ksize`` window (OpenCV on millimetres, so
    ksize 3 or 5); pixels whose window is mostly holes keep their own value, holes stay holes.
    (H, W) float32 metres, NaN invalid; returns a new array (``depth_m`` itself when ksize is 0)."""
    if ksize == 0:
        return depth_m
    valid = np.isfinite(depth_m)
    mm = np.zeros(depth_m.shape, np.uint16)
    mm[valid] = np.clip(np.round(depth_m[valid] * 1000.0), 1, 65535).astype(np.uint16)
    med = cv2.medianBlur(mm, ksize).astype(np.float32) * np.float32(1e-3)
    out = np.where(valid & (med > 0), med, depth_m).astype(np.float32)
    return out


def fill_holes(depth_m: FloatImage, image: npt.NDArray[np.uint8], *, max_px: int, colour_tol: float) -> FloatImage:
    """Sensor depth with its short holes filled along rows (structured-light RGB-D: projector
    shadows, dropped edges and the registered image's border band, where the colour image still sees).

    A run of invalid pixels in a row is filled only when it is at most ``max_px`` long between two
    valid pixels or between a valid pixel and the image edge (longer runs are space beyond the
    sensor's range or surfaces it cannot see, and stay empty). Each of its pixels takes the depth of
    the run's left or right valid neighbour when every pixel from that neighbour to it stays within
    ``colour_tol`` (mean absolute RGB difference of the 3x3-smoothed colour, 0-255) of the
    neighbour's colour; where both sides qualify the smaller colour difference wins. (H, W) float32
    metres, NaN where invalid; ``image`` (H, W, 3) or (H, W) uint8. Returns a new array."""
    if max_px <= 0:
        return depth_m
    colour = cv2.blur(np.ascontiguousarray(image), (3, 3)).astype(np.float32)
    if colour.ndim == 2:
        colour = colour[..., None]
    valid = np.isfinite(depth_m)
    w = depth_m.shape[1]
    cols = np.arange(w)[None, :]
    left = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]
    short = ~valid & (right - left - 1 <= max_px) & ((left >= 0) | (right < w))
    rows, cols = np.nonzero(short)  # only the short runs' pixels are looked at (a few % of the image)
    out = depth_m.copy()
    if rows.size == 0:
        return out
    best_depth = np.full(rows.size, np.nan, np.float32)
    best_diff = np.full(rows.size, np.inf, np.float32)
    for source, step in ((left, 1), (right, -1)):
        depth, diff = _fill_from(depth_m, colour, short, rows, cols, source[rows, cols], step, colour_tol)
        take = diff < best_diff
        best_depth[take], best_diff[take] = depth[take], diff[take]
    out[rows, cols] = best_depth
    return out


def _fill_from(depth: FloatImage, colour: npt.NDArray[np.float32], short: npt.NDArray[np.bool_],
               rows: npt.NDArray[np.intp], cols: npt.NDArray[np.intp], src: npt.NDArray[np.intp], step: int,
               colour_tol: float) -> tuple[FloatImage, npt.NDArray[np.float32]]:
    """For the short-run pixels (``rows``, ``cols``): (the source pixel's depth, colour difference to
    it) where the pixel passes from ``src`` (its valid neighbour on the left, step 1, or right, step
    -1; -1 / W: none), NaN / inf where not."""
    w = depth.shape[1]
    has = (src >= 0) & (src < w)
    s = np.clip(src, 0, w - 1)
    diff = np.abs(colour[rows, cols] - colour[rows, s]).mean(axis=-1)
    fail = np.zeros(short.shape, bool)
    fail[rows, cols] = has & (diff > colour_tol)
    # passes only if no pixel between the source and it failed: failures counted along the row
    fails = np.cumsum(fail[:, ::step], axis=1, dtype=np.int32)[:, ::step]
    ok = has & ~fail[rows, cols] & (fails[rows, cols] == fails[rows, s])
    return (np.where(ok, depth[rows, s], np.float32(np.nan)).astype(np.float32),
            np.where(ok, diff, np.inf).astype(np.float32))


def point_cloud(depth_m: FloatImage, calibration: CameraCalibration) -> npt.NDArray[np.float32]:
    """(H, W, 3) float32 organised cloud: X = (u - cx) Z / fx, Y = (v - cy) Z / fy; NaN where Z is."""
    h, w = depth_m.shape
    u = (np.arange(w, dtype=np.float32) - np.float32(calibration.cx)) / np.float32(calibration.fx)
    v = (np.arange(h, dtype=np.float32) - np.float32(calibration.cy)) / np.float32(calibration.fy)
    cloud = np.empty((h, w, 3), np.float32)
    cloud[..., 0] = depth_m * u[None, :]
    cloud[..., 1] = depth_m * v[:, None]
    cloud[..., 2] = depth_m
    return cloud
