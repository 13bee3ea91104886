"""Cast shadows of objects on the ground: a shadow ray towards the light from every ground pixel
inside the object's projected shadow footprint. World-space, so every camera sees the same shadow."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fleetmine.samples import raycast
from fleetmine.samples.scene import SceneObject

if TYPE_CHECKING:
    from fleetmine.samples.render import _Canvas

__all__ = ["draw_shadows"]

MAX_DISTANCE = 45.0
"""Objects farther than this (m) cast no shadow (it would cover a few pixels)."""
MAX_LENGTH = 12.0
"""Longest shadow drawn (m along the light ray), for a low sun."""


def _ground_rect(cv: _Canvas, corners: np.ndarray) -> tuple[slice, slice] | None:
    light = cv.light.astype(np.float64)
    s = np.minimum(corners[:, 1] / light[1], MAX_LENGTH)
    ground = corners - s[:, None] * light
    x0, x1 = ground[:, 0].min(), ground[:, 0].max()
    z0, z1 = ground[:, 2].min(), ground[:, 2].max()
    box = np.array([[x, 0.0, z] for x in (x0, x1) for z in (z0, z1)] * 2)
    return cv.rect(box)


def draw_shadows(cv: _Canvas, objects: list[SceneObject], time_s: float, corners_of) -> None:
    """Darken ground pixels shadowed by ``objects`` (their diffuse term removed).

    Only objects within MAX_DISTANCE cast shadows, at most MAX_LENGTH long.
    """
    light = cv.light
    if light[1] > -0.05:
        return
    lit = cv.domain.ambient + cv.domain.diffuse * float(-light[1])
    if lit <= 0:
        return
    factor = np.float32(cv.domain.ambient / lit)
    shadowed = np.zeros(cv.depth.shape, bool)
    centre = cv.C
    for obj in objects:
        rot, pos = obj.pose(time_s)
        if np.hypot(pos[0] - centre[0], pos[2] - centre[2]) > MAX_DISTANCE:
            continue
        box = _ground_rect(cv, corners_of(obj.model) @ rot.T + pos)
        if box is None:
            continue
        depth = cv.depth[box]
        candidates = np.isfinite(depth) & (cv.ids[box] == 0) & ~shadowed[box]
        if not candidates.any():
            continue
        d = cv.dirs[box][candidates]
        points = cv.C.astype(np.float32) + depth[candidates][:, None] * d
        on_ground = np.abs(points[:, 1]) < 5e-3
        if not on_ground.any():
            continue
        origins = ((points[on_ground] - pos) @ rot).astype(np.float32)
        direction = np.broadcast_to((light @ rot).astype(np.float32), origins.shape)
        hit = np.zeros(len(origins), bool)
        for prim in obj.primitives(time_s):
            hit |= np.isfinite(raycast.intersect(prim, origins, direction))
        idx = np.flatnonzero(candidates)[np.flatnonzero(on_ground)[hit]]
        sub = shadowed[box]
        flat = np.zeros(sub.size, bool)
        flat[idx] = True
        sub |= flat.reshape(sub.shape)
    cv.colour[shadowed] *= factor
