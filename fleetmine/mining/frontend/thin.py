"""Thin upright proposals narrowed to the columns the image shows them in (issue 12, session 24).

Stereo block matching fattens an object at its depth edges by about half a block per side, and an
object in front of a facade at nearly its own depth takes facade pixels too: a pole or a bollard
3-7 px wide at 30-60 m becomes a proposal 2-3 times its width, whose box misses IoU 0.5 however
well its height fits. The image still shows where the object is: a band of columns whose colour
differs, row by row, from the columns on either side of it.

For a stereo proposal at ``min_depth_m`` or farther that is narrow at its depth (box width x depth
/ fx <= ``max_width_m``) and upright (box height >= ``min_aspect`` x its width), every band of
columns ``[a, b)`` inside its box is scored by its *contrast*. In each row, that is the smaller of
the two colour distances (RGB, Euclidean) between the band's mean and the mean of the ``flank_px``
columns left of it, and right of it (one side only at the image's edge). The band's contrast is the
median (``row_quantile``) of those over the rows, and with ``halves`` the smaller of the medians of
the box's upper and of its lower half: a pole stands out over its whole height, one leg of a walker
only below the body. The best band is grown over the columns next to it whose colour lies within half
its contrast of its own (median over rows: the object's anti-aliased edges, a half-maximum rule) and
padded by ``pad_px`` columns on each side (a thin object's edges lie inside the columns beside its
fully covered ones). It becomes the mask's columns (each mask row filled across it), and the points
that project outside it are dropped (the position, footpoint and covariance follow the points left), when

* the box is at least ``min_band_aspect`` x as tall as the band is wide (before the padding),
* the band is more than ``min_cut_px`` (at KITTI's focal length) narrower than the box,
* its contrast is >= ``min_contrast``,
* and >= ``min_texture_ratio`` x the texture around it (the median colour distance between
  horizontally neighbouring pixels of the box and its flanks: in fine texture or noise some narrow
  band always stands out a little),
* and >= ``min_gain`` x the contrast of the whole box: a box that already fits its object stands out
  from its flanks as a whole, and one whose band is a stripe of a wider object (a pedestrian's dark
  coat) does not gain enough over it.

The extent stays that of the proposal. RGB-D proposals are not changed (sensor depth does not fatten
edges the same way). Off by default (``ThinConfig``); on in the packaged configuration, whose
``[frontend.thin]`` entry holds the figures.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import MiningError
from fleetmine.mining.frontend.observations import stereo_covariances
from fleetmine.mining.frontend.proposals import F_REF  # KITTI's focal length: min_cut_px is given at it
from fleetmine.mining.types import FrameData, Mask, Observation

__all__ = ["ThinConfig", "best_band", "narrow_thin"]


@dataclass(frozen=True, kw_only=True)
class ThinConfig:
    """Narrowing of thin upright stereo proposals (module docstring); off by default."""

    enabled: bool = False
    min_depth_m: float = 30.0     # proposals nearer than this are kept as they are
    max_width_m: float = 1.2      # box width at the proposal's depth
    min_aspect: float = 4.0       # box height / width
    min_band_aspect: float = 5.0  # box height / the band's width (before padding)
    row_quantile: float = 0.5     # the quantile of the rows' contrasts that is the band's contrast
    halves: bool = True           # ... the smaller of those of the box's upper and lower half
    max_width_px: int = 48        # boxes wider than this are never searched (cost)
    flank_px: int = 2             # background columns on each side of a band
    min_cut_px: float = 2.0       # the band is more than this much narrower than the box (at KITTI's fx)
    min_contrast: float = 15.0    # RGB distance, 0-441
    min_texture_ratio: float = 2.0  # band contrast / the texture (neighbouring columns' colour distance)
    min_gain: float = 1.5         # band contrast / whole-box contrast
    pad_px: int = 1               # columns added on each side of the band (its edges' partly covered pixels)

    def __post_init__(self) -> None:
        if self.max_width_m <= 0 or self.min_aspect <= 0 or self.flank_px < 1 or self.max_width_px < 3:
            raise MiningError("[frontend.thin] max_width_m and min_aspect must be > 0, flank_px >= 1 and "
                              f"max_width_px >= 3; got {self.max_width_m}, {self.min_aspect}, {self.flank_px}, "
                              f"{self.max_width_px}.")
        if not 0 < self.row_quantile <= 1 or self.min_depth_m < 0 or self.min_band_aspect < 0:
            raise MiningError("[frontend.thin] row_quantile must lie in (0, 1], min_depth_m and min_band_aspect be >= 0; "
                              f"got {self.row_quantile}, {self.min_depth_m}, {self.min_band_aspect}.")
        if self.pad_px < 0:
            raise MiningError(f"[frontend.thin] pad_px must be >= 0, not {self.pad_px}.")
        if self.min_cut_px < 1 or self.min_contrast < 0 or self.min_gain < 1 or self.min_texture_ratio < 0:
            raise MiningError("[frontend.thin] min_cut_px must be >= 1, min_contrast and min_texture_ratio >= 0, "
                              f"min_gain >= 1; got {self.min_cut_px}, {self.min_contrast}, {self.min_texture_ratio}, "
                              f"{self.min_gain}.")


def best_band(image: npt.NDArray[np.uint8], box: tuple[int, int, int, int], flank_px: int,
              row_quantile: float = 0.5, halves: bool = False) -> tuple[int, int, float, float, float] | None:
    """The band of columns ``[a, b)`` (image columns) inside ``box = (x0, y0, x1, y1)`` of highest
    contrast (module docstring; the ``row_quantile`` of the rows' contrasts), its contrast, the whole
    box's and the texture (the median colour distance between horizontal neighbours over the box and
    its flanks); None when the box has fewer than two columns or rows, or no flank column (a box as
    wide as the image)."""
    x0, y0, x1, y1 = box
    width = image.shape[1]
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    c0, c1 = max(x0 - flank_px, 0), min(x1 + flank_px, width)
    rows = image[y0:y1, c0:c1].astype(np.float32)
    if rows.ndim == 2:
        rows = rows[..., None]
    prefix = np.zeros((rows.shape[0], rows.shape[1] + 1, rows.shape[2]), np.float32)
    np.cumsum(rows, axis=1, out=prefix[:, 1:])
    a, b = np.triu_indices(x1 - x0 + 1, k=1)  # every band a < b of the box's columns, local to the box
    a, b = a + (x0 - c0), b + (x0 - c0)      # local to the crop
    n_cols = rows.shape[1]
    lo, hi = np.maximum(a - flank_px, 0), np.minimum(b + flank_px, n_cols)
    band = (prefix[:, b] - prefix[:, a]) / (b - a)[None, :, None]
    left_n, right_n = a - lo, hi - b
    if not ((left_n > 0) | (right_n > 0)).all():
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        left = (prefix[:, a] - prefix[:, lo]) / left_n[None, :, None]
        right = (prefix[:, hi] - prefix[:, b]) / right_n[None, :, None]
    d_left = np.where(left_n > 0, np.linalg.norm(band - left, axis=2), np.inf)
    d_right = np.where(right_n > 0, np.linalg.norm(band - right, axis=2), np.inf)
    per_row = np.minimum(d_left, d_right)
    if halves and len(per_row) >= 4:  # the band must stand out in the upper and in the lower half of the box
        mid = len(per_row) // 2
        contrast = np.minimum(np.quantile(per_row[:mid], row_quantile, axis=0), np.quantile(per_row[mid:], row_quantile, axis=0))
    else:
        contrast = np.quantile(per_row, row_quantile, axis=0)
    whole = int(np.flatnonzero((a == x0 - c0) & (b == x1 - c0))[0])
    k = int(np.argmax(contrast))
    lo_col, hi_col = int(a[k]), int(b[k])
    # grow over the object's anti-aliased edge columns: those whose colour lies within half the band's
    # contrast of the band's, row by row (median over rows; a half-maximum edge)
    mean = band[:, k][:, None, :]
    closeness = np.median(np.linalg.norm(rows - mean, axis=2), axis=0)
    half = 0.5 * float(contrast[k])
    while lo_col > x0 - c0 and closeness[lo_col - 1] <= half:
        lo_col -= 1
    while hi_col < x1 - c0 and closeness[hi_col] <= half:
        hi_col += 1
    texture = float(np.median(np.linalg.norm(np.diff(rows, axis=1), axis=2)))
    return lo_col + c0, hi_col + c0, float(contrast[k]), float(contrast[whole]), texture


def _narrowed(obs: Observation, a: int, b: int, frame: FrameData) -> Observation:
    """``obs`` with its mask's rows filled across columns ``[a, b)`` only, its points outside them dropped and
    its position (the median of the points left), footpoint and covariance from those (3 or more)."""
    m = obs.mask
    rows = np.flatnonzero(m.crop.any(axis=1))
    crop = np.zeros((int(rows[-1]) - int(rows[0]) + 1, b - a), bool)
    crop[rows - rows[0]] = True
    mask = Mask(x0=a, y0=m.y0 + int(rows[0]), crop=crop, image_size=m.image_size)
    cal, pts = frame.calibration, obs.points
    u = cal.project(pts)[:, 0]
    inside = (u >= a - 0.5) & (u < b - 0.5)
    if np.count_nonzero(inside) < 3:
        return replace(obs, mask=mask)
    points = np.ascontiguousarray(pts[inside])
    position = np.median(points, axis=0).astype(np.float64)  # the object's own points: no facade beside it
    footpoint = frame.ground.project(position) if frame.ground is not None else obs.footpoint
    covariance = stereo_covariances(position[None], cal, frame.baseline,
                                    pixel_variance=max(frame.disparity_sigma_px, 1e-3))[0]
    return replace(obs, mask=mask, points=points, position=position, footpoint=footpoint, covariance=covariance)


def _thin_band(obs: Observation, frame: FrameData, config: ThinConfig, cut: float) -> tuple[int, int] | None:
    """The padded band ``[a, b)`` that ``obs`` is narrowed to, or None when a limit keeps it as it is
    (module docstring); ``cut`` is ``min_cut_px`` at the frame's focal length."""
    x0, y0, x1, y1 = (int(v) for v in obs.box)
    w, h, z = x1 - x0, y1 - y0, float(obs.position[2])
    if not (3 <= w <= config.max_width_px and h >= config.min_aspect * w
            and w * z / frame.calibration.fx <= config.max_width_m and z >= config.min_depth_m):
        return None
    found = best_band(frame.image, (x0, y0, x1, y1), config.flank_px, config.row_quantile, config.halves)
    if found is None:
        return None
    a, b, contrast, whole, texture = found
    upright = h >= config.min_band_aspect * (b - a)
    a, b = max(a - config.pad_px, x0), min(b + config.pad_px, x1)
    stands_out = (contrast >= config.min_contrast and contrast >= config.min_gain * whole
                  and contrast >= config.min_texture_ratio * texture)
    return (a, b) if upright and b - a < w - cut and stands_out else None


def narrow_thin(observations: Sequence[Observation], frame: FrameData, config: ThinConfig) -> list[Observation]:
    """``observations`` with the thin upright stereo ones narrowed (module docstring), in order."""
    if not config.enabled or frame.baseline <= 0:
        return list(observations)
    cut = config.min_cut_px * frame.calibration.fx / F_REF
    out: list[Observation] = []
    for obs in observations:
        band = _thin_band(obs, frame, config, cut)
        out.append(obs if band is None else _narrowed(obs, *band, frame))
    return out
