"""Ground truth of one rendered frame: per-object 2D/3D boxes, truncation, occlusion, planes.

Conventions (KITTI): camera frame x right, y down, z forward; ``location`` is the bottom centre
of the 3D box in the camera frame, ``dimensions`` are (h, w, l) in metres, ``rotation_y`` the
yaw about the camera y axis in [-pi, pi). Boxes are (x1, y1, x2, y2) pixels, inclusive.
Occlusion level from the visible fraction (visible pixels / pixels the object would cover
without occluders): >= 0.9 -> 0, >= 0.6 -> 1, >= 0.3 -> 2, else 3 (barely visible).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from fleetmine.core.groundtruth import GTObject, wrap_angle
from fleetmine.samples.render import Layers, View
from fleetmine.samples.scene import SceneObject, World

__all__ = ["GTObject", "MIN_PIXELS", "ground_plane", "objects_in_frame", "occlusion_level"]

MIN_PIXELS = 4
"""Objects with fewer visible pixels are not listed in a frame's ground truth."""


def occlusion_level(visible_fraction: float) -> int:
    for level, floor in enumerate((0.9, 0.6, 0.3)):
        if visible_fraction >= floor:
            return level
    return 3


def ground_plane(pose: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], float]:
    """(n, d) with n . p + d = 0 for ground points p in the camera frame; n[1] < 0 (n points up)."""
    rot, centre = pose[:3, :3], pose[:3, 3]
    n_world = np.array([0.0, -1.0, 0.0])
    return rot.T @ n_world, float(n_world @ centre)


def _truncation(corners_cam: npt.NDArray[np.float64], view: View) -> float:
    z = corners_cam[:, 2]
    pts = corners_cam[z > 0.1]
    if len(pts) < len(corners_cam):
        return 1.0 if len(pts) == 0 else max(0.5, 1.0 - len(pts) / len(corners_cam))
    u = view.fx * pts[:, 0] / pts[:, 2] + view.cx
    v = view.fy * pts[:, 1] / pts[:, 2] + view.cy
    area = (u.max() - u.min()) * (v.max() - v.min())
    if area <= 0:
        return 0.0
    cu = np.clip([u.min(), u.max()], -0.5, view.width - 0.5)
    cv = np.clip([v.min(), v.max()], -0.5, view.height - 0.5)
    inside = max(cu[1] - cu[0], 0.0) * max(cv[1] - cv[0], 0.0)
    return float(np.clip(1.0 - inside / area, 0.0, 1.0))


def _boxes(ids: npt.NDArray[np.int32], max_id: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Per id: pixel count (max_id + 1,) and (max_id + 1, 4) box x1, y1, x2, y2 of its pixels."""
    ys, xs = np.nonzero(ids)
    vals = ids[ys, xs]
    count = np.bincount(vals, minlength=max_id + 1)
    box = np.zeros((max_id + 1, 4), np.int64)
    box[:, 0] = box[:, 1] = np.iinfo(np.int64).max
    box[:, 2] = box[:, 3] = -1
    np.minimum.at(box[:, 0], vals, xs)
    np.minimum.at(box[:, 1], vals, ys)
    np.maximum.at(box[:, 2], vals, xs)
    np.maximum.at(box[:, 3], vals, ys)
    return count, box


def objects_in_frame(world: World, layers: Layers, view: View, pose: npt.NDArray[np.float64],
                     time_s: float, ego_yaw: float) -> list[GTObject]:
    """Ground-truth objects with at least MIN_PIXELS visible pixels, sorted by track id."""
    if not layers.own:
        return []
    by_id = {o.track_id: o for o in world.objects}
    count, box = _boxes(layers.ids, max(max(layers.own), int(layers.ids.max())))
    rot, centre = pose[:3, :3], pose[:3, 3]
    out = []
    for tid in sorted(layers.own):
        if count[tid] < MIN_PIXELS:
            continue
        obj: SceneObject = by_id[tid]
        r_obj, p_obj = obj.pose(time_s)
        loc = rot.T @ (p_obj - centre)
        h, w, length = obj.model.dimensions
        local = np.array([[sx * length / 2, -sy * h, sz * w / 2] for sx in (-1, 1) for sy in (0, 1) for sz in (-1, 1)])
        corners = (local @ r_obj.T + p_obj - centre) @ rot
        centre_cam = rot.T @ (p_obj + r_obj @ np.array([0.0, -h / 2, 0.0]) - centre)
        vis = float(min(count[tid] / layers.own[tid], 1.0))
        out.append(GTObject(
            track_id=tid, cls=obj.model.cls, known=obj.model.known,
            box2d=tuple(float(b) for b in box[tid]),  # type: ignore[arg-type]
            location=tuple(float(c) for c in loc),  # type: ignore[arg-type]
            dimensions=(float(h), float(w), float(length)),
            rotation_y=wrap_angle(obj.mover.yaw - ego_yaw), truncation=_truncation(corners, view),
            occlusion=occlusion_level(vis), visible_fraction=vis, distance=float(np.linalg.norm(centre_cam)),
            moving=obj.mover.moving, pixels=int(count[tid])))
    return out
