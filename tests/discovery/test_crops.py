"""Crops through the core reader: only the frames with boxes are decoded, the cache is reused,
and bad input (missing recordings, boxes outside the image, empty collections) is refused."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import fleetmine.discovery.crops as crops_module
from fleetmine.core.collection import read_table
from fleetmine.core.errors import DiscoveryError
from fleetmine.discovery.crops import CropConfig, load_track_crops


def _count_decodes(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = crops_module.decode_image

    def counting(message):
        calls.append(message.log_time_ns)
        return real(message)

    monkeypatch.setattr(crops_module, "decode_image", counting)
    return calls


def test_crops_of_every_track_decoding_only_frames_with_boxes(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _count_decodes(monkeypatch)
    tc = load_track_crops(tiny, CropConfig(size=64, max_per_track=3))
    tracks = read_table(tiny, "tracks")
    assert len(tc) == len(tracks) > 10
    assert tc.crops.shape[1:] == (64, 64, 3) and tc.crops.dtype == np.uint8
    counts = np.bincount(tc.owner, minlength=len(tc))
    assert counts.min() >= 1 and counts.max() <= 3
    assert tc.crops.reshape(len(tc.crops), -1).std(1).min() > 0  # real image content, not blank
    # every decoded image carries a selected box, each frame of each recording decoded once
    per_recording = set(zip(tc.recordings[tc.owner].tolist(), tc.timestamps_ns.tolist(), strict=True))
    assert sorted(calls) == sorted(t for _, t in per_recording)


def test_a_frame_without_boxes_is_not_decoded(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    first, *others = sorted(p.parent.name for p in (tiny / "tracks").glob("recording=*/part-0.parquet"))
    for name in others:  # keep one recording
        for table in ("tracks", "observations"):
            shutil.rmtree(tiny / table / name)
    part = tiny / "observations" / first / "part-0.parquet"
    table = pq.read_table(part)
    ts, tids = table["timestamp_ns"].to_numpy(), table["track_id"].to_numpy()
    per_track = {t: int((tids == t).sum()) for t in set(tids.tolist())}
    # a frame all of whose tracks have other frames too: drop its rows
    frame = next(t for t in sorted(set(ts.tolist())) if all(per_track[k] > 1 for k in tids[ts == t].tolist()))
    pq.write_table(table.filter(pa.array(ts != frame)), part)
    calls = _count_decodes(monkeypatch)
    load_track_crops(tiny, CropConfig(size=32, max_per_track=100, cache=False))
    assert frame not in calls
    assert sorted(calls) == sorted(set(ts.tolist()) - {frame})


def test_the_cache_is_reused_and_128_is_the_default(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    first = load_track_crops(tiny, CropConfig(max_per_track=2))
    assert first.crops.shape[1] == 128
    assert list((tiny / ".cache" / "crops").glob("*.npz"))
    calls = _count_decodes(monkeypatch)
    again = load_track_crops(tiny, CropConfig(max_per_track=2))
    assert calls == [] and np.array_equal(first.crops, again.crops)


def test_missing_recording_is_a_discovery_error(tiny: Path) -> None:
    for mcap in tiny.parent.glob("*.mcap"):
        mcap.rename(tiny.parent / f"moved-{mcap.name}")
    with pytest.raises(DiscoveryError, match="was not found"):
        load_track_crops(tiny, CropConfig(size=64))


def test_recordings_found_through_search_folders(tiny: Path, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    for mcap in tiny.parent.glob("*.mcap"):
        shutil.move(mcap, elsewhere / mcap.name)
    tc = load_track_crops(tiny, CropConfig(size=32, max_per_track=1, search=(elsewhere,)))
    assert len(tc.crops) == len(tc)


def test_box_outside_the_image_is_refused(tiny: Path) -> None:
    part = sorted((tiny / "observations").glob("recording=*/part-0.parquet"))[0]
    table = pq.read_table(part)
    x1 = table["x1"].to_numpy().copy()
    x2 = table["x2"].to_numpy().copy()
    x1[0], x2[0] = 5000.0, 5050.0
    table = table.set_column(table.column_names.index("x1"), "x1", [x1.astype(np.float32)])
    table = table.set_column(table.column_names.index("x2"), "x2", [x2.astype(np.float32)])
    pq.write_table(table, part)
    with pytest.raises(DiscoveryError, match="outside its"):
        load_track_crops(tiny, CropConfig(size=32, max_per_track=100, cache=False))


def test_empty_collection_and_non_collection(tmp_path: Path) -> None:
    with pytest.raises(DiscoveryError, match="not a track collection"):
        load_track_crops(tmp_path)
    (tmp_path / "tracks").mkdir()
    with pytest.raises(DiscoveryError, match="has no tracks"):
        load_track_crops(tmp_path)
