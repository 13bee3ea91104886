"""Domain knobs of the synthetic world: lighting, colour cast, fog, noise, blur and texture style.

A ``Domain`` changes how a drive *looks*, never what is in it: the same seed renders the same
objects at the same places in every domain, so a domain gap can be measured in isolation.
Colours are linear RGB in [0, 1]; the light direction is in the world frame (x right, y down,
z along the road), pointing from a surface towards the light.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from types import MappingProxyType

__all__ = ["DOMAINS", "Domain"]

RGB = tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class Domain:
    """How a drive looks.

    Attributes:
        name: preset name (free text for custom domains).
        light_direction: world direction towards the sun/key light (normalised when used).
        ambient, diffuse: shading = albedo * (ambient + diffuse * max(0, n . l)).
        sky_top, sky_horizon: sky colours (linear RGB) at the zenith and at the horizon.
        colour_cast: per-channel gain applied to the whole image (white balance).
        exposure: global gain before the gamma curve.
        gamma: display gamma (output = linear ** (1 / gamma)).
        saturation: 1 keeps colours, < 1 washes them out.
        fog_density: extinction per metre (0 = clear air); fog_colour the airlight colour.
        noise_sigma: additive Gaussian sensor noise, in 8-bit grey levels.
        shot_noise: signal-dependent noise, sigma = shot_noise * sqrt(level) in grey levels.
        blur_sigma: Gaussian optical blur in pixels at full size (scaled with the image).
        vignetting: relative darkening at the image corners (0 = none).
        texture_contrast: multiplies the amplitude of every procedural texture.
        texture_scale: multiplies the size of texture features (> 1 = coarser).
        texture_style: ``clean`` or ``worn`` (worn adds stains and cracks to the ground and walls).
        shadows: objects cast shadows on the ground (along ``light_direction``).
        camera_gain_jitter: each camera of a rig gets a fixed gain in 1 +- this (unequal exposure).
    """

    name: str
    light_direction: tuple[float, float, float] = (-0.4, -0.8, 0.35)
    ambient: float = 0.45
    diffuse: float = 0.75
    sky_top: RGB = (0.35, 0.55, 0.9)
    sky_horizon: RGB = (0.78, 0.85, 0.95)
    colour_cast: RGB = (1.0, 1.0, 1.0)
    exposure: float = 1.0
    gamma: float = 2.2
    saturation: float = 1.0
    fog_density: float = 0.0
    fog_colour: RGB = (0.75, 0.78, 0.82)
    noise_sigma: float = 2.0
    shot_noise: float = 0.25
    blur_sigma: float = 0.6
    vignetting: float = 0.15
    texture_contrast: float = 1.0
    texture_scale: float = 1.0
    texture_style: str = "clean"
    shadows: bool = True
    camera_gain_jitter: float = 0.03

    def with_(self, **changes: object) -> Domain:
        """A copy with some fields changed (``DOMAINS['default'].with_(noise_sigma=0)``)."""
        return replace(self, **changes)  # type: ignore[arg-type]


DOMAINS = MappingProxyType({
    "default": Domain(name="default"),
    "dusk": Domain(
        name="dusk", light_direction=(-0.9, -0.15, 0.4), ambient=0.22, diffuse=0.55,
        sky_top=(0.18, 0.16, 0.35), sky_horizon=(0.95, 0.55, 0.3), colour_cast=(1.12, 0.9, 0.7),
        exposure=0.85, saturation=0.9, noise_sigma=4.5, shot_noise=0.45, blur_sigma=0.8,
        vignetting=0.3),
    "overcast_blue": Domain(
        name="overcast_blue", light_direction=(0.0, -1.0, 0.1), ambient=0.7, diffuse=0.3,
        sky_top=(0.7, 0.74, 0.8), sky_horizon=(0.82, 0.85, 0.88), colour_cast=(0.85, 0.95, 1.15),
        saturation=0.6, fog_density=0.006, fog_colour=(0.72, 0.76, 0.82), noise_sigma=2.5,
        texture_contrast=0.8, texture_style="worn"),
    "sunny_worn": Domain(
        name="sunny_worn", light_direction=(0.5, -0.7, -0.3), ambient=0.35, diffuse=1.0,
        colour_cast=(1.05, 1.0, 0.92), exposure=1.05, saturation=1.15, noise_sigma=1.5,
        blur_sigma=0.5, texture_contrast=1.25, texture_scale=1.4, texture_style="worn"),
    "foggy": Domain(
        name="foggy", light_direction=(0.0, -1.0, 0.0), ambient=0.65, diffuse=0.25,
        sky_top=(0.8, 0.8, 0.82), sky_horizon=(0.85, 0.85, 0.86), saturation=0.7,
        fog_density=0.03, fog_colour=(0.82, 0.82, 0.84), noise_sigma=3.0, blur_sigma=0.9),
    "clean": Domain(name="clean", noise_sigma=0.0, shot_noise=0.0, blur_sigma=0.0, vignetting=0.0,
                    camera_gain_jitter=0.0),
})
"""Named presets; ``default`` has noise and blur on (so stereo is realistic), ``clean`` has none."""
