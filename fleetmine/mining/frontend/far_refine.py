"""Far-range mask refinement: grow a far object's mask down to where it meets the ground.

At 30-60 m a pedestrian is 8-12 px wide and 20-30 px tall on KITTI, and a proposal has to match
its visible box with IoU >= 0.5. Every proposal generator keeps only points some way above the
ground (the ground grid's points above the plane, the far regions' ``height_band`` from 0.25 m),
and at 45 m 0.25 m is 4 px: the feet are cut off, and with a pixel or two of stereo fattening on
each side a correct proposal falls under 0.5. Objects stand on the ground, so the row where an
observation's footpoint projects is where its visible pixels end (unless something nearer hides
them, which the bottom row's disparity shows).

``extend_to_ground(frame, obs, config)``: for an observation at depth >= ``min_depth_m`` whose
mask ends above the image row of its footpoint (the position moved along the ground normal onto
the local ground) by at most ``max_gap_m`` (metres at its depth), the mask's lowest
``profile_rows`` rows (their union of columns) are repeated down to that row. Only the mask (and
so the box) changes; points, position and covariance stay those of the pixels with depth.

Near objects lose their bottom the same way (the ground grid keeps points from 0.1 m up: a traffic
cone's flat base plate, a bollard's foot), so the packaged configuration refines every stereo
proposal (``[frontend.far_proposals] refine_min_depth_m = 0``); the gap is in metres at the
object's depth, so it allows more rows near by.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fleetmine.core.errors import MiningError
from fleetmine.mining.types import FrameData, Mask, Observation

__all__ = ["FarRefineConfig", "extend_all_to_ground", "extend_to_ground", "ground_row", "ground_rows"]


@dataclass(frozen=True, kw_only=True)
class FarRefineConfig:
    """Far-range mask refinement (module docstring); lengths in metres."""

    min_depth_m: float = 25.0     # observations at least this far (position z) are refined; 0 = every observation
    max_gap_m: float = 0.0        # at most this far above the ground row a mask may end and still grow; 0 = off
    profile_rows: int = 2         # the mask's lowest rows whose columns are repeated downwards

    def __post_init__(self) -> None:
        if self.min_depth_m < 0 or self.max_gap_m < 0 or self.profile_rows < 1:
            raise MiningError(f"far refinement needs min_depth_m >= 0, max_gap_m >= 0 and profile_rows >= 1, got "
                              f"{self.min_depth_m}, {self.max_gap_m}, {self.profile_rows}.")


def ground_rows(frame: FrameData, positions: np.ndarray) -> np.ndarray:
    """(N,) image rows (fractional) of the ground points under (N, 3) camera-frame ``positions``
    (the local ground where the frame has a ground map), NaN where there is none."""
    p = np.asarray(positions, np.float64).reshape(-1, 3)
    ground = frame.ground
    if ground is None or len(p) == 0:
        return np.full(len(p), np.nan)
    plane = ground.distance(p)
    height = frame.ground_map.heights(p).astype(np.float64) if frame.ground_map is not None else plane
    height = np.where(np.isfinite(height), height, plane)
    foot = p - height[:, None] * np.asarray(ground.normal, np.float64)[None, :]
    cal = frame.calibration
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(foot[:, 2] > 1e-3, cal.cy + cal.fy * foot[:, 1] / foot[:, 2], np.nan)


def ground_row(frame: FrameData, position: np.ndarray) -> float:
    """Image row (fractional) of the ground point under one ``position`` (camera frame), or NaN."""
    return float(ground_rows(frame, position)[0])


def extend_all_to_ground(frame: FrameData, observations: list[Observation], config: FarRefineConfig) -> list[Observation]:
    """``extend_to_ground`` of every observation, with one ground look-up for all far ones."""
    if config.max_gap_m <= 0 or not observations:
        return observations
    z = np.array([float(o.position[2]) for o in observations])
    far = np.flatnonzero(z >= config.min_depth_m)
    if len(far) == 0:
        return observations
    rows = ground_rows(frame, np.stack([observations[i].position for i in far]))
    out = list(observations)
    for i, row in zip(far, rows, strict=True):
        out[i] = extend_to_ground(frame, observations[i], config, row=float(row))
    return out


def extend_to_ground(frame: FrameData, obs: Observation, config: FarRefineConfig, *,
                     row: float | None = None) -> Observation:
    """``obs`` with its mask grown down to its ground row (module docstring; ``row`` when known),
    or ``obs`` itself."""
    c = config
    z = float(obs.position[2])
    if c.max_gap_m <= 0 or not z >= c.min_depth_m or obs.mask.area == 0:
        return obs
    mask = obs.mask
    h_img = mask.image_size[0]
    bottom = mask.y0 + mask.crop.shape[0]                       # exclusive
    row = ground_row(frame, obs.position) if row is None else row
    if not np.isfinite(row):
        return obs
    target = min(int(np.floor(row)) + 1, h_img)                  # exclusive: the ground row is the last object row
    if target <= bottom:
        return obs
    if target - bottom > c.max_gap_m * frame.calibration.fy / z:
        return obs
    profile = mask.crop[-c.profile_rows:].any(axis=0)
    grown = np.vstack([mask.crop, np.repeat(profile[None, :], target - bottom, axis=0)])
    return replace(obs, mask=Mask(x0=mask.x0, y0=mask.y0, crop=grown, image_size=mask.image_size))
