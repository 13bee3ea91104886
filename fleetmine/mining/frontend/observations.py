"""Proposal pixels -> 3D ``Observation`` (tracking.md 2.2 steps 3-6).

Position = per-axis median of the mask's valid 3D points; footpoint = position projected onto the
ground; covariance by first-order error propagation: for stereo
``Sigma = (F_L^T S^-1 F_L + F_R^T S^-1 F_R)^-1`` with S = 0.5 I px^2 (F = Jacobian of each
camera's projection), for sensor depth a per-pixel model (pixel noise laterally, a quadratic
depth-noise model along the ray); both plus CAMOT's prior +0.5 m^2 on var(x) and +0.18 on var(z).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration
from fleetmine.mining.frontend.glued import split_pixels, top_step_column
from fleetmine.mining.types import FrameData, Mask, Observation

__all__ = ["DetachedRule", "GeometryFilter", "ObservationBuilder", "SplitRule", "rgbd_covariance", "stereo_covariance"]

FloatArray = npt.NDArray[np.float64]
MAX_POINTS = 2000
STAT_POINTS = 256


def stereo_covariance(position: FloatArray, calibration: CameraCalibration, baseline: float, *,
                      pixel_variance: float = 0.5, prior: tuple[float, float, float] = (0.5, 0.0, 0.18)) -> FloatArray:
    """(3, 3) covariance of a triangulated point seen by a rectified pair (left camera frame)."""
    x, y, z = (float(v) for v in position)
    z = max(z, 1e-3)
    fx, fy = calibration.fx, calibration.fy
    info = np.zeros((3, 3))
    for xc in (x, x - baseline):  # left, right camera: same rotation, shifted by the baseline
        jac = np.array([[fx / z, 0.0, -fx * xc / z**2], [0.0, fy / z, -fy * y / z**2]])
        info += jac.T @ jac / pixel_variance
    cov = np.linalg.inv(info + 1e-12 * np.eye(3))
    return cov + np.diag(prior)


def rgbd_covariance(position: FloatArray, calibration: CameraCalibration, *, pixel_variance: float = 0.5,
                    depth_sigma: tuple[float, float] = (0.0012, 0.0019),
                    prior: tuple[float, float, float] = (0.5, 0.0, 0.18)) -> FloatArray:
    """(3, 3) covariance of a point from a depth sensor.

    Depth noise sigma_z = a + b (z - 0.4)^2 (Kinect-style structured-light model, metres);
    pixel noise propagates laterally through X = (u - cx) Z / fx.
    """
    x, y, z = (float(v) for v in position)
    z = max(z, 1e-3)
    fx, fy = calibration.fx, calibration.fy
    sz = depth_sigma[0] + depth_sigma[1] * (z - 0.4) ** 2
    # (u, v, Z) -> (X, Y, Z) with X = (u - cx) Z / fx: d/du = Z/fx, d/dZ = X/Z
    jac = np.array([[z / fx, 0.0, x / z], [0.0, z / fy, y / z], [0.0, 0.0, 1.0]])
    cov = jac @ np.diag([pixel_variance, pixel_variance, sz * sz]) @ jac.T
    return cov + np.diag(prior)


@dataclass(frozen=True, kw_only=True)
class SplitRule:
    """When a proposal mask is split into two glued neighbours (``glued.top_step_column``): its top
    edge steps by >= ``min_step`` of the mask's height between two runs of >= ``min_side_px``
    columns (pixels at this camera's focal length); the parts score ``score`` x the proposal's."""

    min_step: float
    min_side_px: int
    score: float = 1.0
    depth: int = 1  # the parts are split again up to this many times in all (three neighbours in a row)
    flatness: float = 2.0  # the step is at least this many times the top edge's spread within each side


@dataclass(frozen=True, kw_only=True)
class DetachedRule:
    """Which sparse runs a proposal mask loses (``trim_detached_rows``, with ``sides`` also
    ``trim_detached_columns``): runs beyond more than ``gap`` empty lines (pixels at this camera's
    focal length) holding < ``max_share`` of the pixels and < ``max_fill`` x the main run's median."""

    gap: int
    max_share: float
    max_fill: float
    sides: bool = False

    def apply(self, mask: Mask) -> Mask:
        mask = trim_detached_rows(mask, self.gap, self.max_share, self.max_fill)
        return trim_detached_columns(mask, self.gap, self.max_share, self.max_fill) if self.sides else mask


@dataclass(frozen=True, kw_only=True)
class GeometryFilter:
    """CAMOT's geometric checks (tracking.md 2.2 step 4 / 3 step 6), metres."""

    min_height_m: float = 0.1   # median point above ground
    max_height_m: float = 5.0
    max_lateral_m: float = 50.0
    max_depth_m: float = 60.0
    min_top_m: float = 0.3      # the highest point must reach this far above ground (CAMOT: 0.5)
    max_bottom_m: float = 2.0   # the lowest point must be this close to the ground
    min_points: int = 10
    # fleetmine: proposals taller than tall_top_m (98 % height quantile) AND wider than wide_lateral_m (2-98 %
    # lateral extent) are dropped: tree crowns and rows of trees, facades; no street object of interest is both
    # (buses 3.3 m, trucks <= 3.7 m tall; poles and signs are thin). 0 = off.
    tall_top_m: float = 4.0
    wide_lateral_m: float = 3.0


class ObservationBuilder:
    """Builds observations from pixel sets of one frame, vectorised over the sets.

    Statistics (median position, quantile extents, geometric checks) use an evenly strided sample
    of ``STAT_POINTS`` points per set; ``Observation.points`` holds up to ``MAX_POINTS``.
    """

    def __init__(self, geometry: GeometryFilter | None = None, *, seed: int = 0) -> None:
        self.geometry = geometry or GeometryFilter()
        self.seed = seed

    def covariances(self, frame: FrameData, positions: FloatArray) -> FloatArray:
        """(P, 3, 3) covariances of (P, 3) positions."""
        if frame.baseline > 0:
            return stereo_covariances(positions, frame.calibration, frame.baseline,
                                      pixel_variance=max(frame.disparity_sigma_px, 1e-3))
        return np.stack([rgbd_covariance(p, frame.calibration) for p in positions]) if len(positions) else np.zeros((0, 3, 3))

    def build(self, frame: FrameData, pixels: npt.NDArray[np.intp], score: float, *,
              mask: Mask | None = None) -> Observation | None:
        """Observation of the flat pixel indices ``pixels`` (valid-depth pixels of the proposal),
        or None when the geometric checks fail; ``mask`` defaults to the pixel set itself."""
        out = self.build_many(frame, [pixels], [score], masks=None if mask is None else [mask], limit=1)
        return out[0] if out else None

    def build_many(self, frame: FrameData, pixel_sets: Sequence[npt.NDArray[np.intp]], scores: Sequence[float], *,
                   masks: Sequence[Mask] | None = None, limit: int | None = None,
                   close_px: int = 0, trim_px: int = 0, stray_rows: int = 0,
                   stray_max_px: int | None = None, split: SplitRule | None = None,
                   detached: DetachedRule | None = None) -> list[Observation]:
        """Observations of several pixel sets (in the given order) that pass the geometric checks,
        at most ``limit``; masks are built from the pixels (closed by ``close_px``, outer columns
        beside the object in up to ``stray_rows`` rows in a row dropped, at most ``stray_max_px``
        per side: ``trim_stray_rows``) when not given. With ``split``, a built mask whose top edge
        steps (two neighbours glued side by side: ``glued.top_step_column``) also gives the two
        sides as observations, after the others (not counted in ``limit``)."""
        g = self.geometry
        ground = frame.ground
        sizes = np.array([len(p) for p in pixel_sets], np.int64)
        keep = np.flatnonzero(sizes >= g.min_points)
        if ground is None or len(keep) == 0:
            return []
        flat_points = frame.points.reshape(-1, 3)
        frac = np.linspace(0.0, 1.0, STAT_POINTS)
        sample = np.stack([pixel_sets[i][np.round(frac * (sizes[i] - 1)).astype(np.int64)] for i in keep])
        pts = np.take(flat_points, sample, axis=0).astype(np.float64)      # (P, K, 3)
        if frame.ground_map is not None:  # above the local ground (verges, track beds, slopes)
            heights = frame.ground_map.heights(pts.reshape(-1, 3)).reshape(pts.shape[:2]).astype(np.float64)
        else:
            heights = pts @ ground.normal + ground.offset                    # (P, K)
        stacked = np.concatenate([pts, heights[..., None]], axis=2)
        lo, mid, hi = sample_quantiles(stacked, (0.02, 0.5, 0.98))         # (P, 4) each
        positions = mid[:, :3]
        feet = ground.project(positions)
        centre_h = mid[:, 3]
        ok = ((centre_h > g.min_height_m) & (centre_h < g.max_height_m) & (np.abs(feet[:, 0]) < g.max_lateral_m)
              & (feet[:, 2] > 0) & (feet[:, 2] < g.max_depth_m) & (hi[:, 3] >= g.min_top_m) & (lo[:, 3] <= g.max_bottom_m)
              & np.isfinite(positions).all(axis=1))
        if g.tall_top_m > 0:
            ok &= ~((hi[:, 3] > g.tall_top_m) & (hi[:, 0] - lo[:, 0] > g.wide_lateral_m))
        chosen = np.flatnonzero(ok)[:limit] if limit is not None else np.flatnonzero(ok)
        covs = self.covariances(frame, positions[chosen])
        out: list[Observation] = []
        parts: list[tuple[npt.NDArray[np.intp], float]] = []
        for c, j in enumerate(chosen):
            i = keep[j]
            pixels = pixel_sets[i]
            sub = pixels if len(pixels) <= MAX_POINTS else pixels[np.linspace(0, len(pixels) - 1, MAX_POINTS).astype(np.intp)]
            mask = masks[i] if masks is not None else mask_from_pixels(pixels, frame.depth.shape, close=close_px,
                                                                                     trim=trim_px)
            if masks is None and stray_rows > 0:
                mask = trim_stray_rows(mask, stray_rows, stray_max_px)
            if masks is None and detached is not None:
                mask = detached.apply(mask)
            glued = False
            if split is not None and masks is None:
                column = top_step_column(mask.crop, split.min_step, split.min_side_px, flatness=split.flatness)
                if column is not None:
                    glued = True
                    parts.extend((part, float(scores[i]) * split.score) for part in
                                 split_pixels(pixels, mask, column, frame.depth.shape[1]))
            extent = np.array([hi[j, 0] - lo[j, 0], max(float(hi[j, 3]), 0.0), hi[j, 2] - lo[j, 2]])
            out.append(Observation(
                frame_index=frame.index, timestamp_ns=frame.timestamp_ns, mask=mask,
                points=np.ascontiguousarray(np.take(flat_points, sub, axis=0), dtype=np.float32), position=positions[j].copy(),
                footpoint=feet[j].copy(), covariance=covs[c], extent=extent,
                score=float(np.clip(scores[i], 0.0, 1.0)), glued=glued))
        if parts:
            again = dataclasses.replace(split, depth=split.depth - 1) if split is not None and split.depth > 1 else None
            out += self.build_many(frame, [p for p, _ in parts], [sc for _, sc in parts], close_px=close_px,
                                   trim_px=trim_px, stray_rows=stray_rows, stray_max_px=stray_max_px, split=again,
                                   detached=detached)
        return out


def stereo_covariances(positions: FloatArray, calibration: CameraCalibration, baseline: float, *,
                       pixel_variance: float = 0.5, prior: tuple[float, float, float] = (0.5, 0.0, 0.18)) -> FloatArray:
    """Vectorised ``stereo_covariance`` of (P, 3) positions -> (P, 3, 3)."""
    p = np.asarray(positions, np.float64).reshape(-1, 3)
    z = np.maximum(p[:, 2], 1e-3)
    fx, fy = calibration.fx, calibration.fy
    info = np.zeros((len(p), 3, 3))
    for xc in (p[:, 0], p[:, 0] - baseline):
        jac = np.zeros((len(p), 2, 3))
        jac[:, 0, 0], jac[:, 0, 2] = fx / z, -fx * xc / z**2
        jac[:, 1, 1], jac[:, 1, 2] = fy / z, -fy * p[:, 1] / z**2
        info += np.einsum("pki,pkj->pij", jac, jac) / pixel_variance
    return np.linalg.inv(info + 1e-12 * np.eye(3)) + np.diag(prior)


def mask_from_pixels(pixels: npt.NDArray[np.intp], image_size: tuple[int, int], *, close: int = 0,
                     trim: int = 0) -> Mask:
    """A ``Mask`` from flat pixel indices of an (H, W) image.

    ``close`` > 0 fills holes of that radius (morphological closing); ``trim`` > 0 then erodes the
    mask horizontally by that many pixels on each side, undoing the foreground fattening of block
    stereo matching at depth edges (SGBM widens thin objects by ~block_size / 2 + 1 px per side).
    Thin masks are never trimmed below a third of their width.
    """
    h, w = image_size
    ys, xs = np.divmod(np.asarray(pixels), w)
    if len(ys) == 0:
        return Mask(x0=0, y0=0, crop=np.zeros((0, 0), bool), image_size=(h, w))
    y0, x0 = int(ys.min()), int(xs.min())
    pad = max(close, trim, 0)  # the closing's margin, zero: the pixels go straight into the padded crop
    crop = np.zeros((int(ys.max()) - y0 + 1 + 2 * pad, int(xs.max()) - x0 + 1 + 2 * pad), np.uint8)
    crop.reshape(-1)[(ys - (y0 - pad)) * crop.shape[1] + (xs - (x0 - pad))] = 1  # flat: faster than a 2D fancy assignment
    if close > 0 or trim > 0:
        import cv2

        if close > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * close + 1, 2 * close + 1))
            crop = cv2.morphologyEx(crop, cv2.MORPH_CLOSE, kernel)
        trim = min(trim, (crop.shape[1] - 2 * pad) // 6)
        if trim > 0:
            crop = cv2.erode(crop, np.ones((1, 2 * trim + 1), np.uint8))
        crop = crop[pad:-pad, pad:-pad]
        if not crop.any():
            crop[ys - y0, xs - x0] = 1
        else:
            return _tight(crop, x0, y0, (h, w))
    return Mask(x0=x0, y0=y0, crop=crop.astype(bool), image_size=(h, w))


def trim_stray_rows(mask: Mask, radius: int, max_px: int | None = None) -> Mask:
    """``mask`` narrowed to the columns its rows span once each row's left and right end are replaced
    by their median over the 2 ``radius`` + 1 neighbouring rows (with pixels; ends repeated). Stereo
    proposals pick up stray pixels beside the object in a few rows (ground points at its base,
    disparity bled into plain background); on a thin object (pole, bollard: 5-15 px wide) those rows
    double the box's width. The median ignores up to ``radius`` such rows in a row and keeps shapes
    that widen gradually (a cone towards its base); ``max_px`` caps the columns cut per side."""
    crop = mask.crop
    if radius <= 0 or crop.size == 0:
        return mask
    rows = np.flatnonzero(crop.any(axis=1))
    if len(rows) <= 2 * radius:
        return mask
    lefts = crop.argmax(axis=1)[rows]  # argmax of every row, then the rows with pixels: no row copies
    rights = crop.shape[1] - 1 - crop[:, ::-1].argmax(axis=1)[rows]
    smooth = window_medians(np.stack([lefts, rights]), radius)
    a, b = int(smooth[0].min()), int(smooth[1].max())
    if max_px is not None:
        a, b = min(a, max_px), max(b, crop.shape[1] - 1 - max_px)
    if a <= 0 and b >= crop.shape[1] - 1:
        return mask
    part = crop[:, a:b + 1]
    if not part.any():
        return mask
    return _tight(part, mask.x0 + a, mask.y0, mask.image_size)


@dataclass(frozen=True, eq=False)
class _Runs:
    """The runs of a mask's rows (or columns) with pixels, separated by more than a gap of empty ones."""

    lines: npt.NDArray[np.intp]   # the rows (columns) with pixels
    starts: npt.NDArray[np.intp]  # per run, the index into ``lines`` of its first and last line
    ends: npt.NDArray[np.intp]
    mass: npt.NDArray[np.int64]   # pixels per run
    main: int                     # the run with the most pixels
    typical: float                # the main run's median pixels per line

    @classmethod
    def of(cls, counts: npt.NDArray[np.int64], gap: int) -> _Runs | None:
        """The runs of lines with pixels in ``counts`` (pixels per line); None when there is only one."""
        lines = np.flatnonzero(counts)
        breaks = np.flatnonzero(np.diff(lines) > gap + 1)
        if len(breaks) == 0:
            return None
        starts, ends = np.r_[0, breaks + 1], np.r_[breaks, len(lines) - 1]
        mass = np.add.reduceat(counts[lines], starts)
        main = int(np.argmax(mass))
        return cls(lines=lines, starts=starts, ends=ends, mass=mass, main=main,
                   typical=float(np.median(counts[lines[starts[main]:ends[main] + 1]])))

    def sparse(self, run: int, max_share: float, max_fill: float) -> bool:
        """< ``max_share`` of the mask's pixels, and < ``max_fill`` x the main run's median per line."""
        return bool(self.mass[run] < max_share * self.mass.sum()
                    and self.mass[run] < max_fill * self.typical * (self.ends[run] - self.starts[run] + 1))

    def first(self, run: int) -> int:
        return int(self.lines[self.starts[run]])

    def last(self, run: int) -> int:
        return int(self.lines[self.ends[run]])


def trim_detached_rows(mask: Mask, gap: int, max_share: float, max_fill: float) -> Mask:
    """``mask`` without the sparse runs of rows detached above its main part. Its rows with pixels
    fall into runs separated by more than ``gap`` empty rows; the main run holds the most pixels.
    Going up from it, the first run that holds less than ``max_share`` of the mask's pixels and
    less than ``max_fill`` x the main run's median pixels per row on average is dropped, with
    everything above it. Stereo proposals pick up sparse matches of the same depth well above the
    object (a cloudy sky over a bus, foliage), which can double the box's height; runs below the
    main part are kept (the feet beyond a gap in a pedestrian's depth)."""
    crop = mask.crop
    runs = _Runs.of(crop.sum(axis=1), gap) if gap > 0 and crop.size else None
    if runs is None:
        return mask
    run = runs.main - 1
    while run >= 0 and not runs.sparse(run, max_share, max_fill):
        run -= 1
    if run < 0:
        return mask
    top = runs.first(run + 1)
    return _tight(crop[top:], mask.x0, mask.y0 + top, mask.image_size)


def trim_detached_columns(mask: Mask, gap: int, max_share: float, max_fill: float) -> Mask:
    """``mask`` without the sparse runs of columns detached beside its main part: its columns with
    pixels fall into runs separated by more than ``gap`` empty columns, the main run holds the most
    pixels, and on each side the first run holding < ``max_share`` of the pixels and < ``max_fill``
    x the main run's median column height per column is dropped with everything beyond it."""
    crop = mask.crop
    runs = _Runs.of(crop.sum(axis=0), gap) if gap > 0 and crop.size else None
    if runs is None:
        return mask
    lo = hi = runs.main
    while lo > 0 and not runs.sparse(lo - 1, max_share, max_fill):
        lo -= 1
    while hi < len(runs.mass) - 1 and not runs.sparse(hi + 1, max_share, max_fill):
        hi += 1
    a, b = runs.first(lo), runs.last(hi)
    if a == runs.lines[0] and b == runs.lines[-1]:
        return mask
    return _tight(crop[:, a:b + 1], mask.x0 + a, mask.y0, mask.image_size)


def sample_quantiles(samples: FloatArray, quantiles: tuple[float, ...]) -> FloatArray:
    """``np.quantile(samples, quantiles, axis=1)`` (its default linear method, NaN where a row of
    samples holds one) of (P, K, C) samples -> (len(quantiles), P, C), the same values: the K
    samples of each (P, C) are sorted once (a contiguous last axis) and the two order statistics
    around each quantile blended with numpy's own arithmetic (``_lerp``: a + (b - a) t, or
    b - (b - a)(1 - t) from t = 0.5 on). Only a zero's sign can differ where a row holds both -0.0
    and 0.0 (sorting and ``np.partition`` may order equal values differently, as ``np.partition``'s
    SIMD variants already do between CPUs). ``np.quantile``'s multi-pivot partition along a strided
    axis cost ~3x this (4.1 -> 1.3 ms for 120 x 256 x 4 samples)."""
    values = np.sort(samples.transpose(0, 2, 1), axis=-1)      # (P, C, K), NaN last
    count = values.shape[-1]
    virtual = (count - 1) * np.asarray(quantiles, dtype=np.float64)
    below = np.floor(virtual)
    above = below + 1
    at_end = virtual >= count - 1
    below[at_end], above[at_end] = -1, -1
    below, above = below.astype(np.intp), above.astype(np.intp)
    gamma = virtual - below
    a, b = values[..., below], values[..., above]            # (P, C, Q)
    diff = b - a
    out = a + diff * gamma
    np.subtract(b, diff * (1 - gamma), out=out, where=gamma >= 0.5)
    out[np.isnan(values[..., -1])] = np.nan
    return out.transpose(2, 0, 1)


def window_medians(values: npt.NDArray[np.int64], radius: int) -> npt.NDArray[np.int64]:
    """(k, n) -> (k, n): the median of each value's 2 ``radius`` + 1 neighbours along the last axis,
    the first and last values repeated beyond the ends. The windows are gathered with one
    clipped index array and sorted in place (~3x faster than ``np.pad`` + a sliding-window view +
    ``np.partition`` on these short rows; the same values)."""
    n = values.shape[-1]
    index = np.clip(np.arange(n)[:, None] + np.arange(-radius, radius + 1), 0, n - 1)
    windows = values[..., index]
    windows.sort(axis=-1)
    return windows[..., radius]


def _tight(crop: npt.NDArray[np.uint8] | npt.NDArray[np.bool_], x0: int, y0: int, image_size: tuple[int, int]) -> Mask:
    """A mask cropped to the bounding box of its set pixels (``crop``, 0/1 or bool, holds at least
    one; its box from ``cv2.boundingRect``: one pass instead of two ``any`` reductions and two index scans)."""
    import cv2

    x, y, w, h = cv2.boundingRect(crop.view(np.uint8))
    return Mask(x0=x0 + x, y0=y0 + y, crop=crop[y:y + h, x:x + w].astype(bool), image_size=image_size)
