"""Procedural, tileable textures with a blur pyramid, sampled in world / object coordinates.

Every texture is a periodic N x N intensity map (mean ~0.5) made with FFT-filtered noise and
simple patterns (bricks, tiles, weave). Because surfaces are textured in *world or object
coordinates*, both cameras of a stereo rig see the same texture on the same surface point.
Each texture carries ``LEVELS`` pre-blurred copies (a mip pyramid kept at full resolution) so a
distant surface samples a blurred level instead of aliasing.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np
import numpy.typing as npt

__all__ = ["LEVELS", "SIZE", "TEXTURES", "TextureBank", "texture_bank"]

SIZE = 256
LEVELS = 7
F32 = npt.NDArray[np.float32]


def _freq() -> npt.NDArray[np.float64]:
    f = np.fft.fftfreq(SIZE)
    return np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)


def _noise(rng: np.random.Generator, beta: float, fmin: float = 1.0 / SIZE, fmax: float = 0.5) -> F32:
    """Periodic 1/f^beta noise between fmin and fmax cycles/texel, normalised to mean 0, std 1."""
    fr = _freq()
    amp = np.where((fr >= fmin) & (fr <= fmax), np.maximum(fr, 1e-6) ** (-beta / 1.0), 0.0)
    spec = np.fft.fft2(rng.standard_normal((SIZE, SIZE))) * amp
    out = np.real(np.fft.ifft2(spec))
    out = (out - out.mean()) / (out.std() + 1e-9)
    return out.astype(np.float32)


def _grid(cells_u: int, cells_v: int, offset_rows: bool) -> tuple[F32, npt.NDArray[np.int64]]:
    """(distance to the nearest cell border in texels, cell index) of a cells_u x cells_v grid."""
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    ch, cw = SIZE / cells_v, SIZE / cells_u
    row = np.floor(yy / ch)
    shift = (row % 2) * (cw / 2) if offset_rows else 0.0
    xs = (xx + shift) % SIZE
    col = np.floor(xs / cw)
    du = np.minimum(xs - col * cw, (col + 1) * cw - xs)
    dv = np.minimum(yy - row * ch, (row + 1) * ch - yy)
    return np.minimum(du, dv), (row * cells_u + col).astype(np.int64)


def _cell_values(rng: np.random.Generator, index: npt.NDArray[np.int64], spread: float) -> F32:
    values = rng.normal(0.0, spread, int(index.max()) + 1).astype(np.float32)
    return values[index]


def _asphalt(rng: np.random.Generator) -> F32:
    speck = (rng.random((SIZE, SIZE)) > 0.985).astype(np.float32) * 1.5
    return 0.55 * _noise(rng, 0.6, 0.05) + 0.35 * _noise(rng, 1.6, 1 / 64, 0.05) + speck


def _paving(rng: np.random.Generator) -> F32:
    dist, idx = _grid(8, 8, offset_rows=True)
    grout = np.clip(1.6 - dist, 0, 1) * -2.2
    return grout + _cell_values(rng, idx, 0.5) + 0.6 * _noise(rng, 0.9, 0.03)


def _plaster(rng: np.random.Generator) -> F32:
    return 0.45 * _noise(rng, 1.5, 1 / 64, 0.1) + 0.8 * _noise(rng, 0.5, 0.08)


def _brick(rng: np.random.Generator) -> F32:
    dist, idx = _grid(4, 16, offset_rows=True)
    mortar = np.clip(1.5 - dist, 0, 1) * -2.5
    return mortar + _cell_values(rng, idx, 0.45) + 0.5 * _noise(rng, 0.7, 0.05)


def _metal(rng: np.random.Generator) -> F32:
    return 0.5 * _noise(rng, 2.0, 1 / 128, 0.05) + 0.45 * _noise(rng, 0.3, 0.1)


def _fabric(rng: np.random.Generator) -> F32:
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    weave = np.sin(xx * np.pi / 2) * np.sin(yy * np.pi / 2)
    return 0.5 * weave + 0.7 * _noise(rng, 1.2, 1 / 64) + 0.4 * _noise(rng, 0.4, 0.1)


def _foliage(rng: np.random.Generator) -> F32:
    blobs = _noise(rng, 0.8, 0.02, 0.2)
    return np.tanh(2.0 * blobs) * 1.2 + 0.4 * _noise(rng, 0.3, 0.2)


def _wood(rng: np.random.Generator) -> F32:
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    warp = 6.0 * _noise(rng, 2.0, 1 / 256, 0.02)
    return np.sin((yy + warp) * 2 * np.pi / 16) * 0.8 + 0.5 * _noise(rng, 0.6, 0.05)


def _floor_tiles(rng: np.random.Generator) -> F32:
    dist, idx = _grid(4, 4, offset_rows=False)
    grout = np.clip(1.5 - dist, 0, 1) * -2.0
    veins = np.tanh(3 * _noise(rng, 1.6, 1 / 64, 0.1)) * 0.35
    return grout + _cell_values(rng, idx, 0.25) + veins + 0.5 * _noise(rng, 0.4, 0.1)


def _panel(rng: np.random.Generator) -> F32:
    dist, idx = _grid(2, 4, offset_rows=False)
    seam = np.clip(1.2 - dist, 0, 1) * -2.5
    return seam + _cell_values(rng, idx, 0.2) + 0.25 * _noise(rng, 1.4, 1 / 64, 0.05) + 0.45 * _noise(rng, 0.4, 0.08)


def _skin(rng: np.random.Generator) -> F32:
    return 0.5 * _noise(rng, 1.5, 1 / 64, 0.2)


TEXTURES: dict[str, Callable[[np.random.Generator], F32]] = {
    "asphalt": _asphalt, "paving": _paving, "plaster": _plaster, "brick": _brick, "metal": _metal,
    "fabric": _fabric, "foliage": _foliage, "wood": _wood, "floor_tiles": _floor_tiles,
    "panel": _panel, "skin": _skin,
}
"""Texture name -> generator of a zero-mean periodic pattern."""


def _wear(rng: np.random.Generator) -> F32:
    stains = np.clip(_noise(rng, 2.2, 1 / 256, 0.05) - 0.8, 0, None) * -0.9
    cracks = np.clip(np.abs(_noise(rng, 1.4, 1 / 64, 0.1)) - 0.06, None, 0) * 8.0
    return (stains + cracks).astype(np.float32)


def _pyramid(base: F32) -> F32:
    """(LEVELS, SIZE, SIZE): level l blurred by a periodic Gaussian of sigma 0.6 * 2**l texels."""
    fr = _freq()
    spec = np.fft.fft2(base)
    levels = [np.real(np.fft.ifft2(spec * np.exp(-2 * (np.pi * fr * 0.6 * 2.0 ** level) ** 2)))
              for level in range(LEVELS)]
    return np.stack(levels).astype(np.float32)


def _atlas(data: F32) -> tuple[F32, int]:
    """Tiles (K, L, S, S) laid out in a square atlas; each tile padded by one wrapped texel."""
    tiles = data.reshape(-1, SIZE, SIZE)
    cols = int(np.ceil(np.sqrt(len(tiles))))
    rows = int(np.ceil(len(tiles) / cols))
    step = SIZE + 2
    atlas = np.zeros((rows * step, cols * step), np.float32)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        atlas[r * step:(r + 1) * step, c * step:(c + 1) * step] = np.pad(tile, 1, mode="wrap")
    return atlas, cols


class TextureBank:
    """All textures of one style, stacked as (len(TEXTURES), LEVELS, SIZE, SIZE) float32.

    Values are zero-mean with a standard deviation of about 0.25 at level 0.
    """

    def __init__(self, style: str) -> None:
        rng = np.random.default_rng(20260601)
        maps = []
        for name, make in TEXTURES.items():
            base = make(rng)
            base = (base - base.mean()) / (base.std() + 1e-9) * 0.25
            if style == "worn" and name in ("asphalt", "paving", "plaster", "brick", "panel", "floor_tiles"):
                base = base + 0.25 * _wear(rng)
            maps.append(_pyramid(base.astype(np.float32)))
        self.names = tuple(TEXTURES)
        self.index = {name: i for i, name in enumerate(self.names)}
        self.data = np.ascontiguousarray(np.stack(maps))
        self.atlas, cols = _atlas(self.data)
        tiles = np.arange(self.data.shape[0] * LEVELS)
        self._tile_x = ((tiles % cols) * (SIZE + 2) + 1).astype(np.float32)
        self._tile_y = ((tiles // cols) * (SIZE + 2) + 1).astype(np.float32)

    def sample(self, tex: npt.NDArray[np.integer] | int, u: F32, v: F32,
               level: npt.NDArray[np.integer] | int) -> F32:
        """Bilinear lookup of texture ``tex`` at texel coordinates (u, v) and pyramid ``level``.

        ``u``, ``v`` are (N,) float32; ``tex`` and ``level`` scalars or (N,). Coordinates wrap.
        Uses ``cv2.remap`` on an atlas whose tiles carry a one-texel wrapped border.
        """
        import cv2

        n = u.shape[0]
        if n == 0:
            return np.zeros(0, np.float32)
        tile = np.asarray(tex, dtype=np.intp) * LEVELS + np.asarray(level, dtype=np.intp)
        ox = self._tile_x[tile]
        oy = self._tile_y[tile]
        inv = np.float32(1.0 / SIZE)
        u = u - np.float32(0.5)
        v = v - np.float32(0.5)
        mx = u - np.floor(u * inv) * SIZE + ox
        my = v - np.floor(v * inv) * SIZE + oy
        pad = (-n) % 1024
        if pad:
            mx = np.concatenate([mx, np.zeros(pad, np.float32)])
            my = np.concatenate([my, np.zeros(pad, np.float32)])
        out = cv2.remap(self.atlas, mx.astype(np.float32).reshape(-1, 1024), my.astype(np.float32).reshape(-1, 1024),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(-1)[:n]


@cache
def texture_bank(style: str = "clean") -> TextureBank:
    """The (cached, deterministic) texture bank of a style."""
    return TextureBank(style)


def mip_level(footprint_m: F32, texel_m: float) -> npt.NDArray[np.int64]:
    """Pyramid level for a pixel footprint (metres on the surface) and a texel size (metres)."""
    ratio = np.maximum(footprint_m / texel_m, 1e-6)
    return np.clip(np.floor(np.log2(ratio) + 0.7), 0, LEVELS - 1).astype(np.int64)
