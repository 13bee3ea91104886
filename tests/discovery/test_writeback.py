"""Cluster columns are written to every tracks partition, or to none."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import fleetmine.discovery.writeback as wb
from fleetmine.core.collection import read_table
from fleetmine.core.errors import DiscoveryError
from fleetmine.discovery.writeback import TrackColumns, write_track_columns


def _columns(root: Path, cid: int) -> TrackColumns:
    t = read_table(root, "tracks")
    n = len(t)
    return TrackColumns(recordings=np.asarray(t["recording"].to_pylist()), track_ids=t["track_id"].to_numpy(),
                        cluster_id=np.full(n, cid), cluster_probability=np.linspace(0, 1, n),
                        outlier_score=np.linspace(1, 0, n), embedding=np.ones((n, 4), np.float32) * cid)


def test_columns_land_in_the_tracks_table(tiny: Path) -> None:
    write_track_columns(tiny, _columns(tiny, 3))
    t = read_table(tiny, "tracks")
    assert set(t["cluster_id"].to_pylist()) == {3}
    assert t["cluster_probability"].to_pylist()[-1] == pytest.approx(1.0)
    assert t["embedding"].to_pylist()[0] == [3.0] * 4
    assert len(read_table(tiny, "observations")) > 0  # other tables untouched


def test_a_failing_rename_leaves_every_partition_as_it_was(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_track_columns(tiny, _columns(tiny, 1))
    real = os.replace
    calls = {"n": 0}

    def flaky(src, dst):
        calls["n"] += 1
        if calls["n"] == 2 and ".partial-" in str(src):  # the second partition's rename fails
            raise OSError("disk full")
        return real(src, dst)

    monkeypatch.setattr(wb.os, "replace", flaky)
    with pytest.raises(OSError, match="disk full"):
        write_track_columns(tiny, _columns(tiny, 2))
    monkeypatch.setattr(wb.os, "replace", real)
    assert set(read_table(tiny, "tracks")["cluster_id"].to_pylist()) == {1}
    leftovers = [p for p in (tiny / "tracks").rglob("*") if p.is_file() and p.name != "part-0.parquet"]
    assert leftovers == []


def test_a_track_without_values_is_refused_before_anything_is_written(tiny: Path) -> None:
    cols = _columns(tiny, 5)
    short = TrackColumns(recordings=cols.recordings[1:], track_ids=cols.track_ids[1:], cluster_id=cols.cluster_id[1:])
    with pytest.raises(DiscoveryError, match="has no new cluster values"):
        write_track_columns(tiny, short)
    assert set(read_table(tiny, "tracks")["cluster_id"].to_pylist()) == {None}
