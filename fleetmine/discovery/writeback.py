"""Cluster columns into the collection's ``tracks`` table: every partition replaced, or none.

New partitions are written beside the old ones under temporary names; only when all of them
exist are they renamed over the old files (each rename atomic). Should a rename fail, the
partitions already replaced are restored from hard-link backups, so readers see either the old
columns everywhere or the new ones everywhere.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from fleetmine.core.collection import TRACK_SCHEMA
from fleetmine.core.errors import DiscoveryError

__all__ = ["TrackColumns", "write_track_columns"]


@dataclass(frozen=True, kw_only=True, eq=False)
class TrackColumns:
    """Per-track values keyed by (recording, track id); None columns are left as they are."""

    recordings: npt.NDArray[np.str_]
    track_ids: npt.NDArray[np.int64]
    cluster_id: npt.NDArray[np.int64] | None = None
    cluster_probability: npt.NDArray[np.float64] | None = None
    outlier_score: npt.NDArray[np.float64] | None = None
    embedding: npt.NDArray[np.float32] | None = None


def _new_table(table: pa.Table, recording: str, cols: TrackColumns, path: Path) -> pa.Table:
    sel = np.flatnonzero(cols.recordings == recording)
    lookup = {int(t): int(i) for t, i in zip(cols.track_ids[sel], sel, strict=True)}
    rows = [lookup.get(int(t), -1) for t in table["track_id"].to_numpy()]
    if -1 in rows:
        raise DiscoveryError(f"track {int(table['track_id'][rows.index(-1)].as_py())} of {str(path)!r} has no new "
                             "cluster values; the collection changed while it was clustered. Run discover again.")
    idx = np.asarray(rows, np.int64)
    for name in ("cluster_id", "cluster_probability", "outlier_score", "embedding"):
        values = getattr(cols, name)
        if values is None:
            continue
        field = TRACK_SCHEMA.field(name)
        if name == "embedding":
            arr = pa.array([None if np.isnan(v).any() else v.astype(np.float32).tolist() for v in values[idx]], field.type)
        else:
            arr = pa.array(values[idx], field.type)
        if name in table.column_names:
            table = table.set_column(table.column_names.index(name), field, arr)
        else:
            table = table.append_column(field, arr)
    return table


def write_track_columns(root: str | os.PathLike[str], cols: TrackColumns, *,
                        recordings: Sequence[str] | None = None) -> list[Path]:
    """Replace the cluster columns of every tracks partition of the collection at ``root``."""
    base = Path(root) / "tracks"
    parts = sorted(base.glob("recording=*/part-0.parquet"))
    if recordings is not None:
        parts = [p for p in parts if p.parent.name.split("=", 1)[1] in set(recordings)]
    if not parts:
        raise DiscoveryError(f"the collection {str(root)!r} has no tracks partitions to write to.")
    staged: list[tuple[Path, Path]] = []
    try:
        for part in parts:
            recording = part.parent.name.split("=", 1)[1]
            table = _new_table(pq.read_table(part), recording, cols, part)
            tmp = part.with_name(f".part-0.parquet.partial-{os.getpid()}")
            pq.write_table(table, tmp, compression="zstd")
            staged.append((tmp, part))
        _swap(staged)
    finally:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
    return parts


def _swap(staged: list[tuple[Path, Path]]) -> None:
    backups: list[tuple[Path, Path]] = []
    try:
        for tmp, final in staged:
            backup = final.with_name(f".part-0.parquet.backup-{os.getpid()}")
            backup.unlink(missing_ok=True)
            os.link(final, backup)
            backups.append((backup, final))
            os.replace(tmp, final)
    except BaseException:
        for backup, final in backups:
            os.replace(backup, final)
        raise
    finally:
        for backup, _ in backups:
            backup.unlink(missing_ok=True)
