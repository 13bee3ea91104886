"""RGB-D proposals at the registered depth image's border band (issue 12).

A structured-light sensor's depth registered to its colour camera has no reading in a band along
the image edges (the colour camera sees wider than the IR camera: 21-29 px at 640x480 for the
Asus Xtion Pro Live, ``fleetmine.samples.depth_sensor``). Objects near the robot stand mostly at
the image sides, so the part of them inside the band has no depth and their proposals stop at the
band: a pedestrian leaving the image on the left keeps the torso (whose colour lets the row fill of
``depth.fill_holes`` carry it to the edge) but loses the legs below it, which are all inside the
band. ``sensor_border`` measures the band of a frame from its raw depth; ``extend_into_border``
extends the masks of proposals that reach the left / right band down the band's columns to the row
where the proposal's footpoint meets the ground (objects stand on the floor), unless something
nearer stands beside the band there. Positions, points and covariances stay those of the measured
depth. Only the RGB-D path measures a band (``[frontend.depth] sensor_border_px``); stereo frames
have none and pass unchanged.

``drop_slivers`` removes RGB-D proposals only a few pixels wide (``sensor_min_width_px``): objects at
the sensor's 10 m limit keep only the pixels whose noise (14 cm there) brought them under it, and
their sparse points fall apart into thin slices, each a false track.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from fleetmine.mining.types import FrameData, Mask, Observation

__all__ = ["drop_slivers", "extend_into_border", "extend_mask", "sensor_border"]


def sensor_border(depth_m: npt.NDArray[np.float32], max_px: int) -> tuple[int, int, int, int]:
    """(top, bottom, left, right): how many image rows / columns at each edge hold no valid depth at
    all, each at most ``max_px`` (0 = off: no band). ``depth_m`` (H, W) metres, NaN where invalid."""
    if max_px <= 0:
        return (0, 0, 0, 0)
    valid = np.isfinite(depth_m)
    rows, cols = valid.any(axis=1), valid.any(axis=0)

    def leading(flags: npt.NDArray[np.bool_]) -> int:
        hit = np.flatnonzero(flags[:max_px])
        return int(hit[0]) if len(hit) else min(max_px, len(flags))

    return (leading(rows), leading(rows[::-1]), leading(cols), leading(cols[::-1]))


def extend_mask(full: npt.NDArray[np.bool_], border: tuple[int, int, int, int], ground_row: int | None, *,
                depth: npt.NDArray[np.float32] | None = None, object_depth: float = np.inf,
                occluder_margin_m: float = 0.5) -> bool:
    """Extend an (H, W) mask in place into the left / right border band; returns whether it changed.

    The band's columns that hold mask pixels run down from their lowest mask pixel to
    ``ground_row`` (None: not known, nothing changes) through pixels without depth (``depth``: a
    pixel that has depth, e.g. the floor the row fill carried into the band, ends its column),
    stopping at the first row where the depth just inside the band (the first three columns of the
    depth view) is nearer than ``object_depth`` - ``occluder_margin_m``: something in front of the
    object's lower part (the floor at its foot is ``ground_row``). Pixels there at the object's own
    depth are mostly the object itself (its legs just outside the band): they do not stop it (with
    ``object_depth`` + margin, as before, they did: a pedestrian at the right edge of RGB-D seed 2 kept
    only its torso in 23 frames). Rows are not extended sideways: where the colour
    continues, ``depth.fill_holes`` has carried the row to the edge already, and where it stopped the
    object ends (extending those rows to the edge lowered HOTA on the tuning seeds)."""
    if ground_row is None:
        return False
    h, w = full.shape
    _, _, left, right = border
    g = int(np.clip(ground_row, 0, h))
    nearer_than = object_depth - occluder_margin_m
    changed = False
    for band, beside in ((slice(0, left), slice(left, left + 3)), (slice(w - right, w), slice(w - right - 3, w - right))):
        if band.stop > band.start:
            changed |= _extend_down(full, band, beside, g, depth, nearer_than)
    return changed


def _extend_down(full: npt.NDArray[np.bool_], band: slice, beside: slice, ground_row: int,
                 depth: npt.NDArray[np.float32] | None, nearer_than: float) -> bool:
    """The band columns ``band`` of the mask run down from their lowest mask pixel to ``ground_row``,
    or to the first row where ``depth`` in the columns ``beside`` is nearer than ``nearer_than``;
    returns whether a pixel was added."""
    part = full[:, band]
    if part.size == 0 or not part.any():
        return False
    h = full.shape[0]
    has = part.any(axis=0)
    lowest = int((h - 1 - part[::-1].argmax(axis=0))[has].max())
    stop = ground_row
    if depth is not None and lowest + 1 < stop:
        with np.errstate(invalid="ignore"):
            near = np.flatnonzero((depth[lowest + 1:stop, beside] < nearer_than).any(axis=1))
        if len(near):
            stop = lowest + 1 + int(near[0])
    bottom_of = h - 1 - part[::-1].argmax(axis=0)
    rows = np.arange(h)[:, None]
    below = has[None, :] & (rows > bottom_of[None, :]) & (rows < stop)
    if depth is not None:  # a column stops at its first pixel with depth (the filled floor, another object)
        below &= np.cumsum(below & np.isfinite(depth[:, band]), axis=0) == 0
    full[:, band] = part | below
    return bool(below.any())


def _ground_row(observation: Observation, frame: FrameData) -> int | None:
    """Image row of the observation's footpoint (its position dropped onto the ground plane)."""
    _, y, z = (float(v) for v in observation.footpoint)
    if not np.isfinite(y) or z <= 0.1:
        return None
    return int(np.ceil(frame.calibration.fy * y / z + frame.calibration.cy))


def extend_into_border(observations: Sequence[Observation], frame: FrameData, border: tuple[int, int, int, int], *,
                       tolerance_px: int = 2) -> list[Observation]:
    """The observations with the masks that reach the frame's left / right depth border band (to
    within ``tolerance_px`` of its inner edge) extended into it (``extend_mask``); the others
    unchanged. ``border`` as ``sensor_border`` gives it; all zero (stereo) returns them as they are."""
    _, _, left, right = border
    if not (left or right):
        return list(observations)
    w = frame.calibration.width
    out = []
    for o in observations:
        x0, _, x1, _ = o.mask.box
        if o.mask.area and ((left and x0 <= left + tolerance_px) or (right and x1 >= w - right - tolerance_px)):
            full = o.mask.to_full()
            if extend_mask(full, border, _ground_row(o, frame), depth=frame.depth, object_depth=float(o.position[2])):
                o = replace(o, mask=_grown_down(full, o.mask))
        out.append(o)
    return out


def _grown_down(full: npt.NDArray[np.bool_], mask: Mask) -> Mask:
    """The extended mask of ``full`` as a crop: it only grows down within its columns, so its crop keeps
    ``mask``'s left, right and top edges (``Mask.from_full`` would scan the whole image)."""
    x0, y0 = mask.x0, mask.y0
    x1 = x0 + mask.crop.shape[1]
    rows = np.flatnonzero(full[y0:, x0:x1].any(axis=1))
    return Mask(x0=x0, y0=y0, crop=full[y0:y0 + int(rows[-1]) + 1, x0:x1].copy(), image_size=mask.image_size)


def drop_slivers(observations: Sequence[Observation], min_width_px: float, image_width: int, *,
                 limit_width_px: float = 0.0, limit_depth_m: float = np.inf, limit_margin_m: float = 3.0) -> list[Observation]:
    """The observations whose mask box is at least ``min_width_px`` wide at a 640 px wide image
    (scaled to ``image_width``), and at least ``limit_width_px`` wide when their depth is within
    ``limit_margin_m`` of ``limit_depth_m`` (the sensor's range limit: the slices of objects just
    beyond it are found there, while narrow objects farther inside the range stay); 0 keeps them all."""
    if min_width_px <= 0 and limit_width_px <= 0:
        return list(observations)
    scale = image_width / 640.0
    near_limit = limit_depth_m - limit_margin_m

    def wide_enough(o: Observation) -> bool:
        width = o.mask.box[2] - o.mask.box[0]
        needed = max(min_width_px, limit_width_px) if float(o.position[2]) >= near_limit else min_width_px
        return width >= needed * scale

    return [o for o in observations if wide_enough(o)]
