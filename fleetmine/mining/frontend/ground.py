"""Ground plane per frame: RANSAC with an up-axis prior, SVD refit, temporal smoothing, fallback.

CAMOT (tracking.md 2.1 step 4 / 4.3): candidates below the camera (KITTI: y > 1.0 m for a camera
1.65 m above the road) and |x| < 15 m, >= 1000 of them; planes within 20 deg of the up axis
(0, -1, 0); inliers within 0.1 m; least-squares refit of the inliers; normal flipped so that
n[1] < 0. Here the "below the camera" threshold is a fraction of the configured camera height, so
the same code serves indoor RGB-D cameras (~1 m high). If a frame has too few candidates or its
plane jumps more than ``max_jump_deg`` from the smoothed one, the previous plane is kept.

Real streets are not one plane (raised track beds, grass verges, kerbs, embankments, slopes):
``local_ground`` (on by default, stereo frames) adds a ``GroundMap``, the terrain's height over
the plane on a coarse bird's-eye grid. A cell is *terrain* when its points (a strided subsample of
the cloud) lie in a thin horizontal layer (``local_max_spread_m`` between their 25 % and 75 %
height quantiles; car sides, hedges, fences and trunks are vertical and fail); its height is the
``local_percentile`` quantile. A grey-scale opening (erode over the terrain cells, dilate) with a
``local_window_m`` square then keeps only terrain that is at least that wide and deep (raised
track beds, verges, embankments, slopes) and removes small flat patches (car bonnets, kerb
stones, tops of hedges); where less than ``local_min_terrain`` of the window is terrain (behind
parked cars, unseen), the map is the plane (0). Heights above ground
(proposals, observations) are measured from that local ground; where the plane is right the
map is 0 and changes nothing.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import MiningError
from fleetmine.mining.types import GroundPlane

__all__ = ["GroundConfig", "GroundEstimator", "GroundMap", "fit_plane_ransac", "ground_axes", "local_ground_map",
           "plane_angle_deg", "vdisparity_pitch_height"]

log = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]
UP = np.array([0.0, -1.0, 0.0])


@dataclass(frozen=True, kw_only=True)
class GroundConfig:
    """RANSAC ground-plane settings; lengths in metres, angles in degrees."""

    camera_height_m: float = 1.65
    candidate_below_fraction: float = 0.6  # candidates: y > fraction * camera height (1.0 m at 1.65 m)
    max_lateral_m: float = 15.0
    max_depth_m: float = 40.0
    min_candidates: int = 1000
    max_samples: int = 20000
    iterations: int = 300
    inlier_threshold_m: float = 0.1
    max_tilt_deg: float = 20.0
    max_jump_deg: float = 5.0
    smoothing: float = 0.5  # weight of the new plane in the running plane (1 = no smoothing)
    vdisparity_check: bool = False  # stereo only: reject planes whose height disagrees with v-disparity
    vdisparity_tolerance_m: float = 0.3
    seed: int = 0
    local_ground: bool = True  # the GroundMap of non-planar terrain (see the module docstring); false: the plane only
    local_cell_m: tuple[float, float] = (0.5, 1.0)  # lateral, forward cell of the map
    local_range_m: tuple[float, float] = (40.0, 60.0)  # lateral width (centred), forward depth of the map
    local_stride: int = 2  # every 2nd pixel row and column of the cloud
    local_percentile: float = 0.25  # the low end of a cell's heights (noise-robust minimum)
    local_min_points: int = 4  # cells with fewer subsampled points are unknown (= the plane)
    local_max_spread_m: float = 0.3  # terrain cells: 75 % - 25 % height quantile at most this
    local_min_terrain: float = 0.5  # the opening's window must be at least this fraction terrain cells
    local_window_m: float = 3.0  # opening window: terrain must be at least this wide and deep
    local_max_rise_m: float = 2.0  # the map is clipped to [-local_max_drop_m, local_max_rise_m] over the plane
    local_max_drop_m: float = 0.0  # 0: only raised terrain (a cell's low percentile of flat road is below it by the noise)
    local_smoothing_cells: float = 1.0  # Gaussian sigma smoothing the opened map (against cell-edge steps); 0 = off

    def __post_init__(self) -> None:
        if self.camera_height_m <= 0:
            raise MiningError(f"camera_height_m must be positive, got {self.camera_height_m}.")
        if not 0 < self.smoothing <= 1:
            raise MiningError(f"ground smoothing must be in (0, 1], got {self.smoothing}.")
        if self.iterations < 1 or self.min_candidates < 3:
            raise MiningError("ground RANSAC needs >= 1 iteration and >= 3 candidate points.")
        if min(self.local_cell_m) <= 0 or min(self.local_range_m) <= 0 or self.local_stride < 1:
            raise MiningError("the local ground map needs positive cells, ranges and stride.")
        if not 0 <= self.local_percentile < 1 or self.local_window_m < 0:
            raise MiningError("local_percentile must be in [0, 1) and local_window_m >= 0.")


def plane_angle_deg(a: FloatArray, b: FloatArray) -> float:
    """Angle between two unit normals in degrees."""
    return float(np.degrees(np.arccos(np.clip(abs(float(a @ b)), -1.0, 1.0))))


def _refit(points: FloatArray) -> tuple[FloatArray, float]:
    """Least-squares plane (unit normal with n[1] < 0, offset) through points by SVD."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[2]
    if normal[1] > 0:
        normal = -normal
    return normal, float(-normal @ centre)


def fit_plane_ransac(points: FloatArray, config: GroundConfig, rng: np.random.Generator) -> GroundPlane | None:
    """One vectorised RANSAC fit of (N, 3) candidate points; None if no hypothesis is upright."""
    n = len(points)
    triples = rng.integers(0, n, size=(config.iterations, 3))
    a, b, c = points[triples[:, 0]], points[triples[:, 1]], points[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    normals = normals[ok] / norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])
    upright = np.abs(normals @ UP) >= np.cos(np.radians(config.max_tilt_deg))
    if not upright.any():
        return None
    normals, offsets = normals[upright], offsets[upright]
    score_pts = points[rng.integers(0, n, size=min(n, 3000))]
    distance = score_pts @ normals.T  # (3000, hypotheses); in place, and counted without a bool -> int sum (11 -> 4 ms)
    distance += offsets
    np.abs(distance, out=distance)
    counts = np.count_nonzero(distance < config.inlier_threshold_m, axis=0)
    best = int(np.argmax(counts))
    inliers = points[np.abs(points @ normals[best] + offsets[best]) < config.inlier_threshold_m]
    if len(inliers) < 3:
        return None
    normal, offset = _refit(inliers)
    return GroundPlane(normal=normal, offset=offset)


class GroundEstimator:
    """Per-frame ground plane with temporal smoothing; ``update`` once per frame, in order."""

    def __init__(self, config: GroundConfig | None = None) -> None:
        self.config = config or GroundConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self.plane: GroundPlane | None = None

    def candidates(self, points: npt.NDArray[np.float32]) -> FloatArray:
        """(N, 3) float64 candidate points (below the camera, within the lateral/depth range)."""
        c = self.config
        flat = points.reshape(-1, 3)
        with np.errstate(invalid="ignore"):
            keep = ((flat[:, 1] > c.candidate_below_fraction * c.camera_height_m)
                    & (np.abs(flat[:, 0]) < c.max_lateral_m) & (flat[:, 2] < c.max_depth_m))
        rows = np.flatnonzero(keep)  # indexing rows of flat once, after subsampling, gives the same points
        if len(rows) > c.max_samples:
            rows = rows[self._rng.integers(0, len(rows), size=c.max_samples)]
        return flat[rows].astype(np.float64)

    def update(self, points: npt.NDArray[np.float32], *, reference_height_m: float | None = None) -> GroundPlane | None:
        """Fit the plane of one frame's (H, W, 3) cloud; returns the smoothed plane (or the previous).

        ``reference_height_m`` (e.g. from ``vdisparity_pitch_height``) rejects a fit whose camera
        height differs from it by more than ``vdisparity_tolerance_m``.
        """
        cand = self.candidates(points)
        if len(cand) < self.config.min_candidates:
            log.debug("ground: %d candidates < %d, keeping the previous plane", len(cand), self.config.min_candidates)
            return self.plane
        fitted = fit_plane_ransac(cand, self.config, self._rng)
        if fitted is None:
            return self.plane
        if reference_height_m is not None and abs(fitted.offset - reference_height_m) > self.config.vdisparity_tolerance_m:
            log.debug("ground: plane height %.2f m disagrees with v-disparity %.2f m, keeping the previous plane",
                      fitted.offset, reference_height_m)
            return self.plane
        if self.plane is not None and plane_angle_deg(fitted.normal, self.plane.normal) > self.config.max_jump_deg:
            log.debug("ground: normal jumped %.1f deg, keeping the previous plane",
                      plane_angle_deg(fitted.normal, self.plane.normal))
            return self.plane
        self.plane = fitted if self.plane is None else self._blend(self.plane, fitted)
        return self.plane

    def _blend(self, old: GroundPlane, new: GroundPlane) -> GroundPlane:
        w = self.config.smoothing
        normal = w * new.normal + (1 - w) * old.normal
        scale = np.linalg.norm(normal)
        return GroundPlane(normal=normal / scale, offset=(w * new.offset + (1 - w) * old.offset) / scale)


def ground_axes(ground: GroundPlane) -> tuple[FloatArray, FloatArray]:
    """Unit lateral and forward axes in the ground plane (close to camera x and z)."""
    n = ground.normal
    fwd = np.array([0.0, 0.0, 1.0]) - n[2] * n
    fwd /= np.linalg.norm(fwd)
    return np.cross(fwd, n), fwd


@dataclass(frozen=True, kw_only=True, eq=False)
class GroundMap:
    """Terrain height over ``plane`` (m, float32 (rows = forward, cols = lateral)) on a bird's-eye
    grid along the plane's axes: cell (r, c) covers forward [r, r + 1) * cell_fwd and lateral
    [c * cell_lat - width / 2, ...)."""

    plane: GroundPlane
    offset: npt.NDArray[np.float32]
    cell_lat: float
    cell_fwd: float
    width: float

    def lookup(self, lateral: npt.NDArray[np.float32], forward: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        """The terrain offset under points at these plane coordinates (0 outside the map or NaN)."""
        rows, cols = self.offset.shape
        with np.errstate(invalid="ignore"):
            r = np.floor(forward * np.float32(1.0 / self.cell_fwd))
            c = np.floor((lateral + np.float32(self.width / 2)) * np.float32(1.0 / self.cell_lat))
            inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
        out = np.zeros(r.shape, np.float32)
        inside = np.nonzero(inside)  # index arrays (any shape): faster than a boolean mask
        out[inside] = self.offset[r[inside].astype(np.int64), c[inside].astype(np.int64)]
        return out

    def heights(self, points: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """Height of (N, 3) camera-frame points above the local ground (NaN where a point is)."""
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        lateral_axis, forward_axis = ground_axes(self.plane)
        height = pts @ self.plane.normal.astype(np.float32) + np.float32(self.plane.offset)
        return height - self.lookup(pts @ lateral_axis.astype(np.float32), pts @ forward_axis.astype(np.float32))


def heights_above_ground(points: npt.ArrayLike, plane: GroundPlane, ground_map: GroundMap | None) -> npt.NDArray[np.float32]:
    """Height of (N, 3) camera-frame points above the local ground (``ground_map``, non-planar streets)
    or, without one, above ``plane``; float32 (NaN where a point is)."""
    if ground_map is not None:
        return ground_map.heights(points)
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    return pts @ plane.normal.astype(np.float32) + np.float32(plane.offset)


def local_ground_map(points: npt.NDArray[np.float32], plane: GroundPlane, config: GroundConfig, *,
                     first_row: int = 0) -> GroundMap:
    """The ``GroundMap`` of one frame's (H, W, 3) cloud over its fitted ``plane`` (module docstring),
    from the image rows ``first_row`` and below (the front end starts a little above the horizon)."""
    import cv2

    c = config
    sub = points[first_row::c.local_stride, ::c.local_stride].reshape(-1, 3)
    lateral_axis, forward_axis = ground_axes(plane)
    cell_lat, cell_fwd = c.local_cell_m
    width, depth = c.local_range_m
    cols, rows = int(round(width / cell_lat)), int(round(depth / cell_fwd))
    with np.errstate(invalid="ignore"):
        height = sub @ plane.normal.astype(np.float32) + np.float32(plane.offset)
        col = np.floor((sub @ lateral_axis.astype(np.float32) + width / 2) / cell_lat)
        row = np.floor(sub @ forward_axis.astype(np.float32) / cell_fwd)
        keep = ((height > -c.local_max_drop_m - 0.5) & (height < c.local_max_rise_m + 0.5)
                & (col >= 0) & (col < cols) & (row >= 0) & (row < rows))
    cell = row[keep].astype(np.int64) * cols + col[keep].astype(np.int64)
    height = height[keep]
    low = np.full(rows * cols, np.inf, np.float32)
    if len(cell):  # sort by cell, then height (1 cm steps: one integer sort instead of a lexsort)
        steps = np.clip((height + (c.local_max_drop_m + 0.5)) * 100.0, 0, 4095).astype(np.int64)
        order = np.argsort(cell * 4096 + steps, kind="stable")
        cell, height = cell[order], height[order]
        starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
        counts = np.diff(np.r_[starts, len(cell)])
        ok = counts >= c.local_min_points
        starts, counts = starts[ok], counts[ok] - 1
        q25, q75 = height[starts + counts // 4], height[starts + (3 * counts) // 4]
        flat = q75 - q25 <= c.local_max_spread_m
        pick = starts[flat] + (c.local_percentile * counts[flat]).astype(np.int64)
        low[cell[starts[flat]]] = height[pick]
    low = low.reshape(rows, cols)
    k_lat = max(1, int(round(c.local_window_m / cell_lat)) | 1)
    k_fwd = max(1, int(round(c.local_window_m / cell_fwd)) | 1)
    kernel = np.ones((k_fwd, k_lat), np.uint8)
    terrain = cv2.boxFilter(np.isfinite(low).astype(np.float32), -1, (k_lat, k_fwd), borderType=cv2.BORDER_CONSTANT)
    eroded = cv2.erode(low, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)  # over the terrain cells
    eroded[(terrain < c.local_min_terrain) | ~np.isfinite(eroded)] = 0.0  # too little terrain seen: the plane
    opened = cv2.dilate(eroded, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0.0)
    if c.local_smoothing_cells > 0:
        opened = cv2.GaussianBlur(opened, (0, 0), c.local_smoothing_cells, borderType=cv2.BORDER_REPLICATE)
    offset = np.clip(opened, -c.local_max_drop_m, c.local_max_rise_m).astype(np.float32)
    return GroundMap(plane=plane, offset=offset, cell_lat=cell_lat, cell_fwd=cell_fwd, width=width)


def vdisparity_pitch_height(disparity: npt.NDArray[np.float32], *, fy: float, cy: float, baseline: float,
                            max_disparity: int = 128) -> tuple[float, float] | None:
    """Camera pitch (rad) and height (m) from the v-disparity road line (Labayrade et al. 2002).

    For a flat road seen by a camera of height h, d(v) = (b / h) (v - v0) with v0 the horizon row
    (fx = fy), so the dominant line of the row-wise disparity histogram gives h = b / slope and
    pitch = atan((cy - v0) / fy). Used to sanity-check the RANSAC plane; None without a road line.
    """
    h, _ = disparity.shape
    valid = np.isfinite(disparity) & (disparity > 1) & (disparity < max_disparity)
    rows = np.nonzero(valid)[0]
    bins = disparity[valid].astype(np.int32)
    hist = np.bincount(rows * max_disparity + bins, minlength=h * max_disparity).reshape(h, max_disparity)
    peak_d = hist.argmax(axis=1).astype(np.float64)
    strength = hist.max(axis=1)
    lower = np.arange(h) > h // 2  # the road fills the lower half of a forward-looking camera
    use = lower & (strength > max(5, 0.2 * strength[lower].max(initial=0)))
    if use.sum() < 10:
        return None
    v = np.arange(h, dtype=np.float64)[use]
    slope, intercept = np.polyfit(v, peak_d[use], 1)
    if slope <= 0:
        return None
    v0 = -intercept / slope
    return float(np.arctan2(cy - v0, fy)), float(baseline / slope)
