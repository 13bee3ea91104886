"""Vectorised ray / primitive intersection in object coordinates.

Rays are ``o + t * d`` with one origin ``o`` (3,) (or per-ray origins (N, 3)) and directions
``d`` (N, 3) whose camera-frame z component is 1, so ``t`` is the camera depth Z. Misses are
``inf``. All arithmetic is float32 for speed; distances up to a few hundred metres keep
millimetre precision.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from fleetmine.samples.scene import BOX, ELLIPSOID, FRUSTUM, WHEEL, Primitive

__all__ = ["intersect", "normals"]

F32 = npt.NDArray[np.float32]
EPS = np.float32(1e-3)
INF = np.float32(np.inf)


def _split(o: npt.NDArray, d: F32) -> tuple:
    o = np.asarray(o, dtype=np.float32)
    if o.ndim == 1:
        return o[0], o[1], o[2], d[:, 0], d[:, 1], d[:, 2]
    return o[:, 0], o[:, 1], o[:, 2], d[:, 0], d[:, 1], d[:, 2]


def _box(prim: Primitive, ox, oy, oz, dx, dy, dz) -> F32:
    c, h = prim.centre, prim.size
    t_near = None
    t_far = None
    for oc, dc, cc, hc in ((ox, dx, c[0], h[0]), (oy, dy, c[1], h[1]), (oz, dz, c[2], h[2])):
        inv = np.float32(1.0) / dc
        t1 = (np.float32(cc - hc) - oc) * inv
        t2 = (np.float32(cc + hc) - oc) * inv
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        t_near = lo if t_near is None else np.maximum(t_near, lo)
        t_far = hi if t_far is None else np.minimum(t_far, hi)
    hit = (t_far >= t_near) & (t_near > EPS)
    return np.where(hit, t_near, INF)


def _frustum(centre: tuple[float, float, float], size: tuple[float, float, float],
             ox, oy, oz, dx, dy, dz) -> F32:
    """Vertical truncated cone; size = (r_bottom, half height, r_top), y down."""
    cx, cy, cz = centre
    r_b, hh, r_t = size
    y_top, y_bot = cy - hh, cy + hh
    k = np.float32((r_b - r_t) / (2 * hh))
    a = np.float32(r_t - k * y_top)
    px, pz = ox - np.float32(cx), oz - np.float32(cz)
    ra = a + k * oy
    qa = dx * dx + dz * dz - k * k * dy * dy
    qb = 2 * (px * dx + pz * dz - k * ra * dy)
    qc = px * px + pz * pz - ra * ra
    disc = qb * qb - 4 * qa * qc
    sq = np.sqrt(np.maximum(disc, 0))
    best = np.full(np.broadcast(dx, ox).shape, INF, dtype=np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        for sign in (-1, 1):
            t = (-qb + sign * sq) / (2 * qa)
            y = oy + t * dy
            ok = (disc >= 0) & (t > EPS) & (y >= y_top) & (y <= y_bot) & (ra + k * t * dy >= 0)
            best = np.where(ok & (t < best), t, best)
        for y_cap, r_cap in ((y_top, r_t), (y_bot, r_b)):
            t = (np.float32(y_cap) - oy) / dy
            hx, hz = px + t * dx, pz + t * dz
            ok = (t > EPS) & (hx * hx + hz * hz <= np.float32(r_cap * r_cap))
            best = np.where(ok & (t < best), t, best)
    return best


def _ellipsoid(prim: Primitive, ox, oy, oz, dx, dy, dz) -> F32:
    (cx, cy, cz), (rx, ry, rz) = prim.centre, prim.size
    px, py, pz = (ox - np.float32(cx)) / np.float32(rx), (oy - np.float32(cy)) / np.float32(ry), (oz - np.float32(cz)) / np.float32(rz)
    ex, ey, ez = dx / np.float32(rx), dy / np.float32(ry), dz / np.float32(rz)
    qa = ex * ex + ey * ey + ez * ez
    qb = 2 * (px * ex + py * ey + pz * ez)
    qc = px * px + py * py + pz * pz - 1
    disc = qb * qb - 4 * qa * qc
    t = (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * qa)
    return np.where((disc >= 0) & (t > EPS), t, INF).astype(np.float32)


def intersect(prim: Primitive, o: npt.NDArray, d: F32) -> F32:
    """Ray parameter t (N,) of the first hit of each ray with ``prim``; inf for a miss."""
    ox, oy, oz, dx, dy, dz = _split(o, d)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if prim.kind == BOX:
            return _box(prim, ox, oy, oz, dx, dy, dz)
        if prim.kind == FRUSTUM:
            return _frustum(prim.centre, prim.size, ox, oy, oz, dx, dy, dz)
        if prim.kind == WHEEL:  # swap y and z: a cylinder along z
            (cx, cy, cz), (r, _, hw) = prim.centre, prim.size
            return _frustum((cx, cz, cy), (r, hw, r), ox, oz, oy, dx, dz, dy)
        if prim.kind == ELLIPSOID:
            return _ellipsoid(prim, ox, oy, oz, dx, dy, dz)
    raise ValueError(f"unknown primitive kind {prim.kind}")


def normals(prim: Primitive, p: F32) -> F32:
    """Unit outward normals (N, 3) at surface points ``p`` (N, 3) of ``prim`` (object coordinates)."""
    c = np.asarray(prim.centre, dtype=np.float32)
    q = p - c
    if prim.kind == BOX:
        rel = np.abs(q) / np.asarray(prim.size, dtype=np.float32)
        axis = np.argmax(rel, axis=1)
        n = np.zeros_like(p)
        n[np.arange(len(p)), axis] = np.sign(q[np.arange(len(p)), axis])
        return n
    if prim.kind == ELLIPSOID:
        n = q / np.asarray(prim.size, dtype=np.float32) ** 2
    elif prim.kind in (FRUSTUM, WHEEL):
        ax = 1 if prim.kind == FRUSTUM else 2
        r_b, hh, r_t = prim.size if prim.kind == FRUSTUM else (prim.size[0], prim.size[2], prim.size[0])
        k = (r_b - r_t) / (2 * hh)
        radial = [i for i in range(3) if i != ax]
        rad = np.sqrt(q[:, radial[0]] ** 2 + q[:, radial[1]] ** 2)
        n = np.zeros_like(p)
        n[:, radial[0]] = q[:, radial[0]]
        n[:, radial[1]] = q[:, radial[1]]
        n[:, ax] = -k * rad
        cap = np.abs(np.abs(q[:, ax]) - hh) < 1e-3 * max(hh, 0.05)
        n[cap] = 0
        n[cap, ax] = np.sign(q[cap, ax])
    else:
        raise ValueError(f"unknown primitive kind {prim.kind}")
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
