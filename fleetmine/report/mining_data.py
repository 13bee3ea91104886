"""The figures of one mined recording, read from its outputs (collection, sidecar, summary JSON).

The collection is preferred; a folder without one falls back to the sidecar's
``/tracks/summary`` and ``/tracks/observations`` channels.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from fleetmine.core import contract as c
from fleetmine.core.errors import ContractError, ReportError
from fleetmine.core.jsonfile import read_json_object
from fleetmine.core.mcapio import RecordingReader
from fleetmine.report.inputs import MiningRun

__all__ = ["RecordingFacts", "RunData", "TrackRow", "load_run", "read_summary"]

TABLE1 = ("frames", "proposals", "tracklets", "selected", "tracks", "known", "unknown")


@dataclass(frozen=True, kw_only=True)
class TrackRow:
    track_id: int
    length: int
    label: str
    known: bool
    distance_m: float  # median over the track's frames of |position| (camera frame), NaN if none


@dataclass(frozen=True, kw_only=True)
class RecordingFacts:
    path: Path
    info: dict[str, str]
    cameras: tuple[str, ...]
    topics: dict[str, int]
    duration_s: float
    images: int


@dataclass(frozen=True, kw_only=True)
class RunData:
    run: MiningRun
    summary: dict | None = None
    statistics: dict[str, int] | None = None
    tracks: tuple[TrackRow, ...] = ()
    tracks_source: str = ""  # "collection" or "sidecar"
    recording: RecordingFacts | None = None
    problems: tuple[str, ...] = field(default_factory=tuple)


def read_summary(path: Path) -> dict:
    return read_json_object(path, ReportError, "a mining summary")


def _median(values: list[float]) -> float:
    finite = sorted(v for v in values if math.isfinite(v))
    if not finite:
        return float("nan")
    mid = len(finite) // 2
    return finite[mid] if len(finite) % 2 else 0.5 * (finite[mid - 1] + finite[mid])


def _tracks_from_collection(root: Path, recording: str) -> tuple[tuple[TrackRow, ...], dict[str, int] | None]:
    from fleetmine.core.collection import read_table

    tracks = read_table(root, "tracks", recordings=[recording]).to_pydict()
    obs = read_table(root, "observations", recordings=[recording]).select(
        ["track_id", "pos_x", "pos_y", "pos_z"]).to_pydict()
    dist: dict[int, list[float]] = defaultdict(list)
    for tid, x, y, z in zip(obs["track_id"], obs["pos_x"], obs["pos_y"], obs["pos_z"], strict=True):
        if x is not None:
            dist[tid].append(math.sqrt(x * x + y * y + z * z))
    rows = tuple(TrackRow(track_id=t, length=n, label=lab, known=k, distance_m=_median(dist.get(t, [])))
                 for t, n, lab, k in zip(tracks["track_id"], tracks["length"], tracks["label"], tracks["known"],
                                         strict=True))
    stats = read_table(root, "statistics", recordings=[recording]).to_pylist()
    return rows, ({k: int(stats[0][k]) for k in TABLE1} if stats else None)


def _tracks_from_sidecar(sidecar: Path) -> tuple[TrackRow, ...]:
    dist: dict[int, list[float]] = defaultdict(list)
    with RecordingReader(sidecar) as reader:
        for message in reader.messages([c.TRACKS_OBSERVATIONS]):
            obs = message.decode()
            if obs.get("position"):
                dist[int(obs["track_id"])].append(math.sqrt(sum(v * v for v in obs["position"])))
        summaries = [m.decode() for m in reader.messages([c.TRACKS_SUMMARY])]
    return tuple(TrackRow(track_id=int(s["track_id"]), length=int(s["length"]), label=str(s.get("label", "unknown")),
                          known=bool(s.get("known")), distance_m=_median(dist.get(int(s["track_id"]), [])))
                 for s in summaries)


def _recording_facts(path: Path) -> RecordingFacts:
    with RecordingReader(path) as reader:
        counts = reader.message_counts()
        try:
            start, stop = reader.time_range()
        except ContractError:
            start = stop = 0
        info = reader.metadata().get(c.RECORDING_METADATA, {})
        cameras = tuple(reader.cameras())
    images = max((n for t, n in counts.items() if t.endswith("/image")), default=0)
    return RecordingFacts(path=path, info=dict(info), cameras=cameras, topics=counts,
                          duration_s=(stop - start) / 1e9, images=images)


def load_run(run: MiningRun) -> RunData:
    """Everything the report shows of one run; what cannot be read goes into ``problems``."""
    problems: list[str] = []
    summary = None
    if run.summary is not None:
        try:
            summary = read_summary(run.summary)
        except ReportError as err:
            problems.append(str(err))
    tracks: tuple[TrackRow, ...] = ()
    stats = None
    source = ""
    try:
        if run.collection is not None:
            tracks, stats = _tracks_from_collection(run.collection, run.recording)
            source = "collection"
        elif run.sidecar is not None:
            tracks, source = _tracks_from_sidecar(run.sidecar), "sidecar"
    except (ContractError, OSError, ValueError, KeyError) as err:
        problems.append(f"the tracks of {run.recording!r} could not be read: {err}")
    if stats is None and summary is not None and isinstance(summary.get("statistics"), dict):
        stats = {k: int(summary["statistics"].get(k, 0)) for k in TABLE1}
    facts = None
    if run.source is not None:
        try:
            facts = _recording_facts(run.source)
        except (ContractError, OSError) as err:
            problems.append(f"the recording {str(run.source)!r} could not be read: {err}")
    return RunData(run=run, summary=summary, statistics=stats, tracks=tracks, tracks_source=source,
                   recording=facts, problems=tuple(problems))
