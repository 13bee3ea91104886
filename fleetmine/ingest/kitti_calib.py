"""KITTI Raw calibration and poses: per-camera ``CameraCalibration``, the static rig, OXTS ego pose.

Frames (KITTI devkit readme): camera x right, y down, z forward; Velodyne x forward, y left,
z up; IMU/GPS (OXTS) x forward, y left, z up. The published tree is
``world -> imu -> velodyne -> cam_gray_left -> {cam_gray_right, cam_left, cam_right}``, where a
transform maps child points into its parent (p_parent = M p_child).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import ContractError, IngestError
from fleetmine.core.geometry import Transform
from fleetmine.ingest.textparse import CalibFile, Oxts

__all__ = ["CAMERAS", "EARTH_RADIUS_M", "camera_calibrations", "pose_from_oxts", "static_transforms"]

# KITTI camera folder -> contract camera name; the colour pair is the default stereo pair.
CAMERAS: Mapping[str, str] = {
    "image_00": "cam_gray_left",
    "image_01": "cam_gray_right",
    "image_02": "cam_left",
    "image_03": "cam_right",
}
EARTH_RADIUS_M = 6378137.0

Matrix = npt.NDArray[np.float64]


def _index(folder: str) -> str:
    return folder.rsplit("_", 1)[1]


def _size(calib: CalibFile, key: str) -> tuple[int, int]:
    w, h = calib.matrix(key, (2,))
    if w != int(w) or h != int(h) or w <= 0 or h <= 0:
        raise IngestError(f"{calib.path!r} line {calib.lines[key]}: {key} = {w} {h} is not a positive image size.")
    return int(w), int(h)


def camera_calibrations(calib: CalibFile, folders: Sequence[str], *, rectified: bool) -> dict[str, CameraCalibration]:
    """Calibration per camera folder from ``calib_cam_to_cam.txt``.

    Rectified (``_sync``) images: K = P_rect[:3, :3], P = P_rect, R = I, D empty, size S_rect;
    the right camera's P[0, 3] carries -fx * baseline. Unrectified (``_extract``) images: K, D
    and size of the raw camera, R = R_rect and P = P_rect (the ROS CameraInfo convention).
    """
    out: dict[str, CameraCalibration] = {}
    for folder in folders:
        n = _index(folder)
        p = calib.matrix(f"P_rect_{n}", (3, 4))
        try:
            if rectified:
                w, h = _size(calib, f"S_rect_{n}")
                cal = CameraCalibration(frame_id=CAMERAS[folder], width=w, height=h, K=p[:, :3], P=p)
            else:
                w, h = _size(calib, f"S_{n}")
                cal = CameraCalibration(frame_id=CAMERAS[folder], width=w, height=h,
                                        K=calib.matrix(f"K_{n}", (3, 3)), P=p,
                                        R=calib.matrix(f"R_rect_{n}", (3, 3)), D=calib.matrix(f"D_{n}", (5,)))
        except ContractError as err:
            raise IngestError(f"{calib.path!r}: camera {n} has an invalid calibration: {err}.") from err
        if p[0, 0] <= 0 or p[1, 1] <= 0:
            raise IngestError(f"{calib.path!r} line {calib.lines[f'P_rect_{n}']}: P_rect_{n} has a non-positive focal length.")
        out[folder] = cal
    return out


def _rt(calib: CalibFile, r_key: str, t_key: str) -> Matrix:
    m = np.eye(4)
    m[:3, :3] = calib.matrix(r_key, (3, 3))
    m[:3, 3] = calib.matrix(t_key, (3,))
    return m


def _inverse(m: Matrix) -> Matrix:
    inv = np.eye(4)
    inv[:3, :3] = m[:3, :3].T
    inv[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return inv


def _camera_from_cam0(cam: CalibFile, folder: str, rectified: bool) -> Matrix:
    """T_camN_cam0: maps cam0 points into camera N (pykitti: T_N[0, 3] = P_rect_N[0, 3] / fx)."""
    n = _index(folder)
    if rectified:
        p = cam.matrix(f"P_rect_{n}", (3, 4))
        m = np.eye(4)
        m[0, 3] = p[0, 3] / p[0, 0]
        return m
    if n == "00":
        return np.eye(4)
    return _rt(cam, f"R_{n}", f"T_{n}")


def static_transforms(cam: CalibFile, velo_to_cam: CalibFile | None, imu_to_velo: CalibFile | None,
                      folders: Sequence[str], t_ns: int, *, rectified: bool) -> list[Transform]:
    """The static rig at ``t_ns``: imu -> velodyne -> cam_gray_left -> each camera of ``folders``."""
    out: list[Transform] = []
    if imu_to_velo is not None:
        t_velo_imu = _rt(imu_to_velo, "R", "T")
        out.append(Transform.from_matrix(parent="imu", child="velodyne", timestamp_ns=t_ns, matrix=_inverse(t_velo_imu)))
    if velo_to_cam is not None:
        t_cam0_velo = _rt(velo_to_cam, "R", "T")
        if rectified:
            r_rect = np.eye(4)
            r_rect[:3, :3] = cam.matrix("R_rect_00", (3, 3))
            t_cam0_velo = r_rect @ t_cam0_velo
        out.append(Transform.from_matrix(parent="velodyne", child=CAMERAS["image_00"], timestamp_ns=t_ns,
                                         matrix=_inverse(t_cam0_velo)))
    for folder in folders:
        if folder == "image_00":
            continue
        t_n = _camera_from_cam0(cam, folder, rectified)
        out.append(Transform.from_matrix(parent=CAMERAS["image_00"], child=CAMERAS[folder], timestamp_ns=t_ns,
                                         matrix=_inverse(t_n)))
    return out


def _rotation(roll: float, pitch: float, yaw: float) -> Matrix:
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def pose_from_oxts(packet: Oxts, scale: float, origin: npt.NDArray[np.float64] | None) -> tuple[Matrix, Matrix]:
    """(T_world_imu (4, 4), Mercator position (3,)) as in pykitti's ``pose_from_oxts``.

    ``scale`` = cos(lat0) of the first packet; ``origin`` the first packet's Mercator position
    (None for the first packet itself), so the world frame sits at the first pose, x east, y north.
    """
    tx = scale * packet.lon * np.pi * EARTH_RADIUS_M / 180.0
    ty = scale * EARTH_RADIUS_M * np.log(np.tan((90.0 + packet.lat) * np.pi / 360.0))
    position = np.array([tx, ty, packet.alt])
    m = np.eye(4)
    m[:3, :3] = _rotation(packet.roll, packet.pitch, packet.yaw)
    m[:3, 3] = position - (position if origin is None else origin)
    return m, position
