"""Quality regression: a small seeded synthetic drive must keep its tracking figures between the
floor and the ceiling stored in ``quality_floors.json`` (measured value -/+ a stated margin, all
three recorded there). A figure under its floor is a regression; one over its ceiling is either an
improvement (re-measure, raise the entry) or an evaluation that inflates. Two runs: the back end on
oracle observations (perfect proposals from the GT masks), and the whole pipeline (front end +
back end) on the drive's MCAP."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleetmine.core.check import validate
from fleetmine.mining import evaluate_tracking, mine_frames, mine_recording
from fleetmine.mining.oracle import oracle_from_ground_truth
from tests.mining.floors import assert_consistent, assert_within

FLOORS = json.loads((Path(__file__).with_name("quality_floors.json")).read_text())
DRIVE = FLOORS["drive"]


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from fleetmine.samples import GroundTruthSink, McapSink, feed, generate

    root = tmp_path_factory.mktemp("quality")
    d = generate(kind=DRIVE["kind"], frames=DRIVE["frames"], seed=DRIVE["seed"], size=DRIVE["size"])
    feed(d, [McapSink(d, root / "drive.mcap"), GroundTruthSink(d, root / "gt")])
    return root / "drive.mcap", root / "gt"


def _check(report, entries: dict[str, dict[str, float]]) -> None:
    figures = {"HOTA": report.metrics["HOTA"], "AssA": report.metrics["AssA"],
               "recall_known_near": report.recall_of("known_near"), "recall_unknown_near": report.recall_of("unknown_near")}
    assert_within(figures, entries, report, "quality_floors.json")


@pytest.mark.parametrize("run", ["oracle", "pipeline"])
def test_the_floor_file_is_consistent(run: str) -> None:
    """floor = measured - margin, ceiling = min(1, measured + margin), margins positive and small."""
    entries = FLOORS[run]
    assert set(entries) == {"HOTA", "AssA", "recall_known_near", "recall_unknown_near"}
    for name, e in entries.items():
        assert_consistent(name, e, max_margin=0.2)


def test_oracle_back_end_quality(drive: tuple[Path, Path], tmp_path: Path) -> None:
    from fleetmine.core.mcapio import RecordingReader
    from fleetmine.samples import KNOWN_CLASSES

    mcap, gt = drive
    with RecordingReader(mcap) as reader:
        rig = reader.stereo_rig()
    stream = oracle_from_ground_truth(gt, rig.left, baseline=rig.baseline)
    result = mine_frames(stream, tmp_path, recording="oracle", source="oracle", classes=list(KNOWN_CLASSES))
    _check(evaluate_tracking(result.sidecar, gt), FLOORS["oracle"])
    assert result.statistics.known > 0 and result.statistics.unknown > 0


def test_pipeline_quality(drive: tuple[Path, Path], tmp_path: Path) -> None:
    mcap, gt = drive
    result = mine_recording(mcap, tmp_path)
    assert validate(result.sidecar) == []
    assert result.statistics.frames == DRIVE["frames"]
    _check(evaluate_tracking(result.sidecar, gt), FLOORS["pipeline"])
