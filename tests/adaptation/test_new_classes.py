"""New-category detectors from discovered clusters, end to end on a tiny seeded case: a synthetic
track collection, ``fleetmine.discovery.discover``, ``fleetmine adapt --new-classes-from``."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fleetmine.core.errors import AdaptationError


@dataclass(frozen=True)
class Discovered:
    discovery: Path
    collection: Path
    cluster: int
    label: str
    eval_spec: str


@pytest.fixture(scope="module")
def discovered(tmp_path_factory: pytest.TempPathFactory) -> Discovered:
    import torch

    from fleetmine.discovery.pipeline import DiscoverConfig, discover
    from fleetmine.samples.collection import SyntheticCollectionConfig, make_gt_collection
    from fleetmine.samples import GroundTruthSink, McapSink, feed, generate

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("newclass")
    collection = make_gt_collection(root / "drives", SyntheticCollectionConfig(seeds=(51,), frames=12, frame_stride=2))
    discover(collection, DiscoverConfig(min_cluster_size=3, min_samples=3, reduce="none", out=root / "discovery",
                                        ground_truth=True, galleries=False))
    summary = json.loads((root / "discovery" / "discovery.json").read_text())
    labels = {int(k): v["label"] for k, v in summary["cluster_labels"].items() if int(k) >= 0}
    assert labels, "the tiny collection gave no cluster"
    cluster = max(labels, key=lambda k: summary["cluster_sizes"][str(k)])
    drive = generate(kind="kitti", frames=4, seed=71, size="small")
    rec, gt = root / "held_out.mcap", root / "held_out_gt"
    feed(drive, [McapSink(drive, rec), GroundTruthSink(drive, gt)])
    return Discovered(discovery=root / "discovery", collection=collection, cluster=cluster, label=labels[cluster],
                      eval_spec=f"{rec}:{gt}")


def _app():
    from fleetmine.cli import app

    return app


def test_adapt_new_classes_from_a_discovery_folder(discovered: Discovered, tmp_path: Path) -> None:
    from fleetmine.adaptation.model import load_detector

    out = tmp_path / "new"
    res = CliRunner().invoke(_app(), [
        "adapt", "--new-classes-from", str(discovered.discovery), "--cluster", f"{discovered.cluster}={discovered.label}",
        "--weights", str(_source(tmp_path)), "--eval", discovered.eval_spec, "--steps", "4", "--eval-every", "0",
        "--threads", "1", "-o", str(out)])
    assert res.exit_code == 0, res.output
    detector = load_detector(out / "detector.pt")
    assert detector.categories == ("__background__", discovered.label)  # a fresh head with the new class only
    summary = json.loads((out / "adaptation.json").read_text())
    setup = summary["setups"]["new_categories"]
    assert [p["step"] for p in setup["curve"]] == [0, 4] and set(setup["curve"][0]["ap"]) == {discovered.label}
    trained = summary["training"]["sets"][0]
    assert trained["mined"] and trained["positives"][discovered.label] > 0
    assert set(trained["positives"]) == {discovered.label}


def test_new_classes_bad_input(discovered: Discovered, tmp_path: Path) -> None:
    from fleetmine.adaptation.adapt import AdaptConfig, adapt

    runner = CliRunner()
    res = runner.invoke(_app(), ["adapt", "--new-classes-from", str(discovered.discovery), "-o", str(tmp_path / "a")])
    assert res.exit_code == 1 and "--cluster" in res.output
    res = runner.invoke(_app(), ["adapt", "--new-classes-from", str(discovered.discovery), "--cluster", "x=cone",
                                 "-o", str(tmp_path / "b")])
    assert res.exit_code == 1 and "is not ID=NAME" in " ".join(res.output.split())
    res = runner.invoke(_app(), ["adapt", "--new-classes-from", str(tmp_path), "--cluster", "1=cone", "-o",
                                 str(tmp_path / "c")])
    assert res.exit_code == 1 and "discovery summary" in " ".join(res.output.split())
    with pytest.raises(AdaptationError, match="have no observed track box"):
        adapt(AdaptConfig(out=tmp_path / "d", discovery=discovered.discovery, new_classes={999: "cone"}))


def _source(tmp_path: Path) -> Path:
    from fleetmine.adaptation.model import build_detector, save_detector

    return save_detector(build_detector(seed=0), tmp_path / "source.pt")
