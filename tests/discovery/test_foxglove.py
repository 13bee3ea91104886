"""The clusters beside the recording in Foxglove: the ``<recording>.clusters.mcap`` sidecars."""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from fleetmine.core import contract as c
from fleetmine.core.collection import read_table
from fleetmine.core.errors import DiscoveryError
from fleetmine.discovery.crops import CropConfig
from fleetmine.discovery.foxglove import NOISE_RGB, cluster_color, write_cluster_sidecars
from fleetmine.discovery.pipeline import DiscoverConfig, EmbedConfig, discover

COLOUR = EmbedConfig(embedder="colour-histogram", crops=CropConfig(size=32, max_per_track=4))


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.mcap"))}


def _read(path: Path) -> tuple[dict[str, str], list[dict], Counter, dict[str, int]]:
    """(metadata, TrackCluster messages, (text, time) of every box label, channel -> schema)."""
    clusters, labels, schemas = [], Counter(), {}
    with path.open("rb") as fh:
        reader = make_reader(fh)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        decoder = DecoderFactory()
        for schema, channel, message in reader.iter_messages():
            schemas[channel.topic] = schema.name
            if channel.topic == c.CLUSTERS_SUMMARY:
                clusters.append(json.loads(message.data))
            else:
                decoded = decoder.decoder_for(channel.message_encoding, schema)(message.data)
                for text in decoded.texts:
                    labels[(text.text, message.log_time)] += 1
    return metadata["fleetmine.discovery"], clusters, labels, schemas


def test_discover_writes_one_cluster_sidecar_per_recording(tiny: Path, tmp_path: Path) -> None:
    before = _digest(tiny.parent)
    assert before
    out = tmp_path / "out"
    discover(tiny, DiscoverConfig(embed=COLOUR, min_cluster_size=4, min_samples=4, reduce="none", selection="eom",
                                  out=out, galleries=False))
    summary = json.loads((out / "discovery.json").read_text())
    tracks = read_table(tiny, "tracks").to_pylist()
    recordings = sorted({t["recording"] for t in tracks})
    assert sorted(summary["foxglove"]) == recordings
    assert _digest(tiny.parent) == before  # the recordings themselves are not rewritten
    observations = read_table(tiny, "observations").to_pylist()
    for recording in recordings:
        meta, clusters, labels, schemas = _read(out / summary["foxglove"][recording])
        mine = {t["track_id"]: t for t in tracks if t["recording"] == recording}
        assert meta["recording"] == recording and int(meta["tracks"]) == len(mine)
        # one TrackCluster per track, at its first frame, with the collection's cluster columns
        assert sorted(m["track_id"] for m in clusters) == sorted(mine)
        for m in clusters:
            t = mine[m["track_id"]]
            assert m["cluster_id"] == t["cluster_id"] and m["start_ns"] == t["start_ns"]
            assert m["cluster_probability"] == pytest.approx(t["cluster_probability"], abs=1e-4)
        # every observed box carries its track's cluster, at the box's time, on the contract's topics
        expected = Counter()
        for o in observations:
            if o["recording"] == recording and o["observed"]:
                cid = mine[o["track_id"]]["cluster_id"]
                name = "noise" if cid < 0 else f"c{cid}"
                expected[(f"{name} #{o['track_id']}", o["timestamp_ns"])] += 1
        assert labels == expected and sum(expected.values()) > 0
        for topic, schema in schemas.items():
            assert schema in c.allowed_schemas(topic), (topic, schema)
        assert any(t.endswith("/clusters") and c.camera_of(t) for t in schemas)


def test_cluster_colours_are_stable_distinct_and_grey_for_noise() -> None:
    assert cluster_color(-1) == NOISE_RGB
    assert cluster_color(3) == cluster_color(3)
    assert len({cluster_color(i) for i in range(12)}) == 12


def test_an_unclustered_collection_is_refused(tiny: Path, tmp_path: Path) -> None:
    with pytest.raises(DiscoveryError, match="no cluster columns"):
        write_cluster_sidecars(tiny, tmp_path / "fox")
    assert not list((tmp_path).glob("fox/*.mcap"))


def test_the_layout_shows_the_clusters_on_the_image_panel(tiny: Path, tmp_path: Path) -> None:
    from fleetmine.report.layout import write_layout

    out = tmp_path / "out"
    discover(tiny, DiscoverConfig(embed=COLOUR, min_cluster_size=4, min_samples=4, reduce="none", selection="eom",
                                  out=out, galleries=False))
    recording, sidecar = next(iter(json.loads((out / "discovery.json").read_text())["foxglove"].items()))
    result = write_layout(tiny.parent / f"{recording}.mcap", tmp_path / "layout.json", clusters=out / sidecar)
    layout = json.loads(result.path.read_text())
    annotations = {t for cfg in layout["configById"].values()
                   for t in cfg.get("imageMode", {}).get("annotations", {})}
    assert any(t.endswith("/clusters") for t in annotations)
    with pytest.raises(FileNotFoundError, match="cluster sidecar"):
        write_layout(tiny.parent / f"{recording}.mcap", tmp_path / "l2.json", clusters=tmp_path / "missing.clusters.mcap")
