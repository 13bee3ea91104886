"""Cast shadows of objects on the ground, as a world-space shadow map shared by all cameras.

``shadow_map`` rasterises, on a ground grid around the camera (5 cm cells), which cells see the
light: a shadow ray from each cell centre towards the light is tested against the primitives of
the objects whose shadow can reach the cell. The map is blurred by one cell (a soft penumbra)
and ``apply_shadows`` darkens ground pixels by it (the diffuse term removed). Being in world
space, every camera of a rig sees the same shadow.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleetmine.samples import raycast
from fleetmine.samples.domain import Domain
from fleetmine.samples.scene import Primitive, SceneObject

__all__ = ["ShadowMap", "apply_shadows", "shadow_map"]

MAX_DISTANCE = 45.0
"""Objects farther than this (m) from the camera cast no shadow."""
MAX_LENGTH = 12.0
"""Longest shadow drawn (m along the light ray), for a low sun."""
CELL = 0.05
F32 = npt.NDArray[np.float32]


@dataclass(frozen=True, kw_only=True, eq=False)
class ShadowMap:
    """Shadow amount in [0, 1] on the ground grid: cell (i, j) covers x0 + j * cell, z0 + i * cell."""

    x0: float
    z0: float
    cell: float
    amount: F32
    factor: float


def _light(domain: Domain) -> npt.NDArray[np.float64]:
    light = np.asarray(domain.light_direction, np.float64)
    return light / np.linalg.norm(light)


def _footprints(corners: npt.NDArray[np.float64], light: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(P, 4) ground bounding boxes [x0, x1, z0, z1] of the shadows of boxes with corners (P, 8, 3)."""
    s = np.minimum(corners[..., 1] / light[1], MAX_LENGTH)
    ground = corners - s[..., None] * light
    return np.stack([ground[..., 0].min(-1), ground[..., 0].max(-1), ground[..., 2].min(-1), ground[..., 2].max(-1)], -1)


def shadow_map(objects: list[SceneObject], time_s: float, centre: npt.NDArray[np.float64], domain: Domain,
               corners_of: Callable[[tuple[Primitive, ...]], npt.NDArray[np.float64]]) -> ShadowMap | None:
    """The shadow map at ``time_s`` around camera centre ``centre``; None when nothing casts shadows.

    ``corners_of(prims)`` gives (P, 8, 3) primitive bounding-box corners in object coordinates.
    """
    import cv2

    light = _light(domain)
    lit = domain.ambient + domain.diffuse * float(-light[1])
    if not domain.shadows or light[1] > -0.05 or lit <= 0:
        return None
    casters = [o for o in objects if np.hypot(*(np.asarray(o.mover.position(time_s)) - centre[[0, 2]])) < MAX_DISTANCE]
    if not casters:
        return None
    x0, z0 = float(centre[0]) - 20.0, float(centre[2]) - 10.0
    shape = (int((MAX_DISTANCE + MAX_LENGTH + 10.0) / CELL), int(40.0 / CELL))
    hit = np.zeros(shape, np.float32)
    for obj in casters:
        rot, pos = obj.pose(time_s)
        prims = obj.primitives(time_s)
        boxes = _footprints(corners_of(prims) @ rot.T + pos, light)
        for prim, (bx0, bx1, bz0, bz1) in zip(prims, boxes, strict=True):
            j0, j1 = max(int((bx0 - x0) / CELL), 0), min(int((bx1 - x0) / CELL) + 1, shape[1])
            i0, i1 = max(int((bz0 - z0) / CELL), 0), min(int((bz1 - z0) / CELL) + 1, shape[0])
            if i0 >= i1 or j0 >= j1:
                continue
            zz, xx = np.mgrid[i0:i1, j0:j1]
            world = np.stack([x0 + (xx.ravel() + 0.5) * CELL, np.zeros(xx.size), z0 + (zz.ravel() + 0.5) * CELL], 1)
            origins = ((world - pos) @ rot).astype(np.float32)
            direction = np.broadcast_to((light @ rot).astype(np.float32), origins.shape)
            blocked = np.isfinite(raycast.intersect(prim, origins, direction)).reshape(i1 - i0, j1 - j0)
            np.maximum(hit[i0:i1, j0:j1], blocked.astype(np.float32), out=hit[i0:i1, j0:j1])
    rows, cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
    if len(rows) == 0:
        return None
    i0, i1 = max(int(rows[0]) - 3, 0), int(rows[-1]) + 4
    j0, j1 = max(int(cols[0]) - 3, 0), int(cols[-1]) + 4
    amount = cv2.GaussianBlur(hit[i0:i1, j0:j1], (0, 0), 1.0)  # cropped to the shadows (+ blur margin)
    return ShadowMap(x0=x0 + j0 * CELL, z0=z0 + i0 * CELL, cell=CELL, amount=np.ascontiguousarray(amount),
                     factor=domain.ambient / lit)


def apply_shadows(colour: F32, ground_x: F32, ground_z: F32, pixels: npt.NDArray[np.intp], shadows: ShadowMap) -> None:
    """Darken the flat ``colour`` (N, 3) at ``pixels`` whose ground points are (ground_x, ground_z)."""
    import cv2

    u = ((ground_x - shadows.x0) / shadows.cell - 0.5).astype(np.float32)
    v = ((ground_z - shadows.z0) / shadows.cell - 0.5).astype(np.float32)
    inside = (u > -1) & (v > -1) & (u < shadows.amount.shape[1]) & (v < shadows.amount.shape[0])
    if not inside.any():
        return
    idx = np.flatnonzero(inside)
    n = len(idx)
    pad = (-n) % 1024
    mu = np.concatenate([u[idx], np.full(pad, -10, np.float32)]).reshape(-1, 1024)
    mv = np.concatenate([v[idx], np.full(pad, -10, np.float32)]).reshape(-1, 1024)
    amount = cv2.remap(shadows.amount, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=0).reshape(-1)[:n]
    shade = 1.0 - amount * np.float32(1.0 - shadows.factor)
    colour[pixels[idx]] *= shade[:, None]
