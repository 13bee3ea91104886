"""RGB-D tracks coasted through the depth border band out of (and into) the image (issue 12).

A structured-light sensor's depth registered to its colour camera has no reading in a band along
the left and right image edges (21-23 px for the Asus Xtion Pro Live at 640x480,
``fleetmine.mining.frontend.border``). An object leaving the image at a side is still seen by the
colour camera while it crosses that band, but it has no depth there, so its proposals and its
track end when the part of it outside the band gets too narrow; an object entering the image is
found only once it is out of the band. ``coast_tracks`` continues such a track for at most
``band_coast_frames`` frames: a track whose last box reaches the band (within ``tolerance_px``) and
whose inner edge (the left edge at the right band, the right edge at the left band) moved outwards
by at least ``band_coast_min_speed_px`` a frame over its last ``velocity_frames`` frames keeps that
edge moving at that speed, the outer edge at the image edge and its rows, until it is narrower than
``min_width_px``, reaches a frame the track already has, or the recording ends; the same backwards
from a track's first frame for objects that came in. The added states are predicted ones
(``obs = -1``, as the tracklets' holes) with a rectangular mask and the measured end's 3D position
and extent. Frames without a band (stereo: (0, 0, 0, 0)) never coast.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from fleetmine.mining.backend.merging import MinedTrack
from fleetmine.mining.backend.tracklet_types import TrackletFrame
from fleetmine.mining.types import Mask

__all__ = ["BandFrame", "coast_tracks"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class BandFrame:
    """What coasting needs of a frame: its time (ns), image size (px) and left / right depth band (px)."""

    timestamp_ns: int
    width: int
    height: int
    left: int
    right: int


def coast_tracks(tracks: Sequence[MinedTrack], frames: Mapping[int, BandFrame], *, max_frames: int,
                 min_speed_px: float, velocity_frames: int = 4, tolerance_px: float = 2.0,
                 min_width_px: float = 4.0) -> list[MinedTrack]:
    """The tracks, each coasted out of / into the image through the depth band (module docstring);
    ``max_frames`` 0 returns them unchanged. ``frames``: frame index -> ``BandFrame``."""
    if max_frames <= 0:
        return list(tracks)
    out = []
    for track in tracks:
        added: dict[int, TrackletFrame] = {}
        for direction in (1, -1):
            added.update(_coast_end(track, frames, direction, max_frames=max_frames, min_speed_px=min_speed_px,
                                    velocity_frames=velocity_frames, tolerance_px=tolerance_px,
                                    min_width_px=min_width_px))
        out.append(dataclasses.replace(track, frames=dict(sorted({**track.frames, **added}.items()))) if added else track)
    return out


def _coast_end(track: MinedTrack, frames: Mapping[int, BandFrame], direction: int, *, max_frames: int,
               min_speed_px: float, velocity_frames: int, tolerance_px: float,
               min_width_px: float) -> dict[int, TrackletFrame]:
    """The states added after the track's last frame (``direction`` 1) or before its first (-1)."""
    order = sorted(track.frames)
    if len(order) < 2:
        return {}
    end_t = order[-1] if direction == 1 else order[0]
    ref_t = order[-1 - min(velocity_frames, len(order) - 1)] if direction == 1 else order[min(velocity_frames, len(order) - 1)]
    band = frames.get(end_t)
    if band is None:
        return {}
    end, ref = track.frames[end_t], track.frames[ref_t]
    x0, y0, x1, y1 = end.box
    if band.right and x1 >= band.width - band.right - tolerance_px:
        speed = (x0 - ref.box[0]) / (end_t - ref_t)  # left edge, px a frame (outwards: right)
        sign = 1.0
    elif band.left and x0 <= band.left + tolerance_px:
        speed = (ref.box[2] - x1) / (end_t - ref_t)  # right edge, outwards: left
        sign = -1.0
    else:
        return {}
    if speed * direction < min_speed_px:
        return {}
    added = {}
    for step in range(1, max_frames + 1):
        t = end_t + direction * step
        info = frames.get(t)
        if info is None or t in track.frames:
            break
        shift = sign * speed * direction * step
        box = (x0 + shift, y0, float(info.width), y1) if sign > 0 else (0.0, y0, x1 + shift, y1)
        if box[2] - box[0] < min_width_px:
            break
        added[t] = TrackletFrame(frame=t, timestamp_ns=info.timestamp_ns, mask=_rectangle(box, info), obs=-1,
                                 position=end.position, extent=end.extent)
    return added


def _rectangle(box: tuple[float, float, float, float], info: BandFrame) -> Mask:
    """A filled rectangular mask of the (float) box, clipped to the image."""
    x0, x1 = int(np.clip(round(box[0]), 0, info.width - 1)), int(np.clip(round(box[2]), 1, info.width))
    y0, y1 = int(np.clip(round(box[1]), 0, info.height - 1)), int(np.clip(round(box[3]), 1, info.height))
    crop = np.ones((max(y1 - y0, 1), max(x1 - x0, 1)), bool)
    return Mask(x0=x0, y0=y0, crop=crop, image_size=(info.height, info.width))
