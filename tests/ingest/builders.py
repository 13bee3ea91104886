"""Small source trees built in code for the ingest tests (KITTI, RobotCar, EuRoC, ROS bags).

Each builder writes the exact on-disk layout of its format with tiny images, so tests are fast
and bad-input variants are a keyword away. The big seeded drives come from ``fleetmine.samples``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fleetmine.core.time import format_iso_ns

T0_NS = 1_317_042_145_961_661_696  # 2011-09-26 13:02:25.961661696 UTC
PERIOD_NS = 103_000_017

# The real 2011_09_26 P_rect lines (rounded as in the file), scaled down to the tiny image size.
P_RECT = {
    "00": (721.5377, 0.0, 609.5593, 0.0),
    "01": (721.5377, 0.0, 609.5593, -387.5744),
    "02": (721.5377, 0.0, 609.5593, 44.85728),
    "03": (721.5377, 0.0, 609.5593, -339.5242),
}


def png_bytes(rng: np.random.Generator, width: int, height: int, channels: int) -> bytes:
    shape = (height, width) if channels == 1 else (height, width, channels)
    ok, buf = cv2.imencode(".png", rng.integers(0, 255, shape, dtype=np.uint8))
    assert ok
    return buf.tobytes()


def _fmt(values: Sequence[float]) -> str:
    return " ".join(f"{v:e}" for v in values)


def kitti_calib_text(width: int, height: int, *, cams: Sequence[str] = ("00", "01", "02", "03")) -> str:
    lines = ["calib_time: 09-Jan-2012 13:57:47", "corner_dist: 9.950000e-02"]
    for n in cams:
        fx, _, cx, tx = P_RECT[n]
        lines += [
            f"S_{n}: {_fmt([width + 8, height + 4])}",
            f"K_{n}: {_fmt([fx, 0, cx, 0, fx, 172.854, 0, 0, 1])}",
            f"D_{n}: {_fmt([-0.37, 0.2, 0.002, 0.001, -0.07])}",
            f"R_{n}: {_fmt(np.eye(3).ravel())}",
            f"T_{n}: {_fmt([tx / -fx if tx else 0.0, 0, 0])}",
            f"S_rect_{n}: {_fmt([width, height])}",
            f"R_rect_{n}: {_fmt(np.eye(3).ravel())}",
            f"P_rect_{n}: {_fmt([fx, 0, cx, tx, 0, fx, 172.854, 0, 0, 0, 1, 0])}",
        ]
    return "\n".join(lines) + "\n"


VELO_TO_CAM = ("calib_time: 15-Mar-2012 11:37:16\n"
               "R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 "
               "9.998621e-01 7.523790e-03 1.480755e-02\n"
               "T: -4.069766e-03 -7.631618e-02 -2.717806e-01\n"
               "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n")
IMU_TO_VELO = ("calib_time: 25-May-2012 16:47:16\n"
               "R: 9.999976e-01 7.553071e-04 -2.035826e-03 -7.854027e-04 9.998898e-01 -1.482298e-02 "
               "2.024406e-03 1.482454e-02 9.998881e-01\n"
               "T: -8.086759e-01 3.195559e-01 -7.997231e-01\n")


def oxts_line(i: int) -> str:
    lat, lon = 49.015003823272 + 1e-5 * i, 8.4342971002335 + 1e-5 * i
    values = [lat, lon, 116.43, 0.035752, 0.00903, -2.6087] + [0.1] * 17 + [0.0277, 0.0127]
    return " ".join(f"{v:.12g}" for v in values) + " 4 11 6 6 6\n"


@dataclass(frozen=True, kw_only=True)
class KittiTree:
    base: Path
    drive: Path
    times: dict[str, list[int]]   # folder -> ns per frame (as written, before blanking)
    images: dict[str, list[bytes]]


def write_kitti(base: Path, *, frames: int = 4, cams: Sequence[str] = ("image_02", "image_03"),
                size: tuple[int, int] = (48, 16), oxts: bool = True, velodyne: bool = True,
                blank: Sequence[int] = (), missing: Sequence[int] = (), seed: int = 0,
                variant: str = "sync") -> KittiTree:
    """A KITTI Raw drive ``base/2011_09_26/2011_09_26_drive_0001_<variant>`` (+ the day's calibration)."""
    rng = np.random.default_rng(seed)
    day = base / "2011_09_26"
    drive = day / f"2011_09_26_drive_0001_{variant}"
    day.mkdir(parents=True, exist_ok=True)
    w, h = size
    (day / "calib_cam_to_cam.txt").write_text(kitti_calib_text(w, h))
    (day / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    (day / "calib_imu_to_velo.txt").write_text(IMU_TO_VELO)
    times: dict[str, list[int]] = {}
    images: dict[str, list[bytes]] = {}
    folders = [*cams, *(["oxts"] if oxts else []), *(["velodyne_points"] if velodyne else [])]
    for k, folder in enumerate(folders):
        (drive / folder / "data").mkdir(parents=True, exist_ok=True)
        times[folder] = [T0_NS + i * PERIOD_NS + k * 481_280 for i in range(frames)]
        lines = ["" if i in blank else format_iso_ns(t) for i, t in enumerate(times[folder])]
        (drive / folder / "timestamps.txt").write_text("\n".join(lines) + "\n")
        for i in range(frames):
            if i in missing:
                continue
            stem = drive / folder / "data" / f"{i:010d}"
            if folder == "oxts":
                stem.with_suffix(".txt").write_text(oxts_line(i))
            elif folder == "velodyne_points":
                stem.with_suffix(".bin").write_bytes(rng.normal(size=(50, 4)).astype("<f4").tobytes())
            else:
                # _extract images have the raw size S_xx (the calibration text writes S = S_rect + (8, 4))
                iw, ih = (w + 8, h + 4) if variant == "extract" else (w, h)
                data = png_bytes(rng, iw, ih, 1 if folder in ("image_00", "image_01") else 3)
                images.setdefault(folder, []).append(data)
                stem.with_suffix(".png").write_bytes(data)
    if oxts:
        (drive / "oxts" / "dataformat.txt").write_text("lat:   latitude of the oxts-unit (deg)\n")
    return KittiTree(base=base, drive=drive, times=times, images=images)


# -- Oxford RobotCar -------------------------------------------------------------------------
RC_T0_US = 1418381798076682


def smooth_rgb(width: int, height: int, seed: int = 0) -> np.ndarray:
    """A smooth colour image (demosaicing is accurate on it), (H, W, 3) uint8 RGB."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    channels = [127 + 100 * np.sin(x / rng.uniform(6, 12) + rng.uniform(0, 6)) * np.cos(y / rng.uniform(6, 12))
                for _ in range(3)]
    return np.clip(np.stack(channels, axis=-1), 0, 255).astype(np.uint8)


def mosaic_gbrg(rgb: np.ndarray) -> np.ndarray:
    """The GBRG Bayer mosaic of an RGB image: row 0 = G B G B ..., row 1 = R G R G ..."""
    out = np.empty(rgb.shape[:2], np.uint8)
    out[0::2, 0::2] = rgb[0::2, 0::2, 1]
    out[0::2, 1::2] = rgb[0::2, 1::2, 2]
    out[1::2, 0::2] = rgb[1::2, 0::2, 0]
    out[1::2, 1::2] = rgb[1::2, 1::2, 1]
    return out


@dataclass(frozen=True, kw_only=True)
class RobotCarTree:
    session: Path
    times_ns: list[int]
    truth: dict[str, list[np.ndarray]]  # folder -> RGB images before mosaicing


def write_robotcar(base: Path, *, frames: int = 3, size: tuple[int, int] = (1280, 960),
                   folders: Sequence[str] = ("left", "centre", "right"), missing: Sequence[tuple[str, int]] = (),
                   seed: int = 0) -> RobotCarTree:
    """A session ``base/2014-12-09-13-21-02`` with stereo.timestamps and Bayer GBRG PNGs."""
    session = base / "2014-12-09-13-21-02"
    w, h = size
    times_us = [RC_T0_US + i * 62_500 for i in range(frames)]
    session.mkdir(parents=True)
    (session / "stereo.timestamps").write_text("".join(f"{t} {1 + i // 2}\n" for i, t in enumerate(times_us)))
    truth: dict[str, list[np.ndarray]] = {}
    for k, folder in enumerate(folders):
        (session / "stereo" / folder).mkdir(parents=True)
        for i, t in enumerate(times_us):
            rgb = smooth_rgb(w, h, seed + 31 * k + i)
            truth.setdefault(folder, []).append(rgb)
            if (folder, i) in missing:
                continue
            ok, buf = cv2.imencode(".png", mosaic_gbrg(rgb))
            assert ok
            (session / "stereo" / folder / f"{t}.png").write_bytes(buf.tobytes())
    return RobotCarTree(session=session, times_ns=[t * 1000 for t in times_us], truth=truth)


# -- EuRoC / ASL -----------------------------------------------------------------------------
EUROC_T0_NS = 1403715273262142976
SENSOR_YAML = """%YAML:1.0
sensor_type: camera
comment: VI-Sensor {name}
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, {tx}, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
rate_hz: 20
resolution: [{w}, {h}]
camera_model: pinhole
intrinsics: [40.0, 40.0, {cx}, {cy}] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.28, 0.07, 0.0002, 0.00002]
"""
IMU_YAML = """%YAML:1.0
sensor_type: imu
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
rate_hz: 200
"""


def write_euroc(base: Path, *, frames: int = 3, size: tuple[int, int] = (40, 30), missing: Sequence[int] = (),
                imu: bool = True, seed: int = 0) -> Path:
    """An ASL folder ``base/mav0`` with cam0, cam1 (11 cm baseline) and optionally imu0."""
    rng = np.random.default_rng(seed)
    mav0 = base / "mav0"
    w, h = size
    for k, folder in enumerate(("cam0", "cam1")):
        (mav0 / folder / "data").mkdir(parents=True)
        (mav0 / folder / "sensor.yaml").write_text(
            SENSOR_YAML.format(name=folder, tx=0.11 * k, w=w, h=h, cx=w / 2, cy=h / 2))
        rows = ["#timestamp [ns],filename"]
        for i in range(frames):
            t = EUROC_T0_NS + i * 50_000_000
            rows.append(f"{t},{t}.png")
            if i not in missing:
                (mav0 / folder / "data" / f"{t}.png").write_bytes(png_bytes(rng, w, h, 1))
        (mav0 / folder / "data.csv").write_text("\r\n".join(rows) + "\r\n")
    if imu:
        (mav0 / "imu0").mkdir()
        (mav0 / "imu0" / "sensor.yaml").write_text(IMU_YAML)
        (mav0 / "imu0" / "data.csv").write_text(
            "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y,w_RS_S_z,a_RS_S_x [m s^-2],a_RS_S_y,a_RS_S_z\n"
            + "".join(f"{EUROC_T0_NS + i * 5_000_000},0.1,0.2,0.3,9.8,0,0\n" for i in range(frames * 10)))
    return mav0
