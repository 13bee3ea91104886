"""Far-range stereo proposals in disparity (image) space, added to another generator's.

Beyond ~25 m a stereo object's SGBM points smear along the line of sight over metres (a car at
41 m from 35.6 to 47.2 m on RobotCar), so in the bird's-eye ground grid it falls under the
density threshold or joins its neighbours and the facade behind. In the image the same object is
a compact region of near-constant disparity (7-15 px on KITTI at 25-60 m). This step:

1. keeps pixels with depth in [``min_depth_m`` x ``depth_margin``, ``max_depth_m``] whose height
   above the (local) ground lies in ``height_band``;
2. disparity d = f b / z; a pixel is cut from the region graph where its right or lower neighbour
   is nearer by more than ``tolerance_px`` (the farther side of a disparity discontinuity is cut,
   so the nearer object keeps its edge pixels);
3. 4-connected components of the kept, uncut pixels (``cv2.connectedComponents``);
4. a component is a proposal when its mean disparity puts it at >= ``min_depth_m``, its metric box
   (pixel box x z / f) is within ``height_m`` x ``width_m`` and at most ``max_aspect`` times wider
   than tall, it fills >= ``min_fill`` of its box,
   has >= ``min_pixels`` pixels (at KITTI's focal length, scaled by (f / 721.5)^2) and does not
   touch the top image row (sky, facades, tree crowns);
5. proposals whose mask overlaps one of the base generator's by mask IoU > ``dedupe_iou`` are
   dropped; the rest get objectness ``score`` and go through the same geometric checks
   (``ObservationBuilder``).

With ``colour_tol`` > 0 (images with f >= ``colour_min_fx``) a further pass of steps 2-4 also cuts
between left-right neighbours whose colours differ by more than ``colour_tol`` and adds the
regions the first pass lacks: far pedestrians side by side, or before a facade at nearly their
disparity, are one disparity region but not one colour. With ``ground_gap_m`` > 0 the masks of
all proposals (base and far) at >= ``refine_min_depth_m`` grow down to their ground row
(``far_refine.py``).

Sensor-depth (RGB-D) frames are passed through unchanged. Switched by ``[frontend.far_proposals]
enabled`` in the mining configuration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import box_ioa_matrix, box_iou_matrix
from fleetmine.mining.frontend.far_head import FarHead, FarHeadConfig
from fleetmine.mining.frontend.far_refine import FarRefineConfig, extend_all_to_ground
from fleetmine.mining.frontend.far_split import FarSplitConfig, split_far
from fleetmine.mining.frontend.ground import heights_above_ground
from fleetmine.mining.frontend.observations import GeometryFilter, ObservationBuilder
from fleetmine.mining.types import FrameData, Observation, ProposalGenerator

__all__ = ["FarProposalConfig", "FarRegions", "WithFarProposals", "candidate_pixels", "colour_edges", "far_regions", "near_boxes",
           "row_band"]

F_REF = 721.5377  # KITTI focal length min_pixels is given at
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, kw_only=True)
class FarProposalConfig:
    """Far-range disparity-region proposals (module docstring); lengths in metres."""

    enabled: bool = False
    min_depth_m: float = 25.0
    max_depth_m: float = 60.0
    depth_margin: float = 0.85          # pixels from min_depth_m x this on take part (smeared objects)
    height_band: tuple[float, float] = (0.25, 4.5)  # above the local ground
    tolerance_px: float = 0.5           # neighbour disparity difference that still joins two pixels
    height_m: tuple[float, float] = (0.4, 4.0)
    width_m: tuple[float, float] = (0.2, 12.0)
    min_fill: float = 0.25              # component pixels / box area
    max_aspect: float = 4.0             # width / height (m): refuses verge and hedge strips (a bus side-on: 4)
    min_pixels: int = 40                # at KITTI focal length
    score: float = 0.6                  # objectness of a far proposal
    dedupe_iou: float = 0.5             # against the base generator's masks
    max_proposals: int = 40
    mask_closing_px: int = 2
    bin_px: float = 0.0                 # > 0: also cut where floor(d / bin_px) changes (ramps), in two passes
                                        # offset by half a bin; 0 = neighbour differences only
    height_stride: int = 2              # heights above ground on every 2nd row/column (each block shares it)
    colour_tol: float = 0.0             # > 0: a further pass also cuts between left-right neighbours whose colours
                                        # differ by more than this (sum of |RGB| differences); its new regions are added
    colour_min_fx: float = 480.0        # ... on images with a focal length of at least this (px): at KITTI's small size
                                        # (f 240 px) a far object is 3-4 px wide and colour edges only fragment it
    ground_gap_m: float = 0.0           # > 0 (0 = off): the masks of all proposals at >= refine_min_depth_m that end at
    refine_min_depth_m: float = 25.0    # most this many metres above their ground row grow down to it (far_refine.py)

    def __post_init__(self) -> None:
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise MiningError(f"far proposals need 0 < min_depth_m < max_depth_m, got {self.min_depth_m}, {self.max_depth_m}.")
        for name in ("height_band", "height_m", "width_m"):
            lo, hi = getattr(self, name)
            if not 0 <= lo < hi:
                raise MiningError(f"far proposals: {name} {getattr(self, name)} must be increasing and non-negative.")
        if not 0 <= self.colour_tol < 255:
            raise MiningError(f"far proposals need 0 <= colour_tol < 255, got {self.colour_tol}.")
        if self.tolerance_px <= 0 or self.min_pixels < 1 or self.max_proposals < 0:
            raise MiningError("far proposals need tolerance_px > 0, min_pixels >= 1 and max_proposals >= 0.")


@dataclass(frozen=True, kw_only=True, eq=False)
class FarRegions:
    """Accepted disparity regions of one frame: flat pixel indices, mean disparity, pixel box."""

    pixels: list[IntArray]
    disparity: npt.NDArray[np.float64]
    boxes: npt.NDArray[np.float64]      # (n, 4) x0, y0, x1, y1 (exclusive)


def far_regions(disparity: npt.NDArray[np.float32], candidate: npt.NDArray[np.bool_], *, fx: float, fy: float,
                focal_baseline: float, config: FarProposalConfig, top_row: int = 0,
                image: npt.NDArray[np.uint8] | None = None) -> FarRegions:
    """Regions of near-constant disparity among ``candidate`` pixels of an (H, W) disparity image
    (steps 2-4 of the module docstring); NaN disparities never take part. The image is rows
    ``top_row``... of the frame (a region touching frame row 0 is refused); pixel indices and
    boxes are of the given image. With ``config.colour_tol`` > 0 and the (H, W, 3) colour
    ``image``, a further pass cuts at colour edges too (``colour_edges``) and adds its regions."""
    def one_pass(bin_offset: float | None, edges: npt.NDArray[np.bool_] | None = None) -> FarRegions:
        return _regions_of_pass(disparity, candidate, fx=fx, fy=fy, focal_baseline=focal_baseline, config=config,
                                top_row=top_row, bin_offset=bin_offset, edges=edges)

    if config.bin_px <= 0:
        regions = one_pass(None)
    else:
        regions = _union(one_pass(0.0), one_pass(0.5 * config.bin_px), disparity.size)
    if config.colour_tol > 0 and image is not None:
        regions = _union(regions, one_pass(None, colour_edges(image, config.colour_tol)), disparity.size)
    return regions


def colour_edges(image: npt.NDArray[np.uint8], tol: float) -> npt.NDArray[np.bool_]:
    """(H, W - 1) flags: pixel x and x + 1 of a row differ in colour by more than ``tol`` (sum of
    |RGB| differences). A far pedestrian beside another, or before a facade at nearly its disparity,
    differs in colour where disparity cannot tell them apart."""
    diff = cv2.absdiff(image[:, 1:], image[:, :-1])
    return cv2.transform(diff, np.ones((1, 3), np.float32)) > tol  # the sum saturates at 255 > tol


def _union(first: FarRegions, second: FarRegions, size: int) -> FarRegions:
    """``first``'s regions plus those of ``second`` that no region of ``first`` covers (pixel IoU > 0.5);
    ``size`` = pixels of the image."""
    if not second.pixels:
        return first
    taken = np.zeros(size, np.int64)
    for k, p in enumerate(first.pixels):
        taken[p] = k + 1
    sizes = np.array([0] + [len(p) for p in first.pixels], np.float64)
    extra = []
    for k, p in enumerate(second.pixels):
        counts = np.bincount(taken[p], minlength=len(sizes))
        counts[0] = 0
        j = int(counts.argmax())
        if counts[j] == 0 or counts[j] / (len(p) + sizes[j] - counts[j]) <= 0.5:
            extra.append(k)
    return FarRegions(pixels=first.pixels + [second.pixels[k] for k in extra],
                      disparity=np.r_[first.disparity, second.disparity[extra]],
                      boxes=np.vstack([first.boxes.reshape(-1, 4), second.boxes[extra].reshape(-1, 4)]))


def _regions_of_pass(disparity: npt.NDArray[np.float32], candidate: npt.NDArray[np.bool_], *, fx: float, fy: float,
                     focal_baseline: float, config: FarProposalConfig, top_row: int,
                     bin_offset: float | None, edges: npt.NDArray[np.bool_] | None = None) -> FarRegions:
    c = config
    h, w = disparity.shape
    d = np.where(candidate, disparity, np.float32(np.nan)).astype(np.float32)
    valid = np.isfinite(d)
    cut = np.zeros((h, w), bool)
    q = None
    if bin_offset is not None:
        with np.errstate(invalid="ignore"):
            q = np.floor((np.nan_to_num(d) + np.float32(bin_offset)) * np.float32(1.0 / c.bin_px)).astype(np.int16)
    with np.errstate(invalid="ignore"):
        for a, b in (((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
                     ((slice(0, -1), slice(None)), (slice(1, None), slice(None)))):
            diff = d[b] - d[a]                      # > 0: the second pixel is nearer
            cut[a] |= diff > c.tolerance_px
            cut[b] |= diff < -c.tolerance_px
            if q is not None:
                step = q[b] != q[a]
                cut[a] |= step & (diff > 0)
                cut[b] |= step & (diff <= 0)
    keep = valid & ~cut
    colour_cut = None
    if edges is not None:  # colour edges between left-right neighbours: both pixels are cut, then re-attached
        colour_cut = np.zeros((h, w), bool)
        colour_cut[:, :-1] |= edges
        colour_cut[:, 1:] |= edges
        colour_cut &= keep
        keep &= ~colour_cut
    n, labels = cv2.connectedComponents(keep.astype(np.uint8), connectivity=4, ltype=cv2.CV_32S)  # stats: 3x slower
    if colour_cut is not None and edges is not None:
        _reattach(labels, colour_cut, edges)
    empty = FarRegions(pixels=[], disparity=np.zeros(0), boxes=np.zeros((0, 4)))
    if n <= 1:
        return empty
    flat_labels = labels.reshape(-1)
    members = np.flatnonzero(flat_labels)
    lab = flat_labels[members]
    area = np.bincount(lab, minlength=n).astype(np.float64)
    min_px = max(8, round(c.min_pixels * (fx / F_REF) ** 2))
    big = area >= min_px
    big[0] = False
    sel = big[lab]  # pixels of components large enough; boxes and disparities of those only
    members, lab = members[sel], lab[sel]
    if len(lab) == 0:
        return empty
    order = np.argsort(lab, kind="stable")
    members, lab = members[order], lab[order]
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    ids = lab[starts]
    rows, cols = np.divmod(members, w)
    x0, x1 = np.minimum.reduceat(cols, starts), np.maximum.reduceat(cols, starts) + 1
    y0, y1 = np.minimum.reduceat(rows, starts), np.maximum.reduceat(rows, starts) + 1
    count = area[ids]
    mean_d = np.add.reduceat(d.reshape(-1)[members].astype(np.float64), starts) / count
    z = focal_baseline / np.maximum(mean_d, 1e-6)
    bw, bh = (x1 - x0).astype(np.float64), (y1 - y0).astype(np.float64)
    width_m, height_m = bw * z / fx, bh * z / fy
    ok = ((z >= c.min_depth_m) & (z <= c.max_depth_m)
          & (width_m >= c.width_m[0]) & (width_m <= c.width_m[1])
          & (height_m >= c.height_m[0]) & (height_m <= c.height_m[1])
          & (count >= c.min_fill * bw * bh) & (width_m <= c.max_aspect * height_m) & (y0 + top_row > 0))
    chosen = np.flatnonzero(ok)
    if len(chosen) == 0:
        return empty
    chosen = chosen[np.argsort(-count[chosen], kind="stable")]
    ends = np.r_[starts[1:], len(members)]
    pixels = [members[starts[k]:ends[k]].astype(np.int64) for k in chosen]
    boxes = np.stack([x0[chosen], y0[chosen], x1[chosen], y1[chosen]], axis=1).astype(np.float64)
    return FarRegions(pixels=pixels, disparity=mean_d[chosen], boxes=boxes)


def _reattach(labels: npt.NDArray[np.int32], colour_cut: npt.NDArray[np.bool_], edges: npt.NDArray[np.bool_]) -> None:
    """Give a pixel cut by a colour edge on one side only the label of its neighbour on the other
    side (in place): the edge then runs between the two pixels, and an object keeps its edge columns."""
    h, w = labels.shape
    right_edge = np.zeros((h, w), bool)
    left_edge = np.zeros((h, w), bool)
    right_edge[:, :-1] = edges
    left_edge[:, 1:] = edges
    left_label = np.zeros_like(labels)
    right_label = np.zeros_like(labels)
    left_label[:, 1:] = labels[:, :-1]
    right_label[:, :-1] = labels[:, 1:]
    take_left = colour_cut & right_edge & ~left_edge & (left_label > 0)
    take_right = colour_cut & left_edge & ~right_edge & (right_label > 0)
    labels[take_left] = left_label[take_left]
    labels[take_right] = right_label[take_right]


def row_band(frame: FrameData, config: FarProposalConfig) -> tuple[int, int]:
    """Image rows [r0, r1) where a point at >= min_depth_m x depth_margin with a height in the band
    can appear (flat ground at the plane's camera height, raised by the terrain map; +-0.05 fy for
    pitch and slopes)."""
    c, cal, ground = config, frame.calibration, frame.ground
    h = frame.depth.shape[0]
    if ground is None:
        return 0, h
    z = c.min_depth_m * c.depth_margin
    camera_height = abs(float(ground.offset))
    rise = float(frame.ground_map.offset.max(initial=0.0)) if frame.ground_map is not None else 0.0
    top = cal.cy - cal.fy * (c.height_band[1] + rise - camera_height) / z - 0.05 * cal.fy
    bottom = cal.cy + cal.fy * (camera_height - c.height_band[0]) / z + 0.05 * cal.fy
    return max(0, int(np.floor(top))), min(h, int(np.ceil(bottom)) + 1)


def candidate_pixels(frame: FrameData, config: FarProposalConfig, rows: tuple[int, int] | None = None,
                     ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    """(disparity, candidate mask) of the image rows ``rows`` (default all) of a stereo frame:
    depth in range, height above the (local) ground in the band."""
    c = config
    r0, r1 = rows if rows is not None else (0, frame.depth.shape[0])
    z = frame.depth[r0:r1]
    fb = frame.calibration.fx * frame.baseline
    with np.errstate(invalid="ignore", divide="ignore"):
        in_range = (z >= c.min_depth_m * c.depth_margin) & (z <= c.max_depth_m / c.depth_margin)
        disparity = (np.float32(fb) / z).astype(np.float32)
    k = max(1, c.height_stride)  # heights on every k-th row and column, spread to the k x k block
    sub = in_range[::k, ::k]
    idx = np.flatnonzero(sub)
    if len(idx) == 0 or frame.ground is None:
        return disparity, np.zeros(z.shape, bool)
    height = heights_above_ground(frame.points[r0:r1:k, ::k].reshape(-1, 3)[idx], frame.ground, frame.ground_map)
    good = np.zeros(sub.shape, bool)
    with np.errstate(invalid="ignore"):
        good.reshape(-1)[idx] = (height > c.height_band[0]) & (height < c.height_band[1])
    if k > 1:
        good = np.repeat(np.repeat(good, k, axis=0), k, axis=1)[:z.shape[0], :z.shape[1]]
    return disparity, good & in_range


class WithFarProposals:
    """A ``ProposalGenerator``: the base generator's proposals plus far-range disparity regions
    that none of them covers (stereo frames only), by objectness, at most ``limit`` in all."""

    def __init__(self, base: ProposalGenerator, config: FarProposalConfig, *, geometry: GeometryFilter | None = None,
                 seed: int = 0, limit: int | None = None, split: FarSplitConfig | None = None,
                 head: FarHeadConfig | None = None) -> None:
        self.base = base
        self.config = config
        self.split = split  # far_split.py: pieces of far proposals, on top of the limit (off unless enabled)
        self.head = FarHead(head) if head is not None and head.enabled else None  # far_head.py: learned far boxes
        self.limit = limit  # at most this many proposals in all (the base generator's own limit)
        self.name = f"{base.name}+far"
        self.builder = ObservationBuilder(geometry, seed=seed)
        self.refine = FarRefineConfig(min_depth_m=config.refine_min_depth_m, max_gap_m=config.ground_gap_m)

    def far(self, frame: FrameData) -> list[Observation]:
        """The far-range observations of a stereo frame (before deduplication)."""
        c = self.config
        if frame.baseline <= 0 or frame.ground is None or c.max_proposals == 0:
            return []
        r0, r1 = row_band(frame, c)
        if r1 - r0 < 2:
            return []
        disparity, candidate = candidate_pixels(frame, c, (r0, r1))
        colour = c.colour_tol > 0 and frame.calibration.fx >= c.colour_min_fx
        regions = far_regions(disparity, candidate, fx=frame.calibration.fx, fy=frame.calibration.fy,
                              focal_baseline=frame.calibration.fx * frame.baseline, config=c, top_row=r0,
                              image=frame.image[r0:r1] if colour else None)
        if not regions.pixels:
            return []
        offset = r0 * frame.depth.shape[1]
        return self.builder.build_many(frame, [p + offset for p in regions.pixels], [c.score] * len(regions.pixels),
                                       limit=c.max_proposals, close_px=c.mask_closing_px)

    def prepare(self, frame: FrameData) -> dict[str, Any]:
        """The base generator's work ahead of ``propose`` (``ProposalGenerator``), if it has any, and
        the far head's boxes (stereo frames), with the head configuration they were found with."""
        prepare = getattr(self.base, "prepare", None)
        out = prepare(frame) if prepare is not None else {}
        if self.head is not None and frame.baseline > 0:
            out["far_head"] = (self.head.config, self.head.boxes(frame))
        return out

    def propose(self, frame: FrameData) -> list[Observation]:
        out = self._merged(frame)
        if self.split is not None and self.split.enabled and frame.baseline > 0:
            pieces = split_far(frame, out, self.split, self.builder)
            if pieces:  # by objectness, on top of the limit (at most split.max_per_frame of them): cut to the
                out = _by_score(out + pieces, None)  # limit, KITTI-like tuning seed 3 lost two far known objects
        if self.head is not None and frame.baseline > 0:
            learned = self.learned(frame, out)
            if learned:  # on top of the limit too (at most far_head.max_per_frame)
                out = _by_score(out + learned, None)
        return out

    def learned(self, frame: FrameData, existing: list[Observation]) -> list[Observation]:
        """The far head's observations (``far_head.py``) that no existing proposal covers."""
        assert self.head is not None
        c = self.head.config
        ahead = frame.prepared.get("far_head")
        boxes, scores = ahead[1] if ahead is not None and ahead[0] == c else self.head.boxes(frame)
        if len(boxes) == 0:
            return []
        pixel_sets, masks, kept = self.head.pixel_sets(frame, boxes)
        if not kept:
            return []
        built = self.builder.build_many(frame, pixel_sets, [float(scores[i]) * c.score_scale for i in kept],
                                        masks=masks, close_px=c.close_px)
        if self.refine.max_gap_m > 0 and built:
            built = extend_all_to_ground(frame, built, self.refine)
        if c.near_min_depth_m <= 0:
            return _uncovered(built, existing, c.dedupe_iou)
        far = [o for o in built if o.position[2] >= c.min_depth_m]
        near = [o for o in built if o.position[2] < c.min_depth_m]
        return _uncovered(far, existing, c.dedupe_iou) + near_boxes(frame, near, existing, boxes, c)

    def _merged(self, frame: FrameData) -> list[Observation]:
        """The base generator's proposals and the far regions none of them covers, by objectness."""
        base = self.base.propose(frame)
        if self.refine.max_gap_m > 0 and frame.baseline > 0:
            base = extend_all_to_ground(frame, base, self.refine)
        extra = self.far(frame)
        if not extra:
            return base
        if self.refine.max_gap_m > 0:
            extra = extend_all_to_ground(frame, extra, self.refine)
        return _by_score(base + _uncovered(extra, base, self.config.dedupe_iou), self.limit)


def near_boxes(frame: FrameData, near: list[Observation], existing: list[Observation], head_boxes: npt.NDArray[np.floating],
               config: FarHeadConfig) -> list[Observation]:
    """The head's observations nearer than ``min_depth_m`` that may be objects glued to a neighbour
    (``far_head.py``, near boxes): objectness >= ``near_min_score``, at most ``near_max_width_m`` wide,
    not inside a proposal that a head box confirms, and not covered (mask IoU > ``near_dedupe_iou``)."""
    c, fx = config, frame.calibration.fx
    kept = [o for o in near if o.score >= c.near_min_score
            and (c.near_max_width_m <= 0 or (o.box[2] - o.box[0]) * float(o.position[2]) / fx <= c.near_max_width_m)]
    if c.near_confirm_iou > 0 and kept and existing:
        ex = np.array([o.box for o in existing], np.float64).reshape(-1, 4)
        confirmed = ex[box_iou_matrix(ex, np.asarray(head_boxes, np.float64).reshape(-1, 4)).max(axis=1, initial=0.0)
                       >= c.near_confirm_iou]
        inside = box_ioa_matrix(np.array([o.box for o in kept]), confirmed).max(axis=1, initial=0.0) >= 0.5
        kept = [o for o, part in zip(kept, inside, strict=True) if not part]
    return _uncovered(kept, existing, c.near_dedupe_iou)


def _uncovered(extra: list[Observation], base: list[Observation], dedupe_iou: float) -> list[Observation]:
    """The observations of ``extra`` whose mask overlaps none of ``base``'s by mask IoU > ``dedupe_iou``."""
    boxes = np.array([o.box for o in base]).reshape(-1, 4)
    kept: list[Observation] = []
    for obs in extra:
        x0, y0, x1, y1 = obs.box
        near = np.flatnonzero((boxes[:, 0] < x1) & (boxes[:, 2] > x0) & (boxes[:, 1] < y1) & (boxes[:, 3] > y0))
        if all(obs.mask.iou(base[j].mask) <= dedupe_iou for j in near):
            kept.append(obs)
    return kept


def _by_score(observations: list[Observation], limit: int | None) -> list[Observation]:
    """The observations by objectness (stable, as generators give them), at most ``limit``."""
    order = sorted(range(len(observations)), key=lambda i: -observations[i].score)
    return [observations[i] for i in order[:limit]]
