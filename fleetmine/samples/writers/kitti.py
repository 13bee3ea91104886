"""The KITTI Raw synced+rectified tree of a synthetic KITTI drive (research/ingest.md 1.1).

    <base>/<date>/calib_cam_to_cam.txt  calib_velo_to_cam.txt  calib_imu_to_velo.txt
    <base>/<date>/<date>_drive_NNNN_sync/
        image_00/ image_01/   grey left / right, data/%010d.png + timestamps.txt
        image_02/ image_03/   colour left / right
        oxts/                 timestamps.txt, dataformat.txt, data/%010d.txt (30 values)
        velodyne_points/      optional: timestamps{,_start,_end}.txt, data/%010d.bin (N x 4 float32)

The synthetic rig has the colour and grey cameras at the same place (P_rect_02 = P_rect_00,
P_rect_03 = P_rect_01) and R_rect = I. OXTS poses follow the ego motion exactly when read with
pykitti's Mercator convention; the IMU and Velodyne extrinsics are KITTI-like constants.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.core import SamplesError
from fleetmine.samples.drive import Drive, SyntheticFrame
from fleetmine.samples.writers.common import AtomicDir, grey

__all__ = ["KittiRawSink", "R_VELO_TO_CAM", "T_IMU_TO_VELO", "T_VELO_TO_CAM", "oxts_record", "write_kitti_raw"]

F64 = npt.NDArray[np.float64]
EARTH_RADIUS = 6378137.0
LAT0, LON0, ALT0 = 49.011213, 8.416344, 112.0
R_VELO_TO_CAM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
T_VELO_TO_CAM = np.array([0.0, -0.0763, -0.2718])
R_IMU_TO_VELO = np.eye(3)
T_IMU_TO_VELO = np.array([-0.8087, 0.3196, -0.7997])
DATAFORMAT = """lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi
pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2
yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
ay:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
"""


def _e(values: npt.ArrayLike) -> str:
    return " ".join(f"{v + 0.0:e}" for v in np.asarray(values, dtype=np.float64).reshape(-1))  # + 0.0: no "-0"


def _homogeneous(rot: F64, trans: F64) -> F64:
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = trans
    return m


def cam_to_imu() -> F64:
    """T_cam0_imu: IMU points -> camera 0 points."""
    return _homogeneous(R_VELO_TO_CAM, T_VELO_TO_CAM) @ _homogeneous(R_IMU_TO_VELO, T_IMU_TO_VELO)


def _mercator_scale() -> float:
    return float(np.cos(np.radians(LAT0)))


def world_to_mercator(heading: float) -> F64:
    """T_merc_world: synthetic world (x right, y down, z forward) -> pykitti Mercator/ENU metres."""
    c, s = np.cos(heading), np.sin(heading)
    rot = np.column_stack([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])
    scale = _mercator_scale()
    origin = [scale * np.radians(LON0) * EARTH_RADIUS,
              scale * EARTH_RADIUS * np.log(np.tan(np.radians(90.0 + LAT0) / 2)), ALT0]
    return _homogeneous(rot, np.asarray(origin))


def oxts_record(drive: Drive, index: int, heading: float) -> list[float]:
    """The 30 OXTS values of frame ``index`` (pykitti order)."""
    t = drive.time_s(index)
    t_merc_world = world_to_mercator(heading)
    t_cam_imu = cam_to_imu()
    pose = t_merc_world @ drive.ego.pose(t) @ t_cam_imu
    rot, pos = pose[:3, :3], pose[:3, 3]
    scale = _mercator_scale()
    lon = np.degrees(pos[0] / (scale * EARTH_RADIUS))
    lat = 2 * np.degrees(np.arctan(np.exp(pos[1] / (scale * EARTH_RADIUS)))) - 90.0
    roll, pitch, yaw = np.arctan2(rot[2, 1], rot[2, 2]), -np.arcsin(np.clip(rot[2, 0], -1, 1)), np.arctan2(rot[1, 0], rot[0, 0])
    r_mw = t_merc_world[:3, :3]
    v_enu = r_mw @ drive.ego.velocity(t)
    a_enu = r_mw @ drive.ego.acceleration(t) + np.array([0.0, 0.0, 9.80665])
    v_body, a_body = rot.T @ v_enu, rot.T @ a_enu
    w_body = rot.T @ np.array([0.0, 0.0, -drive.ego.yaw_rate(t)])
    return [lat, lon, pos[2], roll, pitch, yaw, v_enu[1], v_enu[0], *v_body, *a_body, *a_body, *w_body, *w_body,
            0.1, 0.05, 4, 11, 6, 6, 6]


def _oxts_line(values: list[float]) -> str:
    floats = " ".join(f"{v + 0.0:.12g}" for v in values[:25])
    return floats + " " + " ".join(str(int(v)) for v in values[25:])


def _stamp(ns: int) -> str:
    dt = datetime.fromtimestamp(ns // 1_000_000_000, tz=UTC)
    return f"{dt:%Y-%m-%d %H:%M:%S}.{ns % 1_000_000_000:09d}"


def calib_cam_to_cam(drive: Drive) -> str:
    rig = drive.rig
    if rig is None:
        raise SamplesError(f"a {drive.kind!r} drive has no stereo rig; KITTI Raw needs the kitti kind")
    w, h = rig.left.width, rig.left.height
    lines = ["calib_time: 01-Jun-2026 12:00:00", "corner_dist: 9.950000e-02"]
    for cam, calib in enumerate((rig.left, rig.right, rig.left, rig.right)):
        tx = -calib.P[0, 3] / calib.fx
        lines += [f"S_{cam:02d}: {_e([w, h])}", f"K_{cam:02d}: {_e(calib.K)}", f"D_{cam:02d}: {_e(np.zeros(5))}",
                  f"R_{cam:02d}: {_e(np.eye(3))}", f"T_{cam:02d}: {_e([-tx, 0.0, 0.0])}",
                  f"S_rect_{cam:02d}: {_e([w, h])}", f"R_rect_{cam:02d}: {_e(np.eye(3))}",
                  f"P_rect_{cam:02d}: {_e(calib.P)}"]
    return "\n".join(lines) + "\n"


def _calib_files(drive: Drive) -> dict[str, str]:
    return {
        "calib_cam_to_cam.txt": calib_cam_to_cam(drive),
        "calib_velo_to_cam.txt": (f"calib_time: 01-Jun-2026 12:00:00\nR: {_e(R_VELO_TO_CAM)}\nT: {_e(T_VELO_TO_CAM)}\n"
                                  f"delta_f: {_e([0, 0])}\ndelta_c: {_e([0, 0])}\n"),
        "calib_imu_to_velo.txt": f"calib_time: 01-Jun-2026 12:00:00\nR: {_e(R_IMU_TO_VELO)}\nT: {_e(T_IMU_TO_VELO)}\n",
    }


def velodyne_points(frame: SyntheticFrame, drive: Drive, step: tuple[int, int] = (3, 2)) -> npt.NDArray[np.float32]:
    """(N, 4) x, y, z, reflectance in the Velodyne frame, sampled from the GT depth of the left camera."""
    calib = drive.calibration
    depth = frame.depth_m[::step[0], ::step[1]]
    v, u = np.mgrid[0:frame.depth_m.shape[0]:step[0], 0:frame.depth_m.shape[1]:step[1]]
    ok = np.isfinite(depth) & (depth < 80.0)
    z = depth[ok].astype(np.float64)
    cam = np.stack([(u[ok] - calib.cx) / calib.fx * z, (v[ok] - calib.cy) / calib.fy * z, z], axis=1)
    velo = (cam - T_VELO_TO_CAM) @ R_VELO_TO_CAM
    refl = grey(frame.left)[::step[0], ::step[1]][ok] / 255.0
    return np.column_stack([velo, refl]).astype("<f4")


class KittiRawSink:
    """Frame sink writing the KITTI Raw sync tree; see ``write_kitti_raw`` for the arguments."""

    STREAMS = ("image_00", "image_01", "image_02", "image_03", "oxts")

    def __init__(self, drive: Drive, base_dir: str | Path, *, date: str = "2011_09_26", drive_number: int = 1,
                 blank_timestamp_lines: tuple[int, ...] = (), missing_frames: tuple[int, ...] = (),
                 velodyne: bool = False) -> None:
        if drive.rig is None:
            raise SamplesError(f"a {drive.kind!r} drive has no stereo rig; KITTI Raw needs the kitti kind")
        self.drive = drive
        self.date_dir = Path(base_dir) / date
        self.out = AtomicDir(self.date_dir / f"{date}_drive_{drive_number:04d}_sync")
        self.blank, self.missing = set(blank_timestamp_lines), set(missing_frames)
        self.streams = self.STREAMS + (("velodyne_points",) if velodyne else ())
        for s in self.streams:
            (self.out.path / s / "data").mkdir(parents=True)
        (self.out.path / "oxts" / "dataformat.txt").write_text(DATAFORMAT)
        self.heading = float((drive.seed * 0.7) % (2 * np.pi) - np.pi)
        self.stamps: list[str] = []

    def add(self, frame: SyntheticFrame) -> None:
        import cv2

        i, root = frame.index, self.out.path
        self.stamps.append("" if i in self.blank else _stamp(frame.timestamp_ns))
        if i in self.missing:
            return
        name = f"{i:010d}"
        right = frame.right
        if right is None:
            raise SamplesError(f"frame {frame.index} has no right image for image_01/image_03")
        cv2.imwrite(str(root / "image_00" / "data" / f"{name}.png"), grey(frame.left))
        cv2.imwrite(str(root / "image_01" / "data" / f"{name}.png"), grey(right))
        cv2.imwrite(str(root / "image_02" / "data" / f"{name}.png"), frame.left[..., ::-1])
        cv2.imwrite(str(root / "image_03" / "data" / f"{name}.png"), right[..., ::-1])
        (root / "oxts" / "data" / f"{name}.txt").write_text(_oxts_line(oxts_record(self.drive, i, self.heading)) + "\n")
        if "velodyne_points" in self.streams:
            velodyne_points(frame, self.drive).tofile(root / "velodyne_points" / "data" / f"{name}.bin")

    def _write_calib(self) -> None:
        for name, text in _calib_files(self.drive).items():
            path = self.date_dir / name
            if path.exists():
                if path.read_text() != text:
                    raise SamplesError(f"{str(path)!r} exists with a different calibration; use another base directory")
                continue
            tmp = path.with_name(f".{name}.partial")
            tmp.write_text(text)
            tmp.replace(path)

    def close(self) -> Path:
        text = "".join(line + "\n" for line in self.stamps)
        for s in self.streams:
            (self.out.path / s / "timestamps.txt").write_text(text)
        if "velodyne_points" in self.streams:
            for extra in ("timestamps_start.txt", "timestamps_end.txt"):
                (self.out.path / "velodyne_points" / extra).write_text(text)
        self._write_calib()
        return self.out.commit()

    def abort(self) -> None:
        self.out.abort()


def write_kitti_raw(drive: Drive, base_dir: str | Path, *, date: str = "2011_09_26", drive_number: int = 1,
                    blank_timestamp_lines: tuple[int, ...] = (), missing_frames: tuple[int, ...] = (),
                    velodyne: bool = False) -> Path:
    """Render a kitti-kind ``drive`` into a KITTI Raw sync tree under ``base_dir``; returns the drive dir.

    Fault knobs: ``blank_timestamp_lines`` leaves those (0-based) lines empty in every
    timestamps.txt; ``missing_frames`` lists frames whose data files are absent (their timestamp
    lines stay). ``velodyne`` adds velodyne_points sampled from the rendered depth.
    """
    from fleetmine.samples.writers.common import feed

    sink = KittiRawSink(drive, base_dir, date=date, drive_number=drive_number,
                        blank_timestamp_lines=tuple(blank_timestamp_lines), missing_frames=tuple(missing_frames),
                        velodyne=velodyne)
    return feed(drive, [sink])[0]
