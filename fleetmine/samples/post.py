"""Camera and atmosphere effects of a domain, applied to a linear render: fog, white balance,
exposure, saturation, vignetting, optical blur, gamma, sensor noise and 8-bit quantisation."""

from __future__ import annotations

from functools import cache

import numpy as np
import numpy.typing as npt

from fleetmine.samples.domain import Domain

__all__ = ["develop"]

F32 = npt.NDArray[np.float32]


@cache
def _gain(h: int, w: int, vignetting: float, cast: tuple[float, float, float], exposure: float) -> F32:
    """(H, W, 3) per-pixel gain: white balance x exposure x vignetting."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    vignette = (1.0 - vignetting * r2 / 2)[..., None]
    out = (vignette * np.asarray(cast, np.float32) * np.float32(exposure)).astype(np.float32)
    out.setflags(write=False)
    return out


@cache
def _gamma_lut(gamma: float) -> F32:
    """4096-entry table linear [0, 1] -> display levels [0, 255]."""
    return (np.linspace(0.0, 1.0, 4096) ** (1.0 / gamma) * 255.0).astype(np.float32)


_POOL_SIZE = 1 << 23


@cache
def _noise_pool() -> F32:
    """8 Mi standard-normal samples drawn once (fixed seed); frames take random windows of it."""
    return np.random.default_rng(0x6E015E).standard_normal(_POOL_SIZE, dtype=np.float32)


def _noise(rng: np.random.Generator, shape: tuple[int, ...]) -> F32:
    """Unit Gaussian noise of ``shape``: a window of the pool at an ``rng``-drawn offset
    (cheap, and independent per pixel within an image)."""
    n = int(np.prod(shape))
    if n > _POOL_SIZE // 2:
        return rng.standard_normal(shape, dtype=np.float32)
    start = int(rng.integers(0, _POOL_SIZE - n))
    return _noise_pool()[start:start + n].reshape(shape)


def develop(colour: F32, depth: F32, ray_norm: F32, domain: Domain, rng: np.random.Generator,
            scale: float = 1.0, gain: float = 1.0) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB from linear colour (H, W, 3), camera depth Z and |ray| (for distance).

    ``scale`` is the image size relative to full size (blur is given in full-size pixels).
    ``rng`` draws the sensor noise, so each camera of each frame gets its own noise; ``gain`` is
    the camera's own exposure gain.
    """
    import cv2

    img = colour.astype(np.float32, copy=True)
    if domain.fog_density > 0:
        dist = np.where(np.isfinite(depth), depth * ray_norm, np.float32(1e6))
        keep = np.exp(-np.float32(domain.fog_density) * dist)[..., None].astype(np.float32)
        img = img * keep + np.asarray(domain.fog_colour, np.float32) * (1 - keep)
    if domain.saturation != 1.0:
        grey = img.mean(axis=2, keepdims=True)
        img = grey + (img - grey) * np.float32(domain.saturation)
    img *= _gain(img.shape[0], img.shape[1], domain.vignetting, domain.colour_cast, domain.exposure * gain)
    sigma = domain.blur_sigma * scale
    if sigma > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    img = _gamma_lut(domain.gamma)[(np.clip(img, 0.0, 1.0) * np.float32(4095.0) + np.float32(0.5)).astype(np.int16)]
    if domain.noise_sigma > 0 or domain.shot_noise > 0:
        std = np.sqrt(np.float32(domain.noise_sigma ** 2) + np.float32(domain.shot_noise ** 2) * img)
        img = img + std * _noise(rng, img.shape)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)
