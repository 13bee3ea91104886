"""New-category head: fresh cluster outputs, other layers kept; cluster-labelled mined samples."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleetmine.adaptation.categories import cluster_labeller, with_new_categories
from fleetmine.adaptation.model import build_detector, load_detector, save_detector
from fleetmine.core.errors import AdaptationError


def test_new_head_keeps_every_other_layer_and_the_known_rows(tmp_path: Path) -> None:
    import torch

    base = build_detector(seed=0)
    before = {k: v.clone() for k, v in base.model.state_dict().items()}
    det = with_new_categories(base, [3, 7], keep_known=True)
    assert det.classes == ("car", "pedestrian", "cyclist", "cluster_3", "cluster_7")
    after = det.model.state_dict()
    for k, v in before.items():
        if "box_predictor" not in k:
            assert torch.equal(v, after[k]), k
    w = after["roi_heads.box_predictor.cls_score.weight"]
    assert w.shape[0] == 6 and torch.equal(w[:4], before["roi_heads.box_predictor.cls_score.weight"])
    back = load_detector(save_detector(det, tmp_path / "new.pt"))
    assert back.classes == det.classes
    only = with_new_categories(build_detector(seed=0), [0])
    assert only.classes == ("cluster_0",)
    with pytest.raises(AdaptationError, match="distinct and >= 0"):
        with_new_categories(build_detector(seed=0), [-1, 2])


def test_cluster_labels_come_from_the_tracks_table(mined_drive, tmp_path: Path) -> None:
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from fleetmine.adaptation.mined import mined_samples

    coll = tmp_path / "collection"
    shutil.copytree(mined_drive.collection, coll)
    part = next((coll / "tracks").glob("recording=*/part-0.parquet"))
    table = pq.read_table(part)
    ids = table.column("track_id").to_pylist()
    clusters = [(i % 2) if i % 3 else -1 for i in ids]  # stand-in for discovery: ids -> 0/1, every third noise
    pq.write_table(table.set_column(table.schema.get_field_index("cluster_id"), "cluster_id",
                                    pa.array(clusters, pa.int32())), part)
    samples = mined_samples(mined_drive.recording, coll, labeller=cluster_labeller())
    names = {c for s in samples for c in s.classes}
    assert names and names <= {"cluster_0", "cluster_1"}


def test_named_clusters_share_outputs_and_parse() -> None:
    from fleetmine.adaptation.categories import parse_cluster_names
    from fleetmine.adaptation.mined import MinedBox
    from fleetmine.adaptation.regions import TrackBox

    names = parse_cluster_names(["3=traffic_cone", "7 = traffic_cone", "4=potted_tree", "9"])
    assert names == {3: "traffic_cone", 7: "traffic_cone", 4: "potted_tree", 9: "cluster_9"}
    det = with_new_categories(build_detector(seed=0), sorted(names), names=names)
    assert det.classes == ("traffic_cone", "potted_tree", "cluster_9")  # first-id order, one output per name
    assert det.model.roi_heads.box_predictor.cls_score.out_features == 4
    label = cluster_labeller(names={7: "traffic_cone"})
    box = lambda cid, known=False, observed=True, cls="unknown": MinedBox(  # noqa: E731
        track=TrackBox(track_id=1, label=cls, box=(0, 0, 5, 5), position=None), known=known, observed=observed,
        cluster_id=cid)
    assert label(box(7)) == "traffic_cone" and label(box(3)) is None and label(box(-1)) is None
    assert label(box(7, observed=False)) is None  # a predicted box is no positive
    assert cluster_labeller(names={7: "traffic_cone"}, keep_known=True)(box(7, known=True, cls="car")) == "car"
    for bad in (["3=a", "3=b"], ["-2=a"], ["x=a"], ["3="]):
        with pytest.raises(AdaptationError):
            parse_cluster_names(bad)
