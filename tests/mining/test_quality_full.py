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
        assert 0 < e["margin"] <= 0.25, (name, e)  # one object of >= 4
        assert e["floor"] == pytest.approx(round(e["measured"] - e["margin"], 3), abs=1e-9), (name, e)
        assert e["ceiling"] == pytest.approx(min(1.0, round(e["measured"] + e["margin"], 3)), abs=1e-9), (name, e)
        if "count" in e:
            hits, total = (int(v) for v in e["count"].split("/"))
            assert e["measured"] == pytest.approx(hits / total, abs=5e-4), (name, e)
            assert e["margin"] == pytest.approx(round(1 / total, 3), abs=1e-9), (name, e)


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
    figures = _figures(report)
    entries = drive["figures"]
    low = {k: (round(figures[k], 3), e["floor"]) for k, e in entries.items() if not figures[k] >= e["floor"]}
    assert not low, f"figures below their floor (now, floor): {low}\n{report}"
    high = {k: (round(figures[k], 3), e["ceiling"]) for k, e in entries.items() if not figures[k] <= e["ceiling"]}
    assert not high, (f"figures above their ceiling (now, ceiling): {high}; if the pipeline improved, re-measure "
                      f"and raise the entries in quality_floors_full.json, else the evaluation inflates\n{report}")
