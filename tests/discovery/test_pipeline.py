"""embed / discover end to end on the tiny GT collection, the CLI, and the embedder checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from fleetmine.cli import app
from fleetmine.core.collection import read_table
from fleetmine.core.errors import DiscoveryError
from fleetmine.discovery.crops import CropConfig, load_track_crops
from fleetmine.discovery.embedders import DEFAULT_WEIGHTS, load_checkpoint, make_embedder, save_checkpoint
from fleetmine.discovery.network import build_network
from fleetmine.discovery.pipeline import DiscoverConfig, EmbedConfig, discover
from fleetmine.discovery.training import TrainConfig, from_collection, track_supervised, train

COLOUR = EmbedConfig(embedder="colour-histogram", crops=CropConfig(size=32, max_per_track=4))


def test_discover_writes_columns_summary_galleries_and_evaluation(tiny: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = discover(tiny, DiscoverConfig(embed=COLOUR, min_cluster_size=4, min_samples=4, reduce="none", selection="eom", out=out,
                                           ground_truth=True))
    tracks = read_table(tiny, "tracks")
    assert tracks["cluster_id"].null_count == 0 and tracks["outlier_score"].null_count == 0
    assert tracks["cluster_probability"].null_count == 0
    assert len(tracks["embedding"][0].as_py()) == 512
    summary = json.loads((out / "discovery.json").read_text())
    assert summary["fleetmine"] == "discovery" and summary["version"] == 1
    assert summary["tracks"] == len(tracks) and summary["clusters"] == result.clustering.n_clusters >= 1
    assert summary["noise"] + sum(summary["cluster_sizes"].values()) == summary["tracks"]
    assert set(summary["cluster_labels"]) == set(summary["cluster_sizes"])
    assert all((out / p).is_file() for p in summary["galleries"].values())
    assert (out / summary["evaluation_plot"]).is_file() and (out / "galleries" / "index.html").is_file()
    subsets = {(e["subset"], e["outlier_fraction"]) for e in summary["evaluation"]}
    assert ("all", 0.3) in subsets and ("unseen", 0.3) in subsets
    # a second run embeds nothing (the stored embeddings are used)
    again = discover(tiny, DiscoverConfig(embed=COLOUR, min_cluster_size=4, min_samples=4, reduce="none", selection="eom"))
    assert "embed" not in again.seconds and np.array_equal(again.clustering.labels, result.clustering.labels)


def test_cli_discover_and_gallery(tiny: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["embed", str(tiny), "--embedder", "colour-histogram", "--crop-size", "32"])
    assert res.exit_code == 0, res.output
    assert "embedded" in res.output and read_table(tiny, "tracks")["embedding"].null_count == 0
    res = runner.invoke(app, ["discover", str(tiny), "--min-size", "4", "--embedder", "colour-histogram",
                              "--crop-size", "32", "-o", str(tmp_path / "d"), "--reduce", "none",
                              "--selection", "eom"])
    assert res.exit_code == 0, res.output
    assert "clusters" in res.output and (tmp_path / "d" / "discovery.json").is_file()
    assert "Discovery" in (tmp_path / "d" / "report.html").read_text() and "report.html" in res.output
    res = runner.invoke(app, ["gallery", str(tiny), "-o", str(tmp_path / "g"), "--embedder", "colour-histogram",
                              "--crop-size", "32"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "g" / "galleries" / "overview.png").is_file()
    res = runner.invoke(app, ["discover", str(tmp_path / "nothing")])
    assert res.exit_code == 1 and "not a track collection" in res.output


def test_train_a_checkpoint_and_embed_with_it(tiny: Path, tmp_path: Path) -> None:
    crops = load_track_crops(tiny, CropConfig(size=32, max_per_track=4))
    data = from_collection(crops, classes=("car", "person", "van", "truck"))
    assert set(np.unique(data.labels)) <= set(range(len(data.names)))
    result = train(TrainConfig(out=tmp_path / "e.pt", input_size=32, p=4, k=4, iterations=6, warmup=3), data)
    assert result.iterations == 6 and all(np.isfinite(result.losses))
    embedder = make_embedder("triplet-small", result.checkpoint)
    emb = embedder.embed(crops.crops[:5])
    assert emb.shape == (5, 128) and np.isfinite(emb).all()
    ts = track_supervised(crops)
    assert ts.partners is not None and len(ts.partners) == len(ts.names)
    assert all(int(p_) != i for i, ps in enumerate(ts.partners) for p_ in ps)


def test_wrong_checkpoints_are_discovery_errors(tmp_path: Path) -> None:
    bad = save_checkpoint(tmp_path / "bad.pt", build_network("small", 64), backbone="small", dim=128, input_size=64,
                          mean=(0.5,) * 3, std=(0.25,) * 3, classes=())
    with pytest.raises(DiscoveryError, match="does not match its network"):
        load_checkpoint(bad)
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(DiscoveryError, match="not a fleetmine embedder checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(DiscoveryError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(DiscoveryError, match="unknown"):
        make_embedder("nope")


def test_packaged_default_embedder_and_baselines() -> None:
    assert DEFAULT_WEIGHTS.is_file() and DEFAULT_WEIGHTS.stat().st_size < 3_000_000
    crops = np.random.default_rng(0).integers(0, 255, (3, 64, 64, 3), dtype=np.uint8)
    for name, dim in (("triplet-small", 128), ("rcnn-feature", 128), ("colour-histogram", 512)):
        emb = make_embedder(name).embed(crops)
        assert emb.shape == (3, dim) and np.isfinite(emb).all()


def test_new_recordings_join_the_stored_clusters(tiny: Path, tmp_path: Path) -> None:
    import shutil

    first, second = sorted(p.name for p in (tiny / "tracks").iterdir())
    held = tmp_path / "held"
    for table in ("tracks", "observations"):
        shutil.move(tiny / table / second, held / table / second)
    base = discover(tiny, DiscoverConfig(embed=COLOUR, min_cluster_size=4, min_samples=4, reduce="none", selection="eom"))
    assert base.assigned_only is None and (tiny / ".discovery" / "clusterer.pkl").is_file()
    for table in ("tracks", "observations"):
        shutil.move(held / table / second, tiny / table / second)
    new_tracks = len(read_table(tiny, "tracks", recordings=[second.split("=", 1)[1]]))
    config = DiscoverConfig(embed=COLOUR, min_cluster_size=4, min_samples=4, reduce="none", selection="eom", recluster_share=1.0)
    streamed = discover(tiny, config)
    assert streamed.assigned_only == new_tracks and "cluster" not in streamed.seconds
    old = read_table(tiny, "tracks", recordings=[first.split("=", 1)[1]])["cluster_id"].to_pylist()
    assert old == base.clustering.labels.tolist()  # clustered tracks keep their clusters
    assert read_table(tiny, "tracks")["cluster_id"].null_count == 0
    # past the threshold (or on request) everything is clustered again
    again = discover(tiny, DiscoverConfig(embed=COLOUR, min_cluster_size=4, min_samples=4, reduce="none", selection="eom", recluster=True))
    assert again.assigned_only is None and "cluster" in again.seconds


def test_similar_and_export(tiny: Path, tmp_path: Path) -> None:
    from fleetmine.discovery.export import export_cluster
    from fleetmine.discovery.similar import nearest_tracks, update_index

    discover(tiny, DiscoverConfig(embed=COLOUR, min_cluster_size=4, min_samples=4, reduce="none", selection="eom"))
    tracks = read_table(tiny, "tracks")
    rec, tid = tracks["recording"][0].as_py(), tracks["track_id"][0].as_py()
    hits = nearest_tracks(tiny, tid, recording=rec, k=5)
    assert len(hits) == 5 and (hits[0].recording, hits[0].track_id) != (rec, tid)
    assert [h.similarity for h in hits] == sorted((h.similarity for h in hits), reverse=True)
    _, changed = update_index(tiny)
    assert changed == 0  # nothing new: the stored index is reused
    cid = max(set(tracks["cluster_id"].to_pylist()) - {-1})
    members = sum(1 for c in tracks["cluster_id"].to_pylist() if c == cid)
    coco = export_cluster(tiny, cid, tmp_path / "coco", fmt="coco")
    data = json.loads((tmp_path / "coco" / "annotations.json").read_text())
    assert coco.tracks == members and len(data["annotations"]) == coco.boxes > 0
    assert all((tmp_path / "coco" / im["file_name"]).is_file() for im in data["images"])
    from pycocotools.coco import COCO

    assert len(COCO(str(tmp_path / "coco" / "annotations.json")).getAnnIds()) == coco.boxes
    kitti = export_cluster(tiny, cid, tmp_path / "kitti", fmt="kitti")
    labels = sorted((tmp_path / "kitti" / "label_2").glob("*.txt"))
    assert len(labels) == kitti.images and sum(len(p.read_text().splitlines()) for p in labels) == kitti.boxes
    first_line = labels[0].read_text().splitlines()[0].split()
    assert first_line[0] == f"cluster_{cid}" and len(first_line) == 15
    with pytest.raises(FileExistsError):
        export_cluster(tiny, cid, tmp_path / "kitti", fmt="kitti")
    with pytest.raises(DiscoveryError, match="no cluster 999"):
        export_cluster(tiny, 999, tmp_path / "x")
