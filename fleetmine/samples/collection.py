"""A ground-truth track collection from seeded synthetic drives (benchmarks, tests, training data
for discovery; ``fleetmine discover --synthetic`` and the discovery benchmark wire it in).

Each drive is rendered once into ``<out>/<recording>.mcap`` (the unified MCAP, as the fleet
would record it) and its ground-truth objects become tracks of ``<out>/collection``: one
observation per frame where the object is visible enough (``min_box_px`` on its longer side,
``min_visible`` of its pixels), one track per object with at least ``min_length`` such frames.
With ``frame_stride`` > 1 only every n-th frame is rendered and recorded (a lower frame rate:
more distinct objects per rendered frame, which keeps large GT collections cheap on a CPU).
The track ``label`` is the ground-truth class; ``known`` says whether the class is one of
``train_classes`` (the classes an embedding may be trained on).
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from fleetmine.core.collection import write_recording
from fleetmine.core.tracks import TrackObservation, TrackSummary
from fleetmine.core.taxonomy import KNOWN_CLASSES
from fleetmine.samples.drive import Drive, SyntheticFrame, generate
from fleetmine.samples.writers.common import FrameSink, feed
from fleetmine.samples.writers.mcap import McapSink

__all__ = ["SyntheticCollectionConfig", "class_counts", "make_gt_collection"]


@dataclass(frozen=True, kw_only=True)
class SyntheticCollectionConfig:
    """Which drives and which ground-truth objects make the collection."""

    seeds: tuple[int, ...] = (0,)
    frames: int = 40
    frame_stride: int = 1
    kind: str = "kitti"
    size: str = "small"
    domain: str = "default"
    min_box_px: float = 10.0
    min_visible: float = 0.4
    min_length: int = 3
    train_classes: tuple[str, ...] = KNOWN_CLASSES


class _GTCollector:
    """Frame sink keeping the visible ground-truth boxes of the reference camera."""

    def __init__(self, camera: str, config: SyntheticCollectionConfig) -> None:
        self.camera, self.config = camera, config
        self.rows: dict[int, list[TrackObservation]] = defaultdict(list)
        self.cls: dict[int, str] = {}

    def add(self, frame: SyntheticFrame) -> None:
        for o in frame.objects:
            x1, y1, x2, y2 = o.box2d
            if max(x2 - x1, y2 - y1) + 1 < self.config.min_box_px or o.visible_fraction < self.config.min_visible:
                continue
            known = o.cls in self.config.train_classes
            self.cls[o.track_id] = o.cls
            self.rows[o.track_id].append(TrackObservation(
                track_id=o.track_id, camera=self.camera, timestamp_ns=frame.timestamp_ns,
                box=(x1, y1, x2 + 1, y2 + 1), score=1.0, label=o.cls, known=known,
                position=o.location, extent=(o.dimensions[1], o.dimensions[0], o.dimensions[2])))

    def close(self) -> Path:
        return Path(os.devnull)

    def abort(self) -> None:
        self.rows.clear()

    def tracks(self, period_ns: int) -> tuple[list[TrackObservation], list[TrackSummary]]:
        obs: list[TrackObservation] = []
        summaries: list[TrackSummary] = []
        for tid in sorted(self.rows):
            rows = self.rows[tid]
            if len(rows) < self.config.min_length:
                continue
            obs.extend(rows)
            summaries.append(TrackSummary(
                track_id=tid, camera=self.camera, start_ns=rows[0].timestamp_ns,
                stop_ns=rows[-1].timestamp_ns + period_ns, length=len(rows), label=self.cls[tid],
                known=self.cls[tid] in self.config.train_classes, score=1.0))
        return obs, summaries


def _render(drive: Drive, sinks: Sequence[FrameSink], stride: int) -> None:
    if stride <= 1:
        feed(drive, sinks)
        return
    try:
        for index in range(0, len(drive), stride):
            frame = drive.frame(index)
            for sink in sinks:
                sink.add(frame)
    except BaseException:
        for sink in sinks:
            sink.abort()
        raise
    for sink in sinks:
        sink.close()


def make_gt_collection(out: str | os.PathLike[str], config: SyntheticCollectionConfig, *,
                       progress: Callable[[int, int], None] | None = None) -> Path:
    """Render the drives of ``config`` into ``out`` (recordings + ``collection``); returns the
    collection folder. Drives whose MCAP already exists with its collection partition are reused."""
    out = Path(out)
    collection = out / "collection"
    for done, seed in enumerate(config.seeds):
        stride = f"_st{config.frame_stride}" if config.frame_stride > 1 else ""
        recording = f"synth_{config.kind}_{config.size}_{config.domain}{stride}_s{seed:04d}"
        mcap = out / f"{recording}.mcap"
        part = collection / "tracks" / f"recording={recording}" / "part-0.parquet"
        if not (mcap.is_file() and part.is_file()):
            mcap.unlink(missing_ok=True)
            drive = generate(kind=config.kind, frames=config.frames, seed=seed, size=config.size,
                             domain=config.domain)
            gt = _GTCollector(drive.camera_names[0], config)
            _render(drive, [McapSink(drive, mcap), gt], config.frame_stride)
            period = config.frame_stride * (drive.timestamps_ns[1] - drive.timestamps_ns[0]) if len(drive) > 1 else 1
            observations, tracks = gt.tracks(period)
            write_recording(collection, recording, observations=observations, tracks=tracks)
        if progress is not None:
            progress(done + 1, len(config.seeds))
    return collection


def class_counts(labels: Sequence[str]) -> dict[str, int]:
    counts: dict[str, int] = defaultdict(int)
    for label in labels:
        counts[label] += 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))
