"""The fleet-level track collection (DESIGN.md 2.3): Apache Parquet, partitioned by recording.

Layout under a collection root (hive partitioning, readable by pandas, polars and DuckDB
without fleetmine, e.g. ``duckdb.sql("select * from 'root/observations/**/*.parquet'")``)::

    observations/recording=<id>/part-0.parquet   one row per (track, frame)
    tracks/recording=<id>/part-0.parquet         one row per track (+ embedding, cluster, outlier)
    statistics/recording=<id>/part-0.parquet     one row per recording: the KTC-style counts

A recording's partition is written to a temporary file and renamed, so readers never see a
partial partition; writing a recording again replaces its partition (results are keyed by
recording id, never duplicated).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, fields
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from fleetmine.core.errors import ContractError
from fleetmine.core.tracks import TrackObservation, TrackSummary

__all__ = [
    "OBSERVATION_SCHEMA",
    "STATISTICS_SCHEMA",
    "TRACK_SCHEMA",
    "RecordingStatistics",
    "iter_observations",
    "iter_tracks",
    "read_table",
    "write_recording",
]

_TOPK = pa.list_(pa.struct([("name", pa.string()), ("p", pa.float32())]))

OBSERVATION_SCHEMA = pa.schema([
    ("recording", pa.string()), ("track_id", pa.int64()), ("camera", pa.string()),
    ("timestamp_ns", pa.int64()),
    ("x1", pa.float32()), ("y1", pa.float32()), ("x2", pa.float32()), ("y2", pa.float32()),
    ("mask_height", pa.int32()), ("mask_width", pa.int32()), ("mask_rle", pa.string()),
    ("pos_x", pa.float32()), ("pos_y", pa.float32()), ("pos_z", pa.float32()),
    ("extent_w", pa.float32()), ("extent_h", pa.float32()), ("extent_l", pa.float32()),
    ("score", pa.float32()), ("label", pa.string()), ("known", pa.bool_()), ("observed", pa.bool_()),
    ("class_topk", _TOPK),
])

TRACK_SCHEMA = pa.schema([
    ("recording", pa.string()), ("track_id", pa.int64()), ("camera", pa.string()),
    ("start_ns", pa.int64()), ("stop_ns", pa.int64()), ("length", pa.int32()),
    ("label", pa.string()), ("known", pa.bool_()), ("score", pa.float32()),
    ("cluster_id", pa.int32()), ("outlier_score", pa.float32()), ("embedding", pa.list_(pa.float32())),
    ("cluster_probability", pa.float32()),
])

STATISTICS_SCHEMA = pa.schema([
    ("recording", pa.string()), ("frames", pa.int64()), ("proposals", pa.int64()),
    ("tracklets", pa.int64()), ("selected", pa.int64()), ("tracks", pa.int64()),
    ("known", pa.int64()), ("unknown", pa.int64()),
])

# Nullable columns added after the first release: older partitions read with nulls there.
_ADDED_LATER: dict[str, tuple[str, ...]] = {"tracks": ("cluster_probability",)}

_SAFE_ID = re.compile(r"^[A-Za-z0-9_.\-]+$")


@dataclass(frozen=True, slots=True, kw_only=True)
class RecordingStatistics:
    """The counts of the paper's Table 1 for one recording."""

    frames: int
    proposals: int
    tracklets: int
    selected: int
    tracks: int
    known: int
    unknown: int


def _check_id(recording: str) -> str:
    if not _SAFE_ID.match(recording):
        raise ContractError(f"recording id {recording!r} may only hold letters, digits, '_', '-' and '.'")
    return recording


def _observation_rows(recording: str, observations: Iterable[TrackObservation]) -> dict[str, list]:
    cols: dict[str, list] = {name: [] for name in OBSERVATION_SCHEMA.names}
    for o in observations:
        rle = o.mask_rle or {}
        size = rle.get("size") or [None, None]
        counts = rle.get("counts")
        pos = o.position or (None, None, None)
        ext = o.extent or (None, None, None)
        top = sorted(o.class_posterior.items(), key=lambda kv: -kv[1])[:5]
        values = [recording, o.track_id, o.camera, o.timestamp_ns, *o.box, size[0], size[1],
                  counts.decode() if isinstance(counts, bytes) else counts, *pos, *ext, o.score, o.label,
                  o.known, o.observed, [{"name": k, "p": v} for k, v in top]]
        for name, value in zip(OBSERVATION_SCHEMA.names, values, strict=True):
            cols[name].append(value)
    return cols


def _track_rows(recording: str, tracks: Iterable[TrackSummary],
                extras: Mapping[int, Mapping[str, object]]) -> dict[str, list]:
    cols: dict[str, list] = {name: [] for name in TRACK_SCHEMA.names}
    for t in tracks:
        extra = extras.get(t.track_id, {})
        values = [recording, t.track_id, t.camera, t.start_ns, t.stop_ns, t.length, t.label, t.known, t.score,
                  extra.get("cluster_id", t.cluster_id), extra.get("outlier_score"), extra.get("embedding"),
                  extra.get("cluster_probability")]
        for name, value in zip(TRACK_SCHEMA.names, values, strict=True):
            cols[name].append(value)
    return cols


def _write_partition(root: Path, table_name: str, recording: str, table: pa.Table) -> Path:
    part_dir = root / table_name / f"recording={recording}"
    part_dir.mkdir(parents=True, exist_ok=True)
    final = part_dir / "part-0.parquet"
    tmp = part_dir / f".part-0.parquet.partial-{os.getpid()}"
    try:
        pq.write_table(table.drop_columns(["recording"]), tmp, compression="zstd")
        os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)
    return final


def write_recording(root: str | os.PathLike[str], recording: str, *,
                    observations: Iterable[TrackObservation], tracks: Iterable[TrackSummary],
                    statistics: RecordingStatistics | None = None,
                    track_extras: Mapping[int, Mapping[str, object]] | None = None) -> list[Path]:
    """Write (or replace) one recording's partitions; returns the files written.

    ``track_extras`` maps track id -> optional ``cluster_id``, ``outlier_score``, ``embedding``,
    ``cluster_probability``.
    """
    root, recording = Path(root), _check_id(recording)
    written = [
        _write_partition(root, "observations", recording,
                         pa.table(_observation_rows(recording, observations), schema=OBSERVATION_SCHEMA)),
        _write_partition(root, "tracks", recording,
                         pa.table(_track_rows(recording, tracks, track_extras or {}), schema=TRACK_SCHEMA)),
    ]
    if statistics is not None:
        row = {"recording": [recording]} | {f.name: [getattr(statistics, f.name)] for f in fields(statistics)}
        written.append(_write_partition(root, "statistics", recording, pa.table(row, schema=STATISTICS_SCHEMA)))
    return written


def read_table(root: str | os.PathLike[str], table_name: str, *, recordings: Iterable[str] | None = None) -> pa.Table:
    """Read ``observations``, ``tracks`` or ``statistics`` (all recordings, or the given ones)."""
    schema = {"observations": OBSERVATION_SCHEMA, "tracks": TRACK_SCHEMA, "statistics": STATISTICS_SCHEMA}.get(table_name)
    if schema is None:
        raise ContractError(f"the collection has no table {table_name!r}")
    base = Path(root) / table_name
    wanted = None if recordings is None else set(recordings)
    parts = []
    for part in sorted(base.glob("recording=*/part-0.parquet")):
        recording = part.parent.name.split("=", 1)[1]
        if wanted is not None and recording not in wanted:
            continue
        table = pq.read_table(part)
        table = table.add_column(0, "recording", pa.array([recording] * len(table), pa.string()))
        for name in _ADDED_LATER.get(table_name, ()):  # partitions written before the column existed
            if name not in table.column_names:
                table = table.append_column(name, pa.nulls(len(table), schema.field(name).type))
        parts.append(table.select(schema.names).cast(schema))
    return pa.concat_tables(parts) if parts else schema.empty_table()


def iter_observations(root: str | os.PathLike[str], *, recordings: Iterable[str] | None = None
                      ) -> Iterator[tuple[str, TrackObservation]]:
    """(recording, TrackObservation) for every row of the observations table."""
    for row in read_table(root, "observations", recordings=recordings).to_pylist():
        rle = None if row["mask_rle"] is None else {"size": [row["mask_height"], row["mask_width"]],
                                                    "counts": row["mask_rle"]}
        pos = None if row["pos_x"] is None else (row["pos_x"], row["pos_y"], row["pos_z"])
        ext = None if row["extent_w"] is None else (row["extent_w"], row["extent_h"], row["extent_l"])
        yield row["recording"], TrackObservation(
            track_id=row["track_id"], camera=row["camera"], timestamp_ns=row["timestamp_ns"],
            box=(row["x1"], row["y1"], row["x2"], row["y2"]), score=row["score"], mask_rle=rle, position=pos,
            extent=ext, class_posterior={d["name"]: d["p"] for d in row["class_topk"] or []},
            label=row["label"], known=row["known"], observed=row["observed"])


def iter_tracks(root: str | os.PathLike[str], *, recordings: Iterable[str] | None = None
                ) -> Iterator[tuple[str, TrackSummary]]:
    """(recording, TrackSummary) for every row of the tracks table."""
    for row in read_table(root, "tracks", recordings=recordings).to_pylist():
        yield row["recording"], TrackSummary(
            track_id=row["track_id"], camera=row["camera"], start_ns=row["start_ns"], stop_ns=row["stop_ns"],
            length=row["length"], label=row["label"], known=row["known"], score=row["score"],
            cluster_id=row["cluster_id"])
