"""Hand-built scenes for back-end unit tests: boxes moving on a flat ground in front of a camera.

Each object is the front face of a box (width w, height h) standing on the ground at (x, z),
moving with (vx, vz) m/s; its observation is the face's exact projected rectangle with points
sampled on the face. Camera 320 x 120 px, f = 160 px, 1.65 m above the ground, 10 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleetmine.core.camera import CameraCalibration
from fleetmine.mining.types import FrameData, GroundPlane, Mask, Observation

WIDTH, HEIGHT, F, CAM_H = 320, 120, 160.0, 1.65
CALIB = CameraCalibration.pinhole(frame_id="cam_left", width=WIDTH, height=HEIGHT, fx=F, cx=160.0, cy=60.0)
GROUND = GroundPlane(normal=np.array([0.0, -1.0, 0.0]), offset=CAM_H)


@dataclass(frozen=True)
class Box:
    x: float
    z: float
    w: float = 1.8
    h: float = 1.5
    vx: float = 0.0
    vz: float = 0.0
    score: float = 0.9
    posterior: tuple[float, ...] | None = None


def observe(box: Box, t: float, index: int, timestamp_ns: int, *, ego_z: float = 0.0) -> Observation | None:
    """The observation of ``box`` at time t (s) from a camera at world z = ego_z."""
    x, z = box.x + box.vx * t, box.z + box.vz * t - ego_z
    if z < 1.0:
        return None
    xs = np.linspace(x - box.w / 2, x + box.w / 2, 12)
    ys = np.linspace(CAM_H - box.h, CAM_H - 0.05, 10)
    gx, gy = np.meshgrid(xs, ys)
    points = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1).astype(np.float32)
    uv = CALIB.project(points)
    x0, x1 = int(np.floor(uv[:, 0].min())), int(np.ceil(uv[:, 0].max()))
    y0, y1 = int(np.floor(uv[:, 1].min())), int(np.ceil(uv[:, 1].max()))
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, WIDTH), min(y1, HEIGHT)
    if (x1 - x0) * (y1 - y0) < 120:
        return None
    full = np.zeros((HEIGHT, WIDTH), bool)
    full[y0:y1, x0:x1] = True
    position = np.median(points, axis=0).astype(np.float64)
    var_z = 0.18 + (z * z * 0.5 / (F * 0.54)) ** 2
    cov = np.diag([0.5 + 0.01, 0.05, var_z])
    post = None if box.posterior is None else np.asarray(box.posterior, dtype=np.float64)
    return Observation(frame_index=index, timestamp_ns=timestamp_ns, mask=Mask.from_full(full), points=points,
                       position=position, footpoint=GROUND.project(position), covariance=cov,
                       extent=np.array([box.w, box.h, 0.5]), score=box.score, class_posterior=post)


def scene(boxes: list[Box], frames: int, *, ego_speed: float = 0.0, drop: set[tuple[int, int]] = frozenset(),
          duplicates: int = 1) -> list[tuple[FrameData, list[Observation]]]:
    """Frames of a drive past ``boxes``; ``drop`` holds (frame, box index) pairs left unobserved and
    ``duplicates`` repeats each observation (as overlapping proposals do)."""
    out = []
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    depth = np.full((HEIGHT, WIDTH), np.nan, np.float32)
    points = np.full((HEIGHT, WIDTH, 3), np.nan, np.float32)
    for k in range(frames):
        t = 0.1 * k
        ts = 1_000_000_000 + 100_000_000 * k
        pose = np.eye(4)
        pose[2, 3] = ego_speed * t
        obs = []
        for b_i, box in enumerate(boxes):
            if (k, b_i) in drop:
                continue
            o = observe(box, t, k, ts, ego_z=ego_speed * t)
            if o is not None:
                obs.extend([o] * duplicates)
        frame = FrameData(index=k, timestamp_ns=ts, camera="cam_left", calibration=CALIB, image=image,
                          depth=depth, points=points, ground=GROUND, pose=pose, baseline=0.54)
        out.append((frame, obs))
    return out


def rect_mask(x0: int, y0: int, x1: int, y1: int) -> Mask:
    """A filled rectangle [x0, x1) x [y0, y1) on the synthetic camera's image."""
    full = np.zeros((HEIGHT, WIDTH), bool)
    full[y0:y1, x0:x1] = True
    return Mask.from_full(full)


def rect_observation(box: tuple[float, float, float, float] = (100.0, 40.0, 140.0, 80.0), *,
                     foot_xz: tuple[float, float] = (0.0, 10.0), var: float = 0.3) -> Observation:
    """An observation whose mask is the rectangle ``box`` and whose footpoint (x, z) and (x, z)
    position variance ``var`` are given, independent of the box (for gate tests)."""
    x0, y0, x1, y1 = (int(v) for v in box)
    position = np.array([foot_xz[0], 1.0, foot_xz[1]])
    return Observation(frame_index=0, timestamp_ns=0, mask=rect_mask(x0, y0, x1, y1),
                       points=np.tile(position, (4, 1)).astype(np.float32), position=position,
                       footpoint=GROUND.project(position), covariance=np.diag([var, 0.05, var]),
                       extent=np.array([1.0, 1.5, 0.5]), score=0.9)


def empty_frame(index: int = 0) -> FrameData:
    """A frame of the synthetic camera with no pixels, identity pose, 10 Hz timestamps."""
    return FrameData(index=index, timestamp_ns=index * 100_000_000, camera="cam_left", calibration=CALIB,
                     image=np.zeros((HEIGHT, WIDTH, 3), np.uint8), depth=np.full((HEIGHT, WIDTH), np.nan, np.float32),
                     points=np.full((HEIGHT, WIDTH, 3), np.nan, np.float32), ground=GROUND)
