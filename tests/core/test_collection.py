"""The Parquet track collection: round trip, replacement, and readability without fleetmine."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleetmine.core.collection import RecordingStatistics, iter_observations, iter_tracks, read_table, write_recording
from fleetmine.core.errors import ContractError
from fleetmine.core.tracks import TrackObservation, TrackSummary


def _obs(track_id: int, t: int, label: str = "car") -> TrackObservation:
    return TrackObservation(track_id=track_id, camera="cam_left", timestamp_ns=t, box=(1.0, 2.0, 30.0, 40.0), score=0.75,
                            mask_rle={"size": [375, 1242], "counts": "a1b2"}, position=(1.5, 1.0, 12.0),
                            extent=(1.8, 1.5, 4.2), class_posterior={label: 0.75, "unknown": 0.25}, label=label,
                            known=label != "unknown")


def _write(root: Path, recording: str, n_tracks: int) -> None:
    obs = [_obs(k, 1000 + f) for k in range(1, n_tracks + 1) for f in range(3)]
    tracks = [TrackSummary(track_id=k, camera="cam_left", start_ns=1000, stop_ns=1003, length=3, label="car", known=True,
                           score=0.75) for k in range(1, n_tracks + 1)]
    stats = RecordingStatistics(frames=3, proposals=40, tracklets=9, selected=6, tracks=n_tracks, known=n_tracks, unknown=0)
    write_recording(root, recording, observations=obs, tracks=tracks, statistics=stats,
                    track_extras={1: {"cluster_id": 4, "outlier_score": 0.1, "embedding": [0.5] * 8}})


def test_round_trip(tmp_path: Path) -> None:
    _write(tmp_path, "drive_a", 2)
    rows = list(iter_observations(tmp_path))
    assert len(rows) == 6 and rows[0][0] == "drive_a"
    assert rows[0][1] == TrackObservation(**{
        "track_id": 1, "camera": "cam_left", "timestamp_ns": 1000, "box": (1.0, 2.0, 30.0, 40.0), "score": 0.75,
        "mask_rle": {"size": [375, 1242], "counts": "a1b2"}, "position": (1.5, 1.0, 12.0), "extent": pytest.approx((1.8, 1.5, 4.2)),
        "class_posterior": {"car": 0.75, "unknown": 0.25}, "label": "car", "known": True})
    tracks = dict((t.track_id, t) for _, t in iter_tracks(tmp_path))
    assert tracks[1].cluster_id == 4 and tracks[2].cluster_id is None
    assert read_table(tmp_path, "statistics").to_pylist() == [
        {"recording": "drive_a", "frames": 3, "proposals": 40, "tracklets": 9, "selected": 6, "tracks": 2, "known": 2, "unknown": 0}]


def test_rewrite_replaces_a_partition_and_keeps_others(tmp_path: Path) -> None:
    _write(tmp_path, "drive_a", 2)
    _write(tmp_path, "drive_b", 1)
    _write(tmp_path, "drive_a", 3)
    table = read_table(tmp_path, "tracks")
    assert sorted(table.column("recording").to_pylist()) == ["drive_a"] * 3 + ["drive_b"]
    assert read_table(tmp_path, "observations", recordings=["drive_b"]).num_rows == 3
    assert not list(tmp_path.rglob("*.partial-*"))


def test_readable_by_pandas_and_duckdb_without_fleetmine(tmp_path: Path) -> None:
    import duckdb
    import pandas as pd

    _write(tmp_path, "drive_a", 2)
    _write(tmp_path, "drive_b", 1)
    frame = pd.read_parquet(tmp_path / "observations")
    assert len(frame) == 9 and set(frame["recording"].astype(str)) == {"drive_a", "drive_b"}
    glob = str(tmp_path / "tracks" / "*" / "*.parquet")
    n = duckdb.sql(f"select count(*) from read_parquet('{glob}', hive_partitioning=true) where recording = 'drive_a'").fetchall()
    assert n == [(2,)]


def test_bad_recording_id_and_table(tmp_path: Path) -> None:
    with pytest.raises(ContractError, match="may only hold"):
        write_recording(tmp_path, "../evil", observations=[], tracks=[])
    with pytest.raises(ContractError, match="no table"):
        read_table(tmp_path, "nope")
    assert read_table(tmp_path, "tracks").num_rows == 0
