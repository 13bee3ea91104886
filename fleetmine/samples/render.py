"""The renderer: per-pixel ray casting with a z-buffer, in numpy.

For one camera pose it intersects every pixel ray with the ground (and ceiling), the walls and
the object primitives, keeping the nearest hit. Walls and objects only touch the pixels of their
projected screen rectangle. Surfaces are shaded with ambient + directional light of the domain;
the result is *linear* colour plus GT layers (camera depth Z, instance ids, and per object the
pixel count it would cover unoccluded). Post-processing (fog, noise, blur...) is in ``post``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np
import numpy.typing as npt

from fleetmine.samples import raycast
from fleetmine.samples.domain import Domain
from fleetmine.samples.scene import ObjectModel, Primitive, SceneObject, Wall, World
from fleetmine.samples.shadows import ShadowMap, apply_shadows, shadow_map
from fleetmine.samples.surfaces import ceiling_albedo, ground_albedo, sky_colour, textured, wall_albedo
from fleetmine.samples.textures import TextureBank, texture_bank

__all__ = ["Layers", "View", "render", "shadows_at", "visible_objects"]

F32 = npt.NDArray[np.float32]
NEAR = 0.1
WALL_RANGE = 400.0
"""Walls farther than this (m) are not drawn (long drives have kilometres of facades)."""
_PAIRS = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)])


@dataclass(frozen=True, kw_only=True)
class View:
    """A rectified pinhole camera to render: image size and intrinsics (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True, kw_only=True, eq=False)
class Layers:
    """One render: linear colour (H, W, 3), camera depth Z (H, W; inf = sky), instance ids (H, W),
    the unoccluded in-image pixel count per drawn track id, and |ray| per pixel (distance / Z)."""

    colour: F32
    depth: F32
    ids: npt.NDArray[np.int32]
    own: dict[int, int]
    ray_norm: F32


@cache
def _rays(view: View) -> tuple[F32, F32]:
    """(H, W, 3) camera-frame ray directions with z = 1 (pixel centres at integer coordinates)
    and their norms (H, W)."""
    v, u = np.mgrid[0:view.height, 0:view.width].astype(np.float64)
    rays = np.stack([(u - view.cx) / view.fx, (v - view.cy) / view.fy, np.ones_like(u)], axis=-1).astype(np.float32)
    norm = np.linalg.norm(rays, axis=-1).astype(np.float32)
    rays.setflags(write=False)
    norm.setflags(write=False)
    return rays, norm


class _Canvas:
    def __init__(self, view: View, pose: npt.NDArray[np.float64], domain: Domain, bank: TextureBank) -> None:
        self.view, self.domain, self.bank = view, domain, bank
        self.R = pose[:3, :3]
        self.C = pose[:3, 3]
        rays, self.ray_norm = _rays(view)
        r = self.R.astype(np.float32)
        h, w = view.height, view.width
        self.dirs = np.empty((h, w, 3), np.float32)
        for k in range(3):
            self.dirs[..., k] = rays[..., 0] * r[k, 0] + rays[..., 1] * r[k, 1] + r[k, 2]
        self.depth = np.full((h, w), np.inf, np.float32)
        self.colour = np.zeros((h, w, 3), np.float32)
        self.ids = np.zeros((h, w), np.int32)
        self.ground: tuple[npt.NDArray[np.intp], F32, F32, F32] | None = None  # pixels, t, x, z of ground hits
        light = np.asarray(domain.light_direction, np.float64)
        self.light = (light / np.linalg.norm(light)).astype(np.float32)

    def footprint(self, d: F32, norm: F32, t: F32, normals: F32 | None = None, axis: int = 1) -> F32:
        """Pixel footprint on the surface (m): distance / f, widened on grazing surfaces.

        ``d`` (N, 3) world ray directions, ``norm`` (N,) their norms; the surface normal is
        ``normals`` (N, 3) or, when None, the coordinate axis ``axis``.
        """
        dot = d[:, axis] if normals is None else np.einsum("ij,ij->i", normals, d)
        cos = np.abs(dot) / norm
        return t * norm / np.float32(self.view.fx) / np.sqrt(np.maximum(cos, 0.05))

    def shade(self, normals: F32) -> F32:
        d = self.domain
        return (d.ambient * (0.8 - 0.2 * normals[:, 1]) + d.diffuse * np.maximum(normals @ self.light, 0)).astype(np.float32)

    def rect(self, corners: npt.NDArray[np.float64]) -> tuple[slice, slice] | None:
        """(rows, cols) slices of the screen rectangle covering world points ``corners`` (8, 3)."""
        pc = (corners - self.C) @ self.R
        z = pc[:, 2]
        keep = [pc[z > NEAR]]
        zi, zj = z[_PAIRS[:, 0]], z[_PAIRS[:, 1]]
        cross = (zi - NEAR) * (zj - NEAR) < 0
        if cross.any():
            a, b = pc[_PAIRS[cross, 0]], pc[_PAIRS[cross, 1]]
            s = ((NEAR - a[:, 2]) / (b[:, 2] - a[:, 2]))[:, None]
            keep.append(a + s * (b - a))
        pts = np.concatenate(keep)
        if len(pts) == 0:
            return None
        v = self.view
        u = v.fx * pts[:, 0] / pts[:, 2] + v.cx
        w = v.fy * pts[:, 1] / pts[:, 2] + v.cy
        u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, v.width)
        v0, v1 = max(int(np.floor(w.min())), 0), min(int(np.ceil(w.max())) + 1, v.height)
        if u0 >= u1 or v0 >= v1:
            return None
        return slice(v0, v1), slice(u0, u1)


    def rects(self, corners: npt.NDArray[np.float64]) -> npt.NDArray[np.int64] | None:
        """(P, 4) rows [v0, v1, u0, u1] of the screen rectangles of P boxes' corners (P, 8, 3);
        None when any corner is behind the near plane (callers then fall back to ``rect``)."""
        pc = (corners - self.C) @ self.R
        z = pc[..., 2]
        if (z <= NEAR).any():
            return None
        v = self.view
        u = v.fx * pc[..., 0] / z + v.cx
        w = v.fy * pc[..., 1] / z + v.cy
        out = np.empty((len(corners), 4), np.int64)
        out[:, 0] = np.maximum(np.floor(w.min(axis=1)), 0)
        out[:, 1] = np.minimum(np.ceil(w.max(axis=1)) + 1, v.height)
        out[:, 2] = np.maximum(np.floor(u.min(axis=1)), 0)
        out[:, 3] = np.minimum(np.ceil(u.max(axis=1)) + 1, v.width)
        return out


def _draw_planes(cv: _Canvas, world: World) -> None:
    dirs = cv.dirs.reshape(-1, 3)
    norms = cv.ray_norm.reshape(-1)
    depth, colour = cv.depth.reshape(-1), cv.colour.reshape(-1, 3)
    dy = dirs[:, 1]
    planes = [(np.flatnonzero(dy > 1e-5), 0.0, 1)]
    if world.ceiling is not None:
        planes.append((np.flatnonzero(dy < -1e-5), world.ceiling, -1))
    for pix, height, sign in planes:
        d = dirs[pix]
        t = (np.float32(height - cv.C[1]) / d[:, 1]).astype(np.float32)
        ok = t < 600
        pix, t, d = pix[ok], t[ok], d[ok]
        x = np.float32(cv.C[0]) + t * d[:, 0]
        z = np.float32(cv.C[2]) + t * d[:, 2]
        fp = cv.footprint(d, norms[pix], t)
        normal = np.zeros((1, 3), np.float32)
        normal[0, 1] = -sign
        shade = np.full(len(pix), cv.shade(normal)[0], np.float32)
        if sign > 0:
            albedo = ground_albedo(world.ground, x, z, fp, cv.bank, cv.domain)
            cv.ground = (pix, t, x, z)
        else:
            albedo, lamp = ceiling_albedo(world.ground, x, z, fp, cv.bank, cv.domain)
            shade[lamp] = 1.0
        colour[pix] = albedo * shade[:, None]
        depth[pix] = t


def _draw_wall(cv: _Canvas, wall: Wall) -> None:
    along = 2 if wall.axis == "x" else 0
    axis = 0 if wall.axis == "x" else 2
    corners = np.zeros((8, 3))
    corners[:, axis] = wall.at
    corners[:, along] = [wall.lo, wall.hi] * 4
    corners[:, 1] = [-wall.height] * 2 + [-wall.base] * 2 + [-wall.height] * 2 + [-wall.base] * 2
    box = cv.rect(corners)
    if box is None:
        return
    dirs, depth = cv.dirs[box], cv.depth[box]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.float32(wall.at - cv.C[axis]) / dirs[..., axis]
    front = np.flatnonzero((t < depth) & (t > NEAR))  # cheap test first: nearer walls hide most pixels
    if len(front) == 0:
        return
    t = t.reshape(-1)[front]
    d = dirs.reshape(-1, 3)[front]
    s = np.float32(cv.C[along]) + t * d[:, along]
    h = -(np.float32(cv.C[1]) + t * d[:, 1])
    ok = (s >= wall.lo) & (s <= wall.hi) & (h <= wall.height) & (h >= wall.base)
    if not ok.any():
        return
    idx, t, s, h, d = front[ok], t[ok], s[ok], h[ok], d[ok]
    n = np.zeros((1, 3), np.float32)
    n[0, axis] = -np.sign(d[0, axis])
    albedo = wall_albedo(wall, s, h, cv.footprint(d, cv.ray_norm[box].reshape(-1)[idx], t, axis=axis), cv.bank,
                         cv.domain)
    width = box[1].stop - box[1].start
    r, c = box[0].start + idx // width, box[1].start + idx % width
    cv.colour[r, c] = albedo * cv.shade(n)[0]
    cv.depth[r, c] = t


def _wall_distance(wall: Wall, centre: npt.NDArray[np.float64]) -> float:
    """Horizontal distance from ``centre`` to the wall rectangle (nearest walls are drawn first)."""
    axis, along = (0, 2) if wall.axis == "x" else (2, 0)
    gap = max(wall.lo - centre[along], 0.0, centre[along] - wall.hi)
    return float(np.hypot(wall.at - centre[axis], gap))


@lru_cache(maxsize=8192)
def _local_corners(model: ObjectModel) -> npt.NDArray[np.float64]:
    """(8, 3) corners of the axis-aligned box around all primitives of ``model`` (object frame),
    widened by the largest walking swing."""
    swing = max(abs(p.swing) for p in model.primitives)
    lo = np.min([p.bounds()[0] for p in model.primitives], axis=0) - [swing, 0.0, 0.0]
    hi = np.max([p.bounds()[1] for p in model.primitives], axis=0) + [swing, 0.0, 0.0]
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _corners_of(prims: tuple[Primitive, ...]) -> npt.NDArray[np.float64]:
    """(P, 8, 3) corners of each primitive's axis-aligned bounds (object frame)."""
    out = []
    for prim in prims:
        lo, hi = prim.bounds()
        out.append([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return np.asarray(out)


@lru_cache(maxsize=8192)
def _prim_corners(model: ObjectModel) -> npt.NDArray[np.float64]:
    return _corners_of(model.primitives)


def _prim_rects(cv: _Canvas, obj: SceneObject, prims: tuple[Primitive, ...], rot: npt.NDArray[np.float64],
                pos: npt.NDArray[np.float64], box: tuple[slice, slice]) -> list[tuple[slice, slice] | None]:
    """Per primitive, its screen rectangle relative to the object's rectangle ``box`` (None if empty)."""
    rows, cols = box
    local = _prim_corners(obj.model) if prims is obj.model.primitives else _corners_of(prims)
    rects = cv.rects(local @ rot.T + pos)
    if rects is None:
        whole = (slice(0, rows.stop - rows.start), slice(0, cols.stop - cols.start))
        return [whole] * len(prims)
    r0 = np.maximum(rects[:, 0], rows.start) - rows.start
    r1 = np.minimum(rects[:, 1], rows.stop) - rows.start
    c0 = np.maximum(rects[:, 2], cols.start) - cols.start
    c1 = np.minimum(rects[:, 3], cols.stop) - cols.start
    return [(slice(a, b), slice(c, d)) if a < b and c < d else None
            for a, b, c, d in zip(r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist(), strict=True)]


def _draw_object(cv: _Canvas, obj: SceneObject, time_s: float, own: dict[int, int]) -> None:
    rot, pos = obj.pose(time_s)
    corners = _local_corners(obj.model) @ rot.T + pos
    box = cv.rect(corners)
    if box is None:
        return
    rows, cols = box
    height, width = rows.stop - rows.start, cols.stop - cols.start
    world_dirs = cv.dirs[box].reshape(-1, 3)
    origin = (rot.T @ (cv.C - pos)).astype(np.float32)
    d = world_dirs @ rot.astype(np.float32)
    best = np.full((height, width), np.inf, np.float32)
    which = np.zeros((height, width), np.int32)
    d2 = d.reshape(height, width, 3)
    prims = obj.primitives(time_s)
    for k, (prim, sub) in enumerate(zip(prims, _prim_rects(cv, obj, prims, rot, pos, box), strict=True)):
        if sub is None:
            continue
        t = raycast.intersect(prim, origin, d2[sub].reshape(-1, 3)).reshape(best[sub].shape)
        closer = t < best[sub]
        best[sub][closer] = t[closer]
        which[sub][closer] = k
    best, which = best.reshape(-1), which.reshape(-1)
    hit = np.isfinite(best)
    count = int(hit.sum())
    if count == 0:
        return
    if obj.track_id:  # scenery (id 0) is background: no ground-truth pixel count
        own[obj.track_id] = count
    win = np.flatnonzero(best < cv.depth[box].reshape(-1))
    if len(win) == 0:
        return
    norms = cv.ray_norm[box].reshape(-1)
    offset = np.asarray(obj.texture_offset, np.float32)
    for k in np.unique(which[win]):
        sel = win[which[win] == k]
        prim = prims[k]
        p = origin + best[sel, None] * d[sel]
        n_local = raycast.normals(prim, p)
        n_world = (n_local @ rot.T).astype(np.float32)
        q = p + offset
        dom = np.argmax(np.abs(n_local), axis=1)
        u = np.where(dom == 0, q[:, 2], q[:, 0])
        v = np.where(dom == 1, q[:, 2], q[:, 1])
        if len(sel) < 24:  # a few pixels: the texture is averaged away at this distance
            gain = np.ones(len(sel), np.float32)
        else:
            fp = cv.footprint(world_dirs[sel], norms[sel], best[sel], n_world)
            gain = textured(cv.bank, prim.texture, u, v, fp, prim.texel, cv.domain, prim.contrast)
        albedo = np.asarray(prim.colour, np.float32)[None, :] * gain[:, None]
        shade = np.ones(len(sel), np.float32) if prim.emissive else cv.shade(n_world)
        r, c = rows.start + sel // width, cols.start + sel % width
        cv.colour[r, c] = albedo * shade[:, None]
        cv.depth[r, c] = best[sel]
        cv.ids[r, c] = obj.track_id


def visible_objects(world: World, pose: npt.NDArray[np.float64], time_s: float) -> list[SceneObject]:
    """Objects that exist at ``time_s`` and lie within the world's draw distance, nearest first."""
    return _within_reach(world.objects, world, pose, time_s)


def _within_reach(objects: tuple[SceneObject, ...], world: World, pose: npt.NDArray[np.float64],
                  time_s: float) -> list[SceneObject]:
    centre = pose[:3, 3]
    forward = pose[:3, 2]
    found = []
    for obj in objects:
        if not obj.mover.active(time_s):
            continue
        x, z = obj.mover.position(time_s)
        rel = np.array([x - centre[0], 0.0, z - centre[2]])
        dist = float(np.hypot(rel[0], rel[2]))
        reach = max(obj.model.dimensions) + 1.0
        if dist > world.max_distance or float(rel @ forward) < -reach:
            continue
        found.append((dist, obj.track_id, obj))
    return [o for _, _, o in sorted(found, key=lambda item: (item[0], item[1]))]


def _shade_ground(cv: _Canvas, shadows: ShadowMap) -> None:
    """Apply the shadow map to the pixels that show the ground."""
    if cv.ground is None:
        return
    pix, t, x, z = cv.ground
    still = cv.depth.reshape(-1)[pix] == t  # not covered by a wall or an object since
    apply_shadows(cv.colour.reshape(-1, 3), x[still], z[still], pix[still], shadows)


def shadows_at(world: World, pose: npt.NDArray[np.float64], time_s: float, domain: Domain) -> ShadowMap | None:
    """The ground shadow map of the objects near the camera at ``pose`` (shared by a rig's cameras)."""
    return shadow_map(visible_objects(world, pose, time_s), time_s, pose[:3, 3], domain, _corners_of)


def render(world: World, view: View, pose: npt.NDArray[np.float64], time_s: float, domain: Domain,
           shadows: ShadowMap | None = None) -> Layers:
    """Render the world from the camera at ``pose`` (camera->world (4, 4)) at time ``time_s``.

    ``shadows`` (from ``shadows_at``) darkens the ground; None draws no shadows.
    """
    bank = texture_bank(domain.texture_style)
    cv = _Canvas(view, np.asarray(pose, dtype=np.float64), domain, bank)
    _draw_planes(cv, world)
    walls = sorted((_wall_distance(w, cv.C), i) for i, w in enumerate(world.walls))
    for dist, i in walls:
        if dist > WALL_RANGE:
            break
        _draw_wall(cv, world.walls[i])
    own: dict[int, int] = {}
    for obj in visible_objects(world, _pose_of(cv), time_s):
        _draw_object(cv, obj, time_s, own)
    if world.scenery:
        for obj in _within_reach(world.scenery, world, _pose_of(cv), time_s):
            _draw_object(cv, obj, time_s, own)
    if shadows is not None:
        _shade_ground(cv, shadows)
    sky = ~np.isfinite(cv.depth)
    if sky.any():
        cv.colour[sky] = sky_colour(cv.dirs[sky], domain, bank)
    return Layers(colour=cv.colour, depth=cv.depth, ids=cv.ids, own=own, ray_norm=cv.ray_norm)


def _pose_of(cv: _Canvas) -> npt.NDArray[np.float64]:
    m = np.eye(4)
    m[:3, :3] = cv.R
    m[:3, 3] = cv.C
    return m
