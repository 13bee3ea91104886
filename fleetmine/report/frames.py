"""A strip of recording frames with the mined tracks drawn as Foxglove shows them.

Outlines, labels and colours come from the sidecar's ``/<cam>/tracks`` ``ImageAnnotations`` (the
mask outline or box, ``#id class`` and the per-track colour written by mining); whether a track is
known comes from ``/tracks/observations``. Known tracks are drawn with solid outlines, unknown ones
dashed; the caption says which is which.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.core import contract as c
from fleetmine.core.mcapio import RecordingReader, decode_image
from fleetmine.core.time import TimeWindow
from fleetmine.report.model import Figure, data_uri

__all__ = ["DrawnTrack", "FrameShot", "frame_strip", "read_shots", "to_rgb"]

_BAYER = {"bayer_gbrg8": "COLOR_BayerGR2RGB", "bayer_rggb8": "COLOR_BayerBG2RGB",
          "bayer_bggr8": "COLOR_BayerRG2RGB", "bayer_grbg8": "COLOR_BayerGB2RGB"}
MAX_WIDTH = 900


@dataclass(frozen=True, kw_only=True, eq=False)
class DrawnTrack:
    """One track's outline in one frame: polygon (pixels), label, RGB colour 0..255, known flag."""

    track_id: int
    points: tuple[tuple[float, float], ...]
    label: str
    color: tuple[int, int, int]
    known: bool


@dataclass(frozen=True, kw_only=True, eq=False)
class FrameShot:
    index: int
    timestamp_ns: int
    drive_start_ns: int  # log time of the drive's first annotated frame
    pixels: npt.NDArray[np.uint8]  # (H, W, 3) RGB
    tracks: tuple[DrawnTrack, ...]


def to_rgb(image) -> npt.NDArray[np.uint8]:
    """Any contract image as (H, W, 3) uint8 RGB (Bayer demosaiced, 16-bit scaled, mono as grey)."""
    import cv2

    arr = image.to_array()
    if image.encoding in _BAYER:
        return cv2.cvtColor(arr, getattr(cv2, _BAYER[image.encoding]))
    if arr.dtype != np.uint8:
        finite = np.nan_to_num(arr.astype(np.float32))
        top = float(np.percentile(finite, 99)) or 1.0
        arr = np.clip(finite / top * 255.0, 0, 255).astype(np.uint8)
    if arr.ndim == 2:
        return np.repeat(arr[..., None], 3, axis=2)
    return np.ascontiguousarray(arr[..., :3])


def _annotation_tracks(msg, known: dict[int, bool]) -> tuple[DrawnTrack, ...]:
    out = []
    for points, text in zip(msg.points, msg.texts, strict=False):
        label = text.text
        try:
            track_id = int(label.split()[0].lstrip("#"))
        except (ValueError, IndexError):
            track_id = -1
        col = points.outline_color
        out.append(DrawnTrack(track_id=track_id, points=tuple((p.x, p.y) for p in points.points), label=label,
                              color=(int(col.r * 255), int(col.g * 255), int(col.b * 255)),
                              known=known.get(track_id, not label.endswith(" unknown"))))
    return tuple(out)


def _pick(counts: Sequence[tuple[int, int]], n: int) -> list[int]:
    """Up to ``n`` frame times spread over the drive, each the busiest frame of its stretch."""
    if not counts:
        return []
    stretches = np.array_split(np.arange(len(counts)), min(n, len(counts)))
    return [counts[max(s, key=lambda k: (counts[k][1], -k))][0] for s in stretches if len(s)]


def read_shots(recording: Path, sidecar: Path, *, camera: str | None = None, count: int = 6) -> list[FrameShot]:
    """``count`` frames of ``recording`` with the tracks of ``sidecar`` (camera: the annotated one)."""
    with RecordingReader(sidecar) as side:
        topics = [t for t in side.topics() if t.endswith("/tracks") and c.camera_of(t)]
        if camera is not None:
            topics = [t for t in topics if c.camera_of(t) == camera]
        if not topics:
            return []
        topic = topics[0]
        annotations = {m.log_time_ns: m.decode() for m in side.messages([topic])}
        known = {int(o["track_id"]): bool(o.get("known")) for o in
                 (m.decode() for m in side.messages([c.TRACKS_OBSERVATIONS]))}
    times = sorted(annotations)
    chosen = _pick([(t, len(annotations[t].texts)) for t in times], count)
    image_topic = c.image_topic(c.camera_of(topic) or "")
    shots = []
    with RecordingReader(recording) as reader:
        for t in chosen:
            for message in reader.messages([image_topic], TimeWindow(start_ns=t, stop_ns=t + 1)):
                shots.append(FrameShot(index=times.index(t), timestamp_ns=t, drive_start_ns=times[0], pixels=to_rgb(decode_image(message)),
                                       tracks=_annotation_tracks(annotations[t], known)))
                break
    return shots


def _dashed(draw, points: Sequence[tuple[float, float]], color, width: int, dash: float = 7.0) -> None:
    loop = list(points) + [points[0]]
    for (x0, y0), (x1, y1) in zip(loop[:-1], loop[1:], strict=True):
        length = float(np.hypot(x1 - x0, y1 - y0))
        steps = max(int(length // dash), 1)
        for k in range(0, steps, 2):
            a, b = k / steps, min((k + 1) / steps, 1.0)
            draw.line([(x0 + (x1 - x0) * a, y0 + (y1 - y0) * a), (x0 + (x1 - x0) * b, y0 + (y1 - y0) * b)],
                      fill=color, width=width)


def _draw(shot: FrameShot):
    from PIL import Image as PILImage
    from PIL import ImageDraw, ImageFont

    img = PILImage.fromarray(shot.pixels)
    scale = 2.0 if img.width < 500 else 1.0
    if img.width * scale > MAX_WIDTH:
        scale = MAX_WIDTH / img.width
    if scale != 1.0:
        img = img.resize((round(img.width * scale), round(img.height * scale)), PILImage.Resampling.LANCZOS)
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default(size=13)
    for track in shot.tracks:
        pts = [(x * scale, y * scale) for x, y in track.points]
        if len(pts) < 2:
            continue
        if track.known:
            draw.line(pts + [pts[0]], fill=track.color, width=3, joint="curve")
        else:
            _dashed(draw, pts, track.color, 3)
        x, y = min(p[0] for p in pts), min(p[1] for p in pts)
        left, top, right, bottom = draw.textbbox((x, y), track.label, font=font)
        y = max(y - (bottom - top) - 4, 0)
        left, top, right, bottom = draw.textbbox((x + 3, y + 1), track.label, font=font)
        draw.rectangle((left - 3, top - 2, right + 3, bottom + 2), fill=track.color)
        draw.text((x + 3, y + 1), track.label, fill=(0, 0, 0) if sum(track.color) > 420 else (255, 255, 255), font=font)
    return img


def frame_strip(shots: Sequence[FrameShot]) -> list[Figure]:
    """One embedded JPEG per shot, captioned with frame number, time and its known/unknown counts."""
    figures = []
    for shot in shots:
        buf = io.BytesIO()
        _draw(shot).save(buf, format="JPEG", quality=85)
        known = sum(t.known for t in shot.tracks)
        caption = (f"frame {shot.index} · t = {(shot.timestamp_ns - shot.drive_start_ns) / 1e9:.1f} s · "
                   f"{known} known (solid), {len(shot.tracks) - known} unknown (dashed)")
        figures.append(Figure(caption=caption, src=data_uri(buf.getvalue(), "image/jpeg"),
                              alt=f"frame {shot.index} with {len(shot.tracks)} mined tracks"))
    return figures
