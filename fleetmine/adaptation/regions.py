"""The regions subselection reads: ground / tall-structure mask and far mask from depth and the
ground plane, and the paper's cyclist rule for mined tracks.

Heights are signed distances to the ground plane n . p + d = 0 (n up, camera frame, KITTI axes);
depth is camera Z in metres (NaN or inf where invalid / sky).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["RegionConfig", "TrackBox", "background_masks", "merge_cyclists"]


@dataclass(frozen=True, kw_only=True)
class RegionConfig:
    """Thresholds of the region masks (the paper: tall structure > 2.5 m, far > 30 m).

    ``ground_tolerance_m``: pixels within this height of the plane count as ground (stereo noise).
    """

    tall_structure_m: float = 2.5
    ground_tolerance_m: float = 0.25
    far_depth_m: float = 30.0


def background_masks(depth_m: npt.NDArray[np.floating], normal: Sequence[float], offset: float, *,
                     fx: float, fy: float, cx: float, cy: float, config: RegionConfig = RegionConfig()
                     ) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """(neg_mask, far_mask), each (H, W) bool: pixels on the ground or on tall structure, and
    pixels whose depth exceeds ``config.far_depth_m`` (sky with infinite depth included)."""
    depth = np.asarray(depth_m, np.float64)
    h, w = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    z = np.where(valid, depth, 0.0)
    x = (np.arange(w)[None, :] - cx) / fx * z
    y = (np.arange(h)[:, None] - cy) / fy * z
    n = np.asarray(normal, np.float64)
    height = n[0] * x + n[1] * y + n[2] * z + offset
    neg = valid & ((np.abs(height) <= config.ground_tolerance_m) | (height > config.tall_structure_m))
    far = (valid & (depth > config.far_depth_m)) | np.isposinf(depth)
    return neg, far


@dataclass(frozen=True, kw_only=True)
class TrackBox:
    """One mined track in one frame: box (x1, y1, x2, y2) px, 3-D position (camera frame, m)."""

    track_id: int
    label: str
    box: tuple[float, float, float, float]
    position: tuple[float, float, float] | None


def merge_cyclists(frames: Mapping[int, Sequence[TrackBox]], *, max_distance_m: float = 1.0,
                   bicycle: str = "bicycle", person: str = "person") -> dict[int, list[TrackBox]]:
    """The paper's cyclist rule: a bicycle track and a person track whose 3-D positions are within
    ``max_distance_m`` in every frame they share become one ``cyclist`` track (union box, the
    bicycle's id, the person's position). ``frames`` maps a frame key to its track boxes."""
    pairs: dict[tuple[int, int], bool] = {}
    for boxes in frames.values():
        bikes = [b for b in boxes if b.label == bicycle and b.position is not None]
        people = [b for b in boxes if b.label == person and b.position is not None]
        for b in bikes:
            for p in people:
                near = float(np.linalg.norm(np.subtract(b.position, p.position))) <= max_distance_m
                pairs[(b.track_id, p.track_id)] = pairs.get((b.track_id, p.track_id), True) and near
    taken_b: dict[int, int] = {}
    taken_p: set[int] = set()
    for (b, p), near in sorted(pairs.items()):
        if near and b not in taken_b and p not in taken_p:
            taken_b[b] = p
            taken_p.add(p)
    out: dict[int, list[TrackBox]] = {}
    for key, boxes in frames.items():
        by_id = {b.track_id: b for b in boxes}
        kept = []
        for box in boxes:
            if box.track_id in taken_p:
                continue
            if box.track_id in taken_b and taken_b[box.track_id] in by_id:
                mate = by_id[taken_b[box.track_id]]
                union = (min(box.box[0], mate.box[0]), min(box.box[1], mate.box[1]),
                         max(box.box[2], mate.box[2]), max(box.box[3], mate.box[3]))
                box = TrackBox(track_id=box.track_id, label="cyclist", box=union, position=mate.position)
            elif box.track_id in taken_b:
                box = TrackBox(track_id=box.track_id, label="cyclist", box=box.box, position=box.position)
            kept.append(box)
        out[key] = kept
    # a person whose bicycle is absent from a frame stays a cyclist part: shown as its own cyclist box
    for key, boxes in frames.items():
        ids = {b.track_id for b in boxes}
        for box in boxes:
            if box.track_id in taken_p and not any(taken_b[b] == box.track_id and b in ids for b in taken_b):
                out[key].append(TrackBox(track_id=box.track_id, label="cyclist", box=box.box, position=box.position))
    return out
