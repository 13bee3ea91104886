"""Albedo (linear RGB) of the static surfaces: street ground, floor, ceiling, walls and sky.

Every function takes world-surface coordinates in metres plus the pixel footprint on the surface
(metres) that selects the texture blur level, and returns (N, 3) float32 colours.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from fleetmine.samples.domain import Domain
from fleetmine.samples.scene import GroundStyle, Wall
from fleetmine.samples.textures import TextureBank, mip_level

__all__ = ["ceiling_albedo", "ground_albedo", "sky_colour", "textured", "wall_albedo"]

F32 = npt.NDArray[np.float32]


def textured(bank: TextureBank, name: str, u: F32, v: F32, footprint: F32, texel: float, domain: Domain,
              contrast: float = 1.0) -> F32:
    texel = texel * domain.texture_scale
    level = mip_level(footprint, texel)
    tex = bank.sample(bank.index[name], u / np.float32(texel), v / np.float32(texel), level)
    return np.clip(1.0 + 1.4 * contrast * domain.texture_contrast * tex, 0.05, 3.0).astype(np.float32)


def _hash(*ints: npt.NDArray[np.int64]) -> npt.NDArray[np.float32]:
    """Deterministic pseudo-random value in [0, 1) per integer tuple."""
    h = np.zeros_like(ints[0], dtype=np.uint64)
    for i, v in enumerate(ints):
        h ^= (v.astype(np.int64).astype(np.uint64) + np.uint64(0x9E3779B9 * (i + 1))) * np.uint64(0x85EBCA77C2B2AE63)
        h ^= h >> np.uint64(29)
    return ((h & np.uint64(0xFFFFFF)).astype(np.float32) / np.float32(0x1000000))


_EDGES = np.array([-7.68, -7.5, 1.75, 3.5, 3.68], np.float32)
"""Street zone borders across the road (world x): sidewalk | kerb | road | bike lane | kerb | sidewalk."""


_VERGE = (-11.5, 8.0)
"""Outer edges of the sidewalks (world x); beyond them lies grass when ``GroundStyle.verge`` is set."""


def ground_albedo(style: GroundStyle, x: F32, z: F32, footprint: F32, bank: TextureBank, domain: Domain) -> F32:
    """Street: asphalt lanes, red bike lane, kerbs, paved sidewalks, lane markings, zebra crossings.
    Airport: large floor tiles with a carpet runner."""
    if style.kind == "airport":
        return _floor_albedo(style, x, z, footprint, bank, domain)
    zone = np.digitize(x, _EDGES)
    palette = np.array([style.sidewalk, style.kerb, style.road, style.bike_lane, style.kerb, style.sidewalk],
                       np.float32)
    colour = palette[zone]
    road = np.flatnonzero((zone == 2) | (zone == 3))
    side = np.flatnonzero((zone != 2) & (zone != 3))
    xr, zr = x[road], z[road]
    mark = (np.abs(xr + 1.75) < 0.07) & (np.mod(zr, 12.0) < 4.0)
    mark |= (np.abs(xr - 1.75) < 0.08) | (np.abs(xr + 5.25) < 0.07)
    mark |= (np.abs(xr + 6.35) < 0.05) & (np.mod(zr, 6.0) < 0.8)
    for cz in style.crosswalks:
        mark |= (np.abs(zr - cz) < 2.0) & (xr > -5.25) & (xr < 1.75) & (np.mod(xr, 1.0) < 0.5)
    colour[road[mark]] = style.marking
    gain = np.empty(len(x), np.float32)
    if len(road):
        gain[road] = textured(bank, "asphalt", xr, zr, footprint[road], 0.008, domain)
    if len(side):
        gain[side] = textured(bank, "paving", x[side], z[side], footprint[side], 0.0125, domain)
    if style.verge is not None:
        grass = np.flatnonzero((x > _VERGE[1]) | (x < _VERGE[0]))
        colour[grass] = style.verge
        gain[grass] = textured(bank, "foliage", x[grass], z[grass], footprint[grass], 0.01, domain, 0.6)
    return colour * gain[:, None]


def _floor_albedo(style: GroundStyle, x: F32, z: F32, footprint: F32, bank: TextureBank, domain: Domain) -> F32:
    colour = np.empty((len(x), 3), np.float32)
    colour[:] = style.floor
    tile_i, tile_j = np.floor(x / 0.96).astype(np.int64), np.floor(z / 0.96).astype(np.int64)
    checker = ((tile_i + tile_j) & 1) == 1
    colour[checker] *= np.float32(0.85)
    carpet = np.abs(x) < 1.0
    colour[carpet] = style.carpet
    gain = textured(bank, "floor_tiles", x, z, footprint, 0.0075, domain)
    gain[carpet] = textured(bank, "fabric", x[carpet], z[carpet], footprint[carpet], 0.004, domain)
    return colour * gain[:, None]


def ceiling_albedo(style: GroundStyle, x: F32, z: F32, footprint: F32, bank: TextureBank,
                   domain: Domain) -> tuple[F32, npt.NDArray[np.bool_]]:
    """(albedo, emissive mask): acoustic panels with rows of light fixtures."""
    colour = np.empty((len(x), 3), np.float32)
    colour[:] = style.ceiling
    colour *= textured(bank, "panel", x, z, footprint, 0.01, domain)[:, None]
    lamp = (np.mod(z, 4.0) < 1.2) & (np.mod(x + 0.4, 3.0) < 0.8)
    colour[lamp] = (1.6, 1.55, 1.4)
    return colour, lamp


def wall_albedo(wall: Wall, s: F32, h: F32, footprint: F32, bank: TextureBank, domain: Domain) -> F32:
    """Facade / indoor wall at position ``s`` along it and ``h`` metres above the ground."""
    colour = np.empty((len(s), 3), np.float32)
    colour[:] = wall.colour
    gain = textured(bank, wall.texture, s, h, footprint, wall.texel, domain, wall.contrast)
    colour *= gain[:, None]
    q = h / np.float32(wall.floor_height)
    floor_f = np.floor(q)
    fh = q - floor_f
    r = s / np.float32(wall.window_pitch)
    bay_f = np.floor(r)
    fs = r - bay_f
    floor, bay = floor_f.astype(np.int64), bay_f.astype(np.int64)
    b0 = int(bay.min()) if len(bay) else 0
    bays = np.arange(b0, int(bay.max()) + 1 if len(bay) else 1, dtype=np.int64)
    seed = np.full_like(bays, wall.seed)
    per_bay = _hash(bays, seed)[bay - b0]  # hash per bay / floor cell, looked up per pixel
    if wall.pattern in ("windows", "shops"):
        floors = np.arange(0, int(floor.max()) + 1 if len(floor) else 1, dtype=np.int64)
        cells = _hash(np.repeat(bays, len(floors)), np.tile(floors, len(bays)), np.repeat(seed, len(floors)))
        lit = cells.reshape(len(bays), len(floors))[bay - b0, np.maximum(floor, 0)]
        upper = floor >= 1
        window = (fs > 0.25) & (fs < 0.75) & (fh > 0.3) & (fh < 0.8) & upper & (h < wall.height - 0.8)
        if wall.pattern == "shops":
            window |= (floor == 0) & (fh > 0.12) & (fh < 0.85) & (fs > 0.08) & (fs < 0.92)
        else:
            window |= (floor == 0) & (fh > 0.05) & (fh < 0.7) & (fs > 0.4) & (fs < 0.6) & (per_bay < 0.3)
        frame = window & upper & ~((fs > 0.27) & (fs < 0.73) & (fh > 0.33) & (fh < 0.77))
        glass = np.asarray(wall.window_colour, np.float32)[None, :] * (0.6 + 0.8 * lit[window, None])
        colour[window] = glass
        colour[window & (lit > 0.9)] = (0.6, 0.5, 0.3)
        colour[frame] = np.asarray(wall.colour, np.float32) * 1.25
    elif wall.pattern == "posters":
        poster = (fs > 0.2) & (fs < 0.55) & (h > 0.9) & (h < 2.3) & (per_bay < 0.6)
        tints = np.stack([_hash(bays, seed, seed + k) for k in range(3)], axis=1)
        colour[poster] = (0.1 + 0.8 * tints[bay[poster] - b0]) * gain[poster, None]
        band = (h > 2.7) & (h < 3.3)
        colour[band] = np.asarray((0.12, 0.14, 0.18), np.float32) * gain[band, None]
    return colour


def sky_colour(dirs: F32, domain: Domain, bank: TextureBank) -> F32:
    """Sky colour (N, 3) for world directions (N, 3): a gradient plus clouds at infinity."""
    norm = np.linalg.norm(dirs, axis=1)
    elevation = np.clip(-dirs[:, 1] / norm, 0.0, 1.0)
    mix = np.sqrt(elevation)[:, None]
    top, horizon = np.asarray(domain.sky_top, np.float32), np.asarray(domain.sky_horizon, np.float32)
    colour = horizon * (1 - mix) + top * mix
    up = np.maximum(-dirs[:, 1], 1e-3)
    u, v = dirs[:, 0] / up * 40.0, dirs[:, 2] / up * 40.0
    level = np.full(len(u), 4, np.int64)
    cloud = np.clip(bank.sample(bank.index["plaster"], u, v, level) * 2.5 + 0.2, 0.0, 1.0)
    cloud *= np.clip(elevation * 8, 0, 1)
    return (colour * (1 - 0.6 * cloud[:, None]) + 0.9 * cloud[:, None]).astype(np.float32)
