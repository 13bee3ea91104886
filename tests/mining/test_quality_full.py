"""Quality regression at the sensor's full resolution, where the README's figures are measured:
one KITTI-like and one RobotCar tuning drive (``benchmarks/mining.py --per-kind`` renders the same
drives) must keep HOTA and the track recalls between the floor and the ceiling stored in
``quality_floors_full.json`` (measured value -/+ a stated margin). ``test_quality.py`` holds the
small drive (KITTI's 414 px size) the same way; at full size the front end runs other rules (the
glued split fires only on short-baseline rigs, far regions need the full focal length), so a change
can pass the small drive and still lose objects here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleetmine.core.check import validate
from fleetmine.mining import evaluate_tracking, mine_recording
from tests.mining.floors import assert_consistent, assert_within

FLOORS = json.loads((Path(__file__).with_name("quality_floors_full.json")).read_text())
FIGURES = ("HOTA", "recall_known_near", "recall_unknown_near", "recall_known_far")


def _figures(report) -> dict[str, float]:
    return {"HOTA": report.metrics["HOTA"], "recall_known_near": report.recall_of("known_near"),
            "recall_unknown_near": report.recall_of("unknown_near"), "recall_known_far": report.recall_of("known_far")}


@pytest.mark.parametrize("drive", FLOORS["drives"], ids=lambda d: f"{d['kind']}-s{d['seed']}")
def test_the_full_size_floor_file_is_consistent(drive: dict) -> None:
    """floor = measured - margin, ceiling = min(1, measured + margin); recall margins are one object."""
    assert drive["size"] == "full" and set(drive["figures"]) == set(FIGURES)
    for name, e in drive["figures"].items():
        assert_consistent(name, e, max_margin=0.25)  # one object of >= 4
        if "count" in e:
            assert e["margin"] == pytest.approx(round(1 / int(e["count"].split("/")[1]), 3), abs=1e-9), (name, e)


@pytest.mark.slow
@pytest.mark.parametrize("drive", FLOORS["drives"], ids=lambda d: f"{d['kind']}-s{d['seed']}")
def test_full_size_pipeline_quality(drive: dict, tmp_path: Path) -> None:
    from fleetmine.samples import GroundTruthSink, McapSink, feed, generate

    d = generate(kind=drive["kind"], frames=drive["frames"], seed=drive["seed"], size="full")
    mcap, gt = tmp_path / "drive.mcap", tmp_path / "gt"
    feed(d, [McapSink(d, mcap), GroundTruthSink(d, gt)])
    result = mine_recording(mcap, tmp_path / "mined")
    assert validate(result.sidecar) == []
    assert result.statistics.frames == drive["frames"]
    report = evaluate_tracking(result.sidecar, gt)
    assert_within(_figures(report), drive["figures"], report, "quality_floors_full.json")
