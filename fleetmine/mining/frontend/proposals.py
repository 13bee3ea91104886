"""Category-agnostic proposals: the weight-free multi-scale ground-grid clustering (default) and
a registry of pluggable generators (``PROPOSAL_GENERATORS``).

Ground-grid clustering, after Osep et al. ICRA 2016 (tracking.md section 3 and 4.4):

1. keep cloud points whose height above ground is in ``height_band`` (``indoor_height_band`` for
   sensor-depth frames, below the ceiling);
2. project them onto the ground plane; BEV grid of ``cell_m`` cells; each point adds
   ``max(1, z log2 z)`` (z = camera depth, compensates stereo sparsity), scaled to the camera's
   focal length; divide by ``density_norm``, clip to 1, zero cells below ``noise_threshold``;
3. for three anisotropic kernel families (r, r), (r/2, r), (r, r/2) at scales k r: Gaussian blur,
   support = blurred > ``support_threshold``, 8-connected components (>= ``min_component_cells``),
   quick-shift modes inside each component (each cell links to its 3x3 maximum);
4. every component and mode is a cluster: its points -> 2D box, kept if it has enough points and
   points / box area > ``min_box_density``;
5. clusters of all passes are merged when both ground-box and image-box IoU exceed ``merge_iou``;
   the number of passes a proposal survives (scale persistence) gives its objectness
   ``1 - exp(-persistence / persistence_scale)``, damped for clusters longer than ``max_object_m``;
6. mask = the cluster's pixels (organised cloud), closed morphologically and trimmed by
   ``edge_trim_px`` horizontally (SGBM fattens objects at depth edges); geometric checks; at most
   ``max_proposals`` by objectness.

Deviations from ciwt's defaults (each a ProposalConfig field, measured on the synthetic street):
height band 6 m (poles, signs), scales (0.5, 1, 2) instead of 1..10, merge IoU 0.7, the finest
member instead of the union represents a merged proposal, wide kernels run on a 2x coarser grid.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import MiningError
from fleetmine.core.geometry import box_iou_matrix
from fleetmine.mining.frontend.ground import ground_axes
from fleetmine.mining.frontend.observations import DetachedRule, GeometryFilter, ObservationBuilder, SplitRule
from fleetmine.mining.frontend.options import options_into
from fleetmine.mining.types import FrameData, Observation, ProposalGenerator

__all__ = ["PROPOSAL_GENERATORS", "GroundGridProposals", "ProposalConfig", "ground_axes", "large_components",
           "make_proposal_generator", "options_into"]

log = logging.getLogger(__name__)
IntArray = npt.NDArray[np.int64]
F_REF = 721.5377  # KITTI focal length the density constants were tuned for


@dataclass(frozen=True, kw_only=True)
class ProposalConfig:
    """Ground-grid proposal parameters (ciwt defaults unless noted; lengths in metres)."""

    height_band: tuple[float, float] = (0.1, 6.0)  # ciwt: 3.0; street poles and signs reach 4-6 m
    indoor_height_band: tuple[float, float] = (0.1, 2.6)  # sensor-depth (RGB-D) frames: stay below the ceiling
    lateral_range_m: float = 40.0
    depth_range_m: float = 60.0
    cell_m: float = 0.1
    density_norm: float = 1500.0
    noise_threshold: float = 0.2
    kernel_radius_cells: float = 2.0
    scales: tuple[float, ...] = (0.5, 1.0, 2.0)  # ciwt: 1..10 (0.5 separates thin neighbours)
    support_threshold: float = 0.02
    coarse_sigma_cells: float = 2.0  # passes with both sigmas >= this run on a 2x coarser grid
    min_component_cells: int = 10
    quickshift: bool = True  # stereo frames; the mining default.toml turns it off (quick-shift fragments)
    indoor_quickshift: bool = True  # sensor-depth (RGB-D) frames: modes separate objects standing close together
    min_points: int = 100  # at KITTI focal length; scaled by (fx / 721.5)^2, floor 15
    min_box_density: float = 0.2
    merge_iou: float = 0.7  # ciwt: 0.8; 0.7 merges more near-duplicates, raising persistence of stable clusters
    persistence_scale: float = 2.0  # objectness = 1 - exp(-passes survived / persistence_scale)
    merge_union: bool = False  # ciwt unions the merged clusters' points; the finest member gives tighter boxes
    max_proposals: int = 300
    max_object_m: float = 12.0  # objectness decays for clusters longer than this (walls, hedges)
    mask_closing_px: int = 2
    edge_trim_px: int = 3  # horizontal mask erosion against stereo edge fattening (at KITTI focal length)
    stride: int = 1  # use every stride-th pixel row/column of the cloud
    structure_height_m: float = 0.0  # fleetmine: also cluster a map without "structure" cells (walls, facades):
                                     # cells where > structure_fraction of the points are higher than this; 0 = off
    structure_fraction: float = 0.3
    structure_scales: tuple[float, ...] = (0.25,)  # blur scales of the passes on the structure-free map
    stray_row_radius: int = 0  # fleetmine: trim mask columns held only by <= this many rows in a row (0 = off;
    stray_max_px: int = 5      # observations.trim_stray_rows), at most stray_max_px per side; both at KITTI focal
                               # length; stereo frames only (sensor-depth frames: not measured, left as they were)
    detached_gap_px: int = 0   # fleetmine: drop the sparse runs of mask rows detached by > this many empty rows above
    detached_max_share: float = 0.1  # the mask's main part: < this share of its pixels and < detached_max_fill x the
    detached_max_fill: float = 0.2   # main part's median row width per row (observations.trim_detached_rows; 0 = off;
                               # the gap at KITTI focal length; stereo frames only)
    detached_sides: bool = False  # with detached_gap_px: the same for runs of columns on either side (per column,
                                  # the main part's median column height; observations.trim_detached_columns)
    split_step: float = 0.0    # fleetmine: a mask whose top edge steps by >= this fraction of its height between
    split_min_px: int = 4      # two runs of >= split_min_px columns (at KITTI focal length; and >= 15 % of its width)
    split_score: float = 1.0   # also gives its two sides as proposals scoring split_score x its score (glued
                               # neighbours; frontend/glued.py); 0 = off; stereo frames only
    split_depth: int = 1       # the sides are split again, up to this many splits in a row
    split_flatness: float = 2.0  # the step must be >= this x the top edge's 10-90 % spread on each side (0: any)
    split_max_focal_baseline: float = 0.0  # only on rigs with f b (px m) up to this (short baselines); 0 = any rig

    def __post_init__(self) -> None:
        for band in (self.height_band, self.indoor_height_band):
            if not 0 <= band[0] < band[1]:
                raise MiningError(f"height band {band} must be increasing and non-negative.")
        if self.cell_m <= 0 or self.lateral_range_m <= 0 or self.depth_range_m <= 0:
            raise MiningError("the ground grid needs positive cell size and ranges.")
        if not self.scales or min(self.scales) <= 0:
            raise MiningError(f"scales {self.scales} must be a non-empty list of positive factors.")
        if self.max_proposals < 1 or self.stride < 1:
            raise MiningError("max_proposals and stride must be at least 1.")
        if not (0.0 <= self.split_step < 1.0 and self.split_min_px >= 1 and 0.0 < self.split_score <= 1.0
                and self.split_depth >= 1 and self.split_flatness >= 0 and self.split_max_focal_baseline >= 0):
            raise MiningError(f"split_step must be in [0, 1), split_min_px >= 1, split_score in (0, 1], split_depth >= 1, "
                              f"split_flatness and split_max_focal_baseline >= 0, got {self.split_step}, "
                              f"{self.split_min_px}, {self.split_score}, {self.split_depth}, {self.split_flatness}, "
                              f"{self.split_max_focal_baseline}.")
        if self.stray_row_radius < 0 or self.stray_max_px < 0:
            raise MiningError(f"stray_row_radius and stray_max_px must be >= 0, got {self.stray_row_radius}, {self.stray_max_px}.")
        if self.detached_gap_px < 0 or not 0.0 <= self.detached_max_share <= 1.0 or self.detached_max_fill < 0:
            raise MiningError(f"detached_gap_px must be >= 0, detached_max_share in [0, 1] and detached_max_fill >= 0, "
                              f"got {self.detached_gap_px}, {self.detached_max_share}, {self.detached_max_fill}.")


@dataclass(frozen=True, kw_only=True, eq=False)
class _Grid:
    """Points of one frame binned into BEV cells; pixels sorted by cell."""

    shape: tuple[int, int]          # (rows = depth, cols = lateral)
    row_offset: int                 # first grid row (depth) kept by the crop
    density: npt.NDArray[np.float32]
    cell_of_sorted: IntArray        # cell index per sorted point
    pixels_sorted: IntArray         # flat pixel index per sorted point
    cell_start: IntArray            # (n_cells + 1,) offsets into the sorted arrays
    cell_rmin: IntArray             # per cell: pixel row/col extremes (for 2D boxes)
    cell_rmax: IntArray
    cell_cmin: IntArray
    cell_cmax: IntArray
    structure_free: npt.NDArray[np.float32] | None = None  # density with structure cells zeroed

    @cached_property
    def counts(self) -> IntArray:
        """Points per cell (computed once per grid: every blur pass labels the same cells)."""
        return np.diff(self.cell_start)

    @cached_property
    def occupied(self) -> IntArray:
        """Flat indices of the cells with points and a density above the noise floor."""
        return np.flatnonzero((self.counts > 0) & (self.density.reshape(-1) > 0))


@dataclass(frozen=True, kw_only=True, eq=False)
class _Clusters:
    """Candidate clusters of one pass: cell members and boxes."""

    cells: list[IntArray]
    bev: npt.NDArray[np.float64]    # (n, 4) row0, col0, row1, col1 (inclusive-exclusive)
    img: npt.NDArray[np.float64]    # (n, 4) x0, y0, x1, y1 pixels
    npts: IntArray


def large_components(support: npt.NDArray[np.bool_], min_cells: float) -> npt.NDArray[np.int32]:
    """8-connected component labels of ``support`` with the components smaller than ``min_cells``
    (and the background) set to 0; the others keep their label."""
    n_labels, comp = cv2.connectedComponents(support.view(np.uint8), connectivity=8)
    inside = np.flatnonzero(support)  # labels are 0 off the support (~13 % of the cells): count and relabel only these
    labels = comp.reshape(-1)[inside]
    area = np.bincount(labels, minlength=n_labels)  # = CC_STAT_AREA; the other stats cost ~2x the labelling
    big = area >= min_cells
    big[0] = False
    out = np.zeros_like(comp)
    out.reshape(-1)[inside] = np.where(big, np.arange(len(big), dtype=comp.dtype), 0).astype(comp.dtype)[labels]
    return out  # = where(big[comp], comp, 0)


class GroundGridProposals:
    """The weight-free default ``ProposalGenerator`` (name ``ground_grid``)."""

    name = "ground_grid"

    def __init__(self, config: ProposalConfig | None = None, *, geometry: GeometryFilter | None = None,
                 seed: int = 0) -> None:
        self.config = config or ProposalConfig()
        self.builder = ObservationBuilder(geometry, seed=seed)

    # -- grid ------------------------------------------------------------------------------
    def grid(self, frame: FrameData) -> _Grid | None:
        c, ground = self.config, frame.ground
        if ground is None:
            return None
        h, w = frame.depth.shape
        if c.stride == 1:
            pts, flat_px = frame.points.reshape(-1, 3), np.arange(h * w)
        else:
            pts = frame.points[::c.stride, ::c.stride].reshape(-1, 3)
            flat_px = (np.arange(0, h, c.stride)[:, None] * w + np.arange(0, w, c.stride)[None, :]).reshape(-1)
        lateral_axis, forward_axis = ground_axes(ground)
        terrain = frame.ground_map
        lo, hi = c.height_band if frame.baseline > 0 else c.indoor_height_band
        with np.errstate(invalid="ignore"):
            height = pts @ ground.normal.astype(np.float32) + np.float32(ground.offset)
            rise = float(terrain.offset.max(initial=0.0)) if terrain is not None else 0.0
            keep = (height > lo) & (height < hi + rise)  # the map only raises the ground (offsets >= 0)
        keep = np.flatnonzero(keep)  # np.take of the rows: several times faster than a boolean row mask
        pts, flat_px, height = np.take(pts, keep, axis=0), flat_px[keep], height[keep]
        lat = pts @ lateral_axis.astype(np.float32)
        fwd = pts @ forward_axis.astype(np.float32)
        if terrain is not None:  # height above the local ground (verges, track beds, slopes)
            height -= terrain.lookup(lat, fwd)
            keep = (height > lo) & (height < hi)
            keep = np.flatnonzero(keep)
            pts, flat_px, height, lat, fwd = np.take(pts, keep, axis=0), flat_px[keep], height[keep], lat[keep], fwd[keep]
        n_rows, n_cols = int(round(c.depth_range_m / c.cell_m)), int(round(c.lateral_range_m / c.cell_m))
        col = np.floor((lat + c.lateral_range_m / 2) / c.cell_m).astype(np.int64)
        row = np.floor(fwd / c.cell_m).astype(np.int64)
        inside = (col >= 0) & (col < n_cols) & (row >= 0) & (row < n_rows)
        inside = np.flatnonzero(inside)
        row, col, flat_px, z, height = row[inside], col[inside], flat_px[inside], pts[:, 2][inside], height[inside]
        r0 = 0
        if len(row):  # crop the grid to the occupied area plus the widest blur's reach
            margin = int(np.ceil(3 * max(max(p) for p in self.passes()))) + 2
            r0, c0 = max(int(row.min()) - margin, 0), max(int(col.min()) - margin, 0)
            n_rows, n_cols = min(int(row.max()) + margin + 1, n_rows) - r0, min(int(col.max()) + margin + 1, n_cols) - c0
            row, col = row - r0, col - c0
        cell = row * n_cols + col
        zc = np.maximum(z, 1.0)
        weight = np.maximum(1.0, zc * np.log2(zc)) * ((F_REF / frame.calibration.fx) ** 2 * c.stride**2)
        n_cells = n_rows * n_cols
        density = np.bincount(cell, weights=weight, minlength=n_cells) / c.density_norm
        density = np.clip(density, 0.0, 1.0).astype(np.float32)
        density[density < c.noise_threshold] = 0.0
        count = np.bincount(cell, minlength=n_cells)  # points per cell
        structure_free = None
        if c.structure_height_m > 0:
            tall = np.bincount(cell, weights=(height > c.structure_height_m).astype(np.float64), minlength=n_cells)
            structure_free = np.where(tall > c.structure_fraction * np.maximum(count, 1), 0.0, density).astype(np.float32)
            structure_free = structure_free.reshape(n_rows, n_cols)
        order = np.argsort(cell.astype(np.int32))  # grouping only: order within a cell is irrelevant
        cell_sorted, px_sorted = cell[order], flat_px[order]
        start = np.zeros(n_cells + 1, np.int64)
        np.cumsum(count, out=start[1:])
        prow, pcol = np.divmod(px_sorted, w)
        return _Grid(shape=(n_rows, n_cols), row_offset=r0, density=density.reshape(n_rows, n_cols),
                     structure_free=structure_free,
                     cell_of_sorted=cell_sorted, pixels_sorted=px_sorted, cell_start=start,
                     **_cell_extremes(cell_sorted, prow, pcol, start, n_cells))

    # -- clustering ------------------------------------------------------------------------
    def passes(self, scales: tuple[float, ...] | None = None) -> list[tuple[float, float]]:
        """(sigma_lateral, sigma_depth) in cells of every blur pass, scale by scale."""
        r = self.config.kernel_radius_cells
        return [(k * sx, k * sz) for k in (scales or self.config.scales) for sx, sz in ((r, r), (r / 2, r), (r, r / 2))]

    # -- merge and build -------------------------------------------------------------------
    def prepare(self, frame: FrameData) -> dict[str, Any]:
        """The ground grid of a frame ahead of ``propose`` (the front end's background thread), with the
        configuration it was built with."""
        return {"ground_grid": (self.config, self.grid(frame))}

    def _grid_of(self, frame: FrameData) -> _Grid | None:
        ahead = frame.prepared.get("ground_grid")
        if ahead is not None and ahead[0] == self.config:
            return ahead[1]
        return self.grid(frame)

    def propose(self, frame: FrameData) -> list[Observation]:
        grid = self._grid_of(frame)
        if grid is None:
            return []
        scale = (frame.calibration.fx / F_REF) ** 2 / self.config.stride**2
        min_pts = max(15, int(self.config.min_points * scale))
        merged: list[list[IntArray]] = []
        persistence: list[int] = []
        acc_bev = np.zeros((0, 4))
        acc_img = np.zeros((0, 4))
        passes = [(sigma, grid) for sigma in self.passes()]
        if grid.structure_free is not None:
            free = dataclasses.replace(grid, density=grid.structure_free)
            passes += [(sigma, free) for sigma in self.passes(self.config.structure_scales)]
        quickshift = self.config.quickshift if frame.baseline > 0 else self.config.indoor_quickshift
        for sigma, pass_grid in passes:
            clusters = self.cluster_pass(pass_grid, sigma, min_pts, quickshift=quickshift)
            target = _merge_targets(acc_bev, acc_img, clusters, self.config.merge_iou)
            new_bev, new_img = [], []
            for i, j in enumerate(target):
                if j <= -2:  # same proposal as an earlier cluster of this pass
                    j = target[-j - 2]
                    target[i] = j
                elif j < 0:
                    target[i] = j = len(merged)
                    merged.append([])
                    persistence.append(0)
                    new_bev.append(clusters.bev[i])
                    new_img.append(clusters.img[i])
                merged[j].append(clusters.cells[i])
                persistence[j] += 1
            if new_bev:
                acc_bev = np.vstack([acc_bev, new_bev])
                acc_img = np.vstack([acc_img, new_img])
        # objectness: scale persistence, saturating (1 pass 0.39, 3 passes 0.78, 6 passes 0.95), so
        # that stable clusters score near 1 as detector scores do (CAMOT's unary offsets expect that)
        persist = np.asarray(persistence, np.float64)
        stability = 1.0 - np.exp(-persist / self.config.persistence_scale)
        size = self._size(frame, grid, acc_bev)
        scores = stability * np.minimum(1.0, self.config.max_object_m / np.maximum(size, 1e-6))
        return self._observations(frame, grid, merged, scores)

    def _stray_rows(self, frame: FrameData) -> int:
        """``stray_row_radius`` at this camera's focal length; 0 on sensor-depth (RGB-D) frames."""
        return int(round(self.config.stray_row_radius * frame.calibration.fx / F_REF)) if frame.baseline > 0 else 0

    def _size(self, frame: FrameData, grid: _Grid, bev: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Ground-box extent of each cluster (m): the larger of its lateral extent and its depth
        extent less the stereo depth noise (4 sigma_z, sigma_z = z^2 * 0.5 px / (f b)) that smears
        objects along the ray. The size prior of the objectness is min(1, max_object_m / size)."""
        c = self.config
        if len(bev) == 0:
            return np.zeros(0)
        depth_ext = (bev[:, 2] - bev[:, 0]) * c.cell_m
        lateral = (bev[:, 3] - bev[:, 1]) * c.cell_m
        z = (grid.row_offset + (bev[:, 0] + bev[:, 2]) / 2) * c.cell_m
        fb = frame.calibration.fx * frame.baseline
        sigma_z = z**2 * max(frame.disparity_sigma_px, 0.1) / fb if fb > 0 else 0.0019 * z**2
        return np.maximum(lateral, depth_ext - 4 * sigma_z)

    def cluster_pass(self, grid: _Grid, sigma: tuple[float, float], min_pts: int, *, quickshift: bool = True) -> _Clusters:
        """Candidate clusters of one blur pass (components, plus their quick-shift modes with ``quickshift``).

        Passes whose kernel is wide (both sigmas >= ``coarse_sigma_cells``) run on a 2x coarser
        copy of the density map (mean of 2x2 cells, sigma halved); their labels are mapped back
        to the fine cells, which still define the clusters' points and boxes.
        """
        c = self.config
        coarse = min(sigma) >= c.coarse_sigma_cells
        density = grid.density
        if coarse:
            rows, cols = density.shape
            density = cv2.resize(density[:rows // 2 * 2, :cols // 2 * 2], (cols // 2, rows // 2),
                                 interpolation=cv2.INTER_AREA)
            sigma = (sigma[0] / 2, sigma[1] / 2)
        blurred = cv2.GaussianBlur(density, (0, 0), sigmaX=sigma[0], sigmaY=sigma[1],
                                   borderType=cv2.BORDER_CONSTANT)
        labels = large_components(blurred > c.support_threshold,
                                  c.min_component_cells / 4 if coarse else c.min_component_cells)
        groups = [labels]
        if quickshift:
            groups.append(_quickshift_modes(blurred, labels > 0).reshape(labels.shape))
        if coarse:
            groups = [_upsample_labels(g, grid.density.shape) for g in groups]
        return _clusters_from_labels(grid, [g.reshape(-1) for g in groups], min_pts, c.min_box_density * c.stride**-2)

    def _observations(self, frame: FrameData, grid: _Grid, merged: list[list[IntArray]],
                      scores: npt.NDArray[np.float64]) -> list[Observation]:
        c = self.config
        order = np.argsort(-scores, kind="stable")[:int(1.1 * c.max_proposals) + 10]  # ~5 % fail the checks
        if c.merge_union:
            pixel_sets = [_gather(grid, np.unique(np.concatenate(merged[j])) if len(merged[j]) > 1 else merged[j][0])
                          for j in order]
        else:  # the first (finest-scale) member represents the merged proposal
            pixel_sets = [_gather(grid, merged[j][0]) for j in order]
        return self.builder.build_many(frame, pixel_sets, scores[order].tolist(), limit=c.max_proposals,
                                       close_px=c.mask_closing_px * c.stride,
                                       trim_px=int(round(c.edge_trim_px * frame.calibration.fx / F_REF)),
                                       stray_rows=self._stray_rows(frame),
                                       stray_max_px=int(round(c.stray_max_px * frame.calibration.fx / F_REF)),
                                       split=self._split_rule(frame), detached=self._detached(frame))

    def _detached(self, frame: FrameData) -> DetachedRule | None:
        """The detached-run cut at this camera's focal length; None when off and on sensor-depth frames."""
        c = self.config
        if c.detached_gap_px <= 0 or frame.baseline <= 0:
            return None
        return DetachedRule(gap=max(1, int(round(c.detached_gap_px * frame.calibration.fx / F_REF))),
                            max_share=c.detached_max_share, max_fill=c.detached_max_fill, sides=c.detached_sides)

    def _split_rule(self, frame: FrameData) -> SplitRule | None:
        """The glued-neighbour split at this camera's focal length; None when off, on sensor-depth frames
        and on rigs whose f b exceeds ``split_max_focal_baseline`` (precise depth: fewer glued neighbours)."""
        c = self.config
        if c.split_step <= 0 or frame.baseline <= 0:
            return None
        if 0 < c.split_max_focal_baseline < frame.calibration.fx * frame.baseline:
            return None
        return SplitRule(min_step=c.split_step, min_side_px=max(1, int(round(c.split_min_px * frame.calibration.fx / F_REF))),
                         score=c.split_score, depth=c.split_depth,
                         flatness=c.split_flatness)


def _upsample_labels(labels: IntArray, shape: tuple[int, int]) -> IntArray:
    """Coarse (r, c) labels to a fine (rows, cols) grid: fine cell (i, j) takes label (i // 2, j // 2)."""
    rows, cols = shape
    fine = np.zeros(shape, np.int64)
    up = np.repeat(np.repeat(labels, 2, axis=0), 2, axis=1)
    fine[:up.shape[0], :up.shape[1]] = up[:rows, :cols]
    return fine


def _cell_extremes(cell: IntArray, prow: IntArray, pcol: IntArray, start: IntArray, n_cells: int) -> dict[str, IntArray]:
    """Per-cell min/max pixel row and column (empty cells: min = large, max = -1)."""
    out = {}
    occupied = np.flatnonzero(start[1:] > start[:-1])
    for name, values, fn, fill in (("cell_rmin", prow, np.minimum, 1 << 30), ("cell_rmax", prow, np.maximum, -1),
                                   ("cell_cmin", pcol, np.minimum, 1 << 30), ("cell_cmax", pcol, np.maximum, -1)):
        arr = np.full(n_cells, fill, np.int64)
        if len(values):
            arr[occupied] = fn.reduceat(values, start[occupied])
        out[name] = arr
    return out


def _quickshift_modes(blurred: npt.NDArray[np.float32], support: npt.NDArray[np.bool_]) -> IntArray:
    """(rows*cols,) label per cell = 1 + flat index of its quick-shift mode (0 outside support).

    Each support cell links to the largest of its 3x3 neighbourhood (itself on ties), found with
    eight shifted comparisons; links are followed by pointer jumping until every cell points at a
    mode. Works on the bounding box of the support.
    """
    rows, cols = blurred.shape
    labels = np.zeros(rows * cols, np.int64)
    rr, cc = np.nonzero(support)
    if len(rr) == 0:
        return labels
    r0, r1, c0, c1 = rr.min(), rr.max() + 1, cc.min(), cc.max() + 1
    h, w = r1 - r0, c1 - c0
    padded = np.full((h + 2, w + 2), -np.inf, np.float32)
    padded[1:-1, 1:-1] = np.where(support[r0:r1, c0:c1], blurred[r0:r1, c0:c1], -np.inf)
    best = padded[1:-1, 1:-1].copy()
    step = np.zeros((h, w), np.int64)  # flat offset (in the h x w box) of the chosen neighbour
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr == 0 and dc == 0:
                continue
            shifted = padded[1 + dr:1 + dr + h, 1 + dc:1 + dc + w]
            better = shifted > best
            np.copyto(step, dr * w + dc, where=better)
            np.maximum(best, shifted, out=best)
    idx = np.flatnonzero(support[r0:r1, c0:c1])
    parent = idx + step.reshape(-1)[idx]
    lookup = np.arange(h * w)
    lookup[idx] = parent
    for _ in range(64):
        nxt = lookup[lookup[idx]]
        if np.array_equal(nxt, lookup[idx]):
            break
        lookup[idx] = nxt
    mode_r, mode_c = np.divmod(lookup[idx], w)
    box_r, box_c = np.divmod(idx, w)
    labels[(box_r + r0) * cols + box_c + c0] = (mode_r + r0) * cols + mode_c + c0 + 1
    return labels


def _clusters_from_labels(grid: _Grid, groups: list[IntArray], min_pts: int, min_density: float) -> _Clusters:
    """Clusters of occupied cells for each labelling in ``groups`` (0 = none); duplicates dropped."""
    counts_all, occupied = grid.counts, grid.occupied  # occupied: above the noise floor
    cols = grid.shape[1]
    cells_out: list[IntArray] = []
    bev_out, img_out, npts_out = [], [], []
    seen: set[tuple[int, int]] = set()
    for labels in groups:
        lab = labels[occupied]
        cells = occupied[lab > 0]
        lab = lab[lab > 0]
        if len(cells) == 0:
            continue
        order = np.argsort(lab, kind="stable")
        cells, lab = cells[order], lab[order]
        starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
        npts = np.add.reduceat(counts_all[cells], starts)
        r, c = np.divmod(cells, cols)
        box = np.stack([np.minimum.reduceat(grid.cell_cmin[cells], starts), np.minimum.reduceat(grid.cell_rmin[cells], starts),
                        np.maximum.reduceat(grid.cell_cmax[cells], starts) + 1,
                        np.maximum.reduceat(grid.cell_rmax[cells], starts) + 1], axis=1).astype(np.float64)
        bev = np.stack([np.minimum.reduceat(r, starts), np.minimum.reduceat(c, starts),
                        np.maximum.reduceat(r, starts) + 1, np.maximum.reduceat(c, starts) + 1], axis=1).astype(np.float64)
        area = (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])
        good = (npts >= min_pts) & (npts / np.maximum(area, 1.0) > min_density)
        ends = np.r_[starts[1:], len(cells)]
        for k in np.flatnonzero(good):
            key = (int(cells[starts[k]]), int(ends[k] - starts[k]))
            if key in seen:  # a component with a single mode appears in both labellings
                continue
            seen.add(key)
            cells_out.append(cells[starts[k]:ends[k]])
            bev_out.append(bev[k])
            img_out.append(box[k])
            npts_out.append(npts[k])
    empty = np.zeros((0, 4))
    return _Clusters(cells=cells_out, bev=np.array(bev_out) if bev_out else empty,
                     img=np.array(img_out) if img_out else empty, npts=np.array(npts_out, np.int64))


def _merge_targets(acc_bev: npt.NDArray[np.float64], acc_img: npt.NDArray[np.float64], clusters: _Clusters,
                   threshold: float) -> list[int]:
    """For each cluster of a pass: the accepted proposal it merges into (both IoUs > threshold),
    an earlier cluster of the same pass (encoded -(k + 2), resolved by the caller's order), or -1."""
    n = len(clusters.cells)
    if n == 0:
        return []
    target = np.full(n, -1, np.int64)
    if len(acc_bev):
        both = np.minimum(box_iou_matrix(clusters.bev, acc_bev), box_iou_matrix(clusters.img, acc_img))
        best = both.argmax(axis=1)
        hit = both[np.arange(n), best] > threshold
        target[hit] = best[hit]
    free = np.flatnonzero(target < 0)
    out = target.tolist()
    if len(free) > 1:  # components and their dominant mode often coincide within one pass
        inner = np.minimum(box_iou_matrix(clusters.bev[free], clusters.bev[free]),
                           box_iou_matrix(clusters.img[free], clusters.img[free])) > threshold
        for a_pos in range(1, len(free)):
            earlier = np.flatnonzero(inner[a_pos, :a_pos])
            if len(earlier):
                out[free[a_pos]] = -(int(free[earlier[0]]) + 2)
    return out


def _gather(grid: _Grid, cells: IntArray) -> IntArray:
    """Flat pixel indices of all points in ``cells``."""
    starts, ends = grid.cell_start[cells], grid.cell_start[cells + 1]
    lengths = ends - starts
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    offsets = np.repeat(starts - np.r_[0, np.cumsum(lengths)[:-1]], lengths)
    return grid.pixels_sorted[np.arange(total) + offsets]


# -- registry -------------------------------------------------------------------------------

def _make_ground_grid(**options: Any) -> ProposalGenerator:
    seed = int(options.pop("seed", 0))
    geometry = options.pop("geometry", None)
    if isinstance(geometry, Mapping):
        geometry = options_into(GeometryFilter, geometry, "the geometric filter")
    return GroundGridProposals(options_into(ProposalConfig, options, "the ground_grid proposal generator"),
                               geometry=geometry, seed=seed)


def _make_maskrcnn(**options: Any) -> ProposalGenerator:
    from fleetmine.mining.frontend.proposals_maskrcnn import MaskRCNNProposals

    return MaskRCNNProposals.from_options(**options)


PROPOSAL_GENERATORS: dict[str, Callable[..., ProposalGenerator]] = {
    "ground_grid": _make_ground_grid,
    "maskrcnn": _make_maskrcnn,
}


def make_proposal_generator(name: str = "ground_grid", **options: Any) -> ProposalGenerator:
    """A proposal generator from the registry; ``options`` go to its config."""
    if name not in PROPOSAL_GENERATORS:
        raise MiningError(f"proposal generator {name!r} is unknown; available: {sorted(PROPOSAL_GENERATORS)}.")
    return PROPOSAL_GENERATORS[name](**options)
