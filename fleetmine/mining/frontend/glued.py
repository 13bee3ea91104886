"""Proposals of two neighbours glued side by side, split where the mask's top edge steps (issue 12).

At 20-30 m on a short-baseline rig (RobotCar: f b = 236 px m, stereo depth sigma ~1 m at 22 m)
the bird's-eye grid smears each object's points along its ray, and two objects standing side by
side at nearly one depth (a car beside a truck whose rear is level with the car's, a traffic cone
in front of a cyclist) are one cluster at every blur scale. Their depths differ by less than the
disparity noise, but their heights do not: along the glued mask's columns the top edge runs at one
row over the first object and steps to another over the second. ``top_step_column`` finds the
largest such step; ``split_pixels`` cuts the proposal's pixels there, and the two sides become extra
proposals beside the glued one (``ObservationBuilder.build_many``), which selection can take instead.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from fleetmine.mining.types import Mask

__all__ = ["split_pixels", "top_step_column"]


def top_step_column(crop: npt.NDArray[np.bool_], min_step: float, min_side_px: int,
                    min_side_fraction: float = 0.15, flatness: float = 2.0) -> int | None:
    """The crop column where the mask's top edge steps the most between two level runs, or None
    when no such step reaches ``min_step`` (a fraction of the crop's height).

    ``crop``: (h, w) bool mask crop. The top edge is each column's first set row (columns without
    pixels take their left neighbour's, the first ones their right neighbour's). A step at column s
    is |median of the top edge over the k columns left of s - median over the k columns from s|,
    k = max(``min_side_px``, ``min_side_fraction`` w); both sides keep at least k columns, so the
    parts are objects, not a stray column. The step counts only where it is at least ``flatness``
    times the spread (10-90 % range) of the top edge within each of the two runs: the flank of a
    cone or a sloping roof changes as much within a run as between runs, a car beside a truck does
    not. Returns s in 1..w-1 (the right part starts there)."""
    h, w = crop.shape
    k = max(int(min_side_px), int(round(min_side_fraction * w)), 1)
    if min_step <= 0 or w < 2 * k or h < 2:
        return None
    has = crop.any(axis=0)
    if not has.any():
        return None
    top = np.where(has, crop.argmax(axis=0), -1)
    idx = np.where(has, np.arange(w), 0)
    np.maximum.accumulate(idx, out=idx)  # empty columns take the last filled column's top
    first = int(np.flatnonzero(has)[0])
    top = top[idx].astype(np.float64)
    top[:first] = top[first]
    windows = np.lib.stride_tricks.sliding_window_view(top, k)  # windows[i] = top[i:i + k]
    p10, med, p90 = np.percentile(windows, [10, 50, 90], axis=1)
    spread = p90 - p10
    n = w - 2 * k + 1  # split s = k + i: left run starts at i, right run at s
    steps = np.abs(med[:n] - med[k:k + n])
    level = steps >= flatness * np.maximum(spread[:n], spread[k:k + n])
    steps = np.where(level, steps, 0.0)
    best = int(np.argmax(steps))
    if steps[best] < min_step * h:
        return None
    end = best  # windows' medians change over a run of splits around the edge: take the run's middle
    while end + 1 < len(steps) and steps[end + 1] >= steps[best]:
        end += 1
    return (best + end) // 2 + k


def split_pixels(pixels: npt.NDArray[np.intp], mask: Mask, column: int,
                 image_width: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Flat pixel indices of an (H, ``image_width``) image left of / from the mask crop's ``column``."""
    xs = np.asarray(pixels) % image_width
    right = xs >= mask.x0 + column
    return pixels[~right], pixels[right]
