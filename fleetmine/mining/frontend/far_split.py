"""Far-range sub-proposals: pieces of a far proposal that may be one object of several.

At 30-60 m a pedestrian is 8-12 px wide on KITTI; two walking side by side, a cyclist beside a
row of cones, or a pedestrian before a facade at nearly its disparity (8.3 vs 7.1 px) are one
disparity region, and its box is too large for either object (box IoU < 0.5). CAMOT treats
proposals as hypotheses and lets the tracklet stage and the CRF selection choose, so this step
keeps the region and ADDS its pieces:

1. proposals at ``min_depth_m``-``max_depth_m`` (position z) at least ``min_width_m`` wide
   (box width x z / fx) are split along image columns;
2. per mask column: the top row, the count of pixels with depth and their median disparity;
   columns are cut apart where the top row steps by more than ``step_m`` (metres at the
   proposal's depth), the median disparity by more than ``disparity_step_px``, or the count falls
   below ``valley`` x the smaller of the fullest columns on either side (a gap between objects);
3. every run of columns between cuts (a segment) and every two adjacent segments is a piece when it
   is ``piece_width_m`` wide; its mask is the proposal's mask on those columns, its points the
   pixels with depth within ``depth_tol_px`` of the piece's median disparity;
4. pieces go through the same geometric checks (``ObservationBuilder``) and the far mask
   refinement (``far_refine``), with objectness ``score_factor`` x the parent's; at most
   ``max_pieces`` per proposal and ``max_per_frame`` per frame, none whose box overlaps a
   proposal's by box IoU > ``dedupe_iou``.

Stereo frames only (``WithFarProposals`` calls it); switched by ``[frontend.far_split] enabled``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import box_iou_matrix
from fleetmine.mining.frontend.far_refine import FarRefineConfig, extend_all_to_ground
from fleetmine.mining.frontend.observations import ObservationBuilder
from fleetmine.mining.types import FrameData, Mask, Observation

__all__ = ["FarSplitConfig", "column_segments", "split_far"]


@dataclass(frozen=True, kw_only=True)
class FarSplitConfig:
    """Far-range sub-proposals (module docstring); lengths in metres."""

    enabled: bool = False
    min_depth_m: float = 25.0
    max_depth_m: float = 60.0
    min_width_m: float = 0.8            # proposals at least this wide are split
    step_m: float = 0.3                 # top-row step between neighbouring columns that cuts them apart
    disparity_step_px: float = 0.6      # column-median disparity step that cuts
    valley: float = 0.5                 # a column with fewer pixels than this x the smaller of the fullest columns on
                                        # its left and on its right is a gap (0 = off)
    piece_width_m: tuple[float, float] = (0.15, 2.5)
    depth_tol_px: float = 1.0           # a piece's points: pixels within this disparity of its median
    score_factor: float = 0.9
    max_pieces: int = 6
    max_per_frame: int = 30
    dedupe_iou: float = 0.8             # box IoU with an existing proposal above which a piece is dropped
    pairs: bool = True                  # also two adjacent segments together
    ground_gap_m: float = 0.3           # far_refine's max_gap_m for the pieces (0 = no growth)

    def __post_init__(self) -> None:
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise MiningError(f"far split needs 0 < min_depth_m < max_depth_m, got {self.min_depth_m}, {self.max_depth_m}.")
        lo, hi = self.piece_width_m
        if not 0 <= lo < hi:
            raise MiningError(f"far split: piece_width_m {self.piece_width_m} must be increasing and non-negative.")
        if self.step_m <= 0 or self.disparity_step_px <= 0 or not 0 <= self.valley < 1:
            raise MiningError("far split needs step_m > 0, disparity_step_px > 0 and 0 <= valley < 1.")
        if self.max_pieces < 0 or self.max_per_frame < 0:
            raise MiningError("far split needs max_pieces >= 0 and max_per_frame >= 0.")


def column_segments(top: npt.NDArray[np.float64], count: npt.NDArray[np.float64], disparity: npt.NDArray[np.float64],
                    *, step_px: float, disparity_step_px: float, valley: float) -> list[tuple[int, int]]:
    """Runs [a, b) of columns between cuts (module docstring step 2) of one mask's per-column
    ``top`` row, pixel ``count`` and median ``disparity`` (NaN where a column has no depth)."""
    n = len(count)
    if n == 0:
        return []
    left_max = np.maximum.accumulate(count)
    right_max = np.maximum.accumulate(count[::-1])[::-1]
    gap = count <= 0
    if valley > 0 and n > 2:
        side = np.minimum(np.r_[0.0, left_max[:-1]], np.r_[right_max[1:], 0.0])
        gap |= count < valley * side
    with np.errstate(invalid="ignore"):
        cut = (np.abs(np.diff(top)) > step_px) | (np.abs(np.diff(disparity)) > disparity_step_px)  # between x, x + 1
    segments = []
    start = None
    for x in range(n):
        if gap[x]:
            if start is not None:
                segments.append((start, x))
            start = None
            continue
        if start is None:
            start = x
        elif cut[x - 1]:
            segments.append((start, x))
            start = x
    if start is not None:
        segments.append((start, n))
    return segments


def _pieces(frame: FrameData, obs: Observation, config: FarSplitConfig) -> list[tuple[Mask, npt.NDArray[np.intp]]]:
    """(mask, flat pixel indices with depth) of each piece of one far observation."""
    c, cal, mask = config, frame.calibration, obs.mask
    z = float(obs.position[2])
    crop = mask.crop
    h, w = crop.shape
    if w * z / cal.fx < c.min_width_m:
        return []
    depth = frame.depth[mask.y0:mask.y0 + h, mask.x0:mask.x0 + w]
    fb = cal.fx * frame.baseline
    with np.errstate(invalid="ignore", divide="ignore"):
        disp = np.where(crop & np.isfinite(depth) & (depth > 0), fb / depth, np.nan)
    valid = np.isfinite(disp)
    count = valid.sum(axis=0).astype(np.float64)
    has = crop.any(axis=0)
    top = np.where(has, crop.argmax(axis=0), h).astype(np.float64)
    med = np.full(w, np.nan)
    cols = np.flatnonzero(count > 0)
    if len(cols):  # per-column nanmedian (NaNs sort last), 3x faster than np.nanmedian on these small crops
        ordered = np.sort(disp[:, cols], axis=0)
        k = count[cols].astype(np.int64)
        at = np.arange(len(cols))
        med[cols] = 0.5 * (ordered[(k - 1) // 2, at] + ordered[k // 2, at])
    segments = column_segments(top, count, med, step_px=c.step_m * cal.fy / z,
                               disparity_step_px=c.disparity_step_px, valley=c.valley)
    spans = list(segments)
    if c.pairs:
        spans += [(a, d) for (a, _), (_, d) in zip(segments[:-1], segments[1:], strict=True)]
    out = []
    lo, hi = c.piece_width_m[0] * cal.fx / z, c.piece_width_m[1] * cal.fx / z
    for a, b in spans:
        if not lo <= b - a <= hi or (a == 0 and b == w):
            continue
        part = disp[:, a:b]
        ok = np.isfinite(part)
        if ok.sum() < 2:
            continue
        centre = np.median(part[ok])
        keep = ok & (np.abs(part - centre) <= c.depth_tol_px)
        rows, xs = np.nonzero(keep)
        if len(rows) == 0:
            continue
        sub = crop[:, a:b]
        used = np.flatnonzero(sub.any(axis=1))
        piece = Mask(x0=mask.x0 + a, y0=mask.y0 + int(used[0]), crop=sub[used[0]:used[-1] + 1].copy(),
                     image_size=mask.image_size)
        pixels = (rows + mask.y0) * mask.image_size[1] + (xs + mask.x0 + a)
        out.append((piece, pixels.astype(np.intp)))
        if len(out) >= c.max_pieces:
            break
    return out


def split_far(frame: FrameData, observations: list[Observation], config: FarSplitConfig,
              builder: ObservationBuilder) -> list[Observation]:
    """The new sub-proposals of a stereo frame's ``observations`` (module docstring), not including them."""
    c = config
    if not c.enabled or frame.baseline <= 0 or c.max_per_frame == 0 or not observations:
        return []
    masks, pixel_sets, scores = [], [], []
    for obs in observations:
        z = float(obs.position[2])
        if not c.min_depth_m <= z <= c.max_depth_m:
            continue
        for piece, pixels in _pieces(frame, obs, c):
            masks.append(piece)
            pixel_sets.append(pixels)
            scores.append(obs.score * c.score_factor)
    if not masks:
        return []
    new = builder.build_many(frame, pixel_sets, scores, masks=masks)
    if c.ground_gap_m > 0:
        new = extend_all_to_ground(frame, new, FarRefineConfig(min_depth_m=c.min_depth_m, max_gap_m=c.ground_gap_m))
    existing = np.array([o.box for o in observations], np.float64).reshape(-1, 4)
    kept: list[Observation] = []
    for obs in new:
        box = np.array([obs.box], np.float64)
        if box_iou_matrix(box, existing).max(initial=0.0) > c.dedupe_iou:
            continue
        kept.append(obs)
        existing = np.vstack([existing, box])
        if len(kept) >= c.max_per_frame:
            break
    return kept
