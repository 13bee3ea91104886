"""Mined samples from a real mined MCAP + collection, and the CLI end to end on it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fleetmine.core.errors import AdaptationError


def test_mined_samples_carry_tracks_and_regions(mined_drive) -> None:
    from fleetmine.adaptation.mined import mined_samples, track_boxes

    samples = mined_samples(mined_drive.recording, mined_drive.collection)
    assert len(samples) == 6
    boxes = track_boxes(mined_drive.collection, "drive")
    rows = sum(len(v) for v in boxes.values())
    for s in samples:
        assert s.mined and s.neg_mask.shape == s.image.shape[:2] == s.far_mask.shape
        assert 0.05 < s.neg_mask.mean() < 0.95
        assert set(s.classes) <= {"car", "pedestrian", "cyclist"}
    # every mined box of a frame is either a positive or an ignore box
    assert sum(len(s.boxes) + len(s.ignore_boxes) for s in samples) == rows


def test_mined_samples_bad_input(mined_drive, tmp_path: Path) -> None:
    from fleetmine.adaptation.mined import mined_samples

    with pytest.raises(AdaptationError, match="holds no observations"):
        mined_samples(mined_drive.recording, tmp_path)
    with pytest.raises(AdaptationError, match="has no recording 'other'"):
        mined_samples(mined_drive.recording, mined_drive.collection, recording_id="other")
    with pytest.raises(FileNotFoundError):
        mined_samples(tmp_path / "none.mcap", mined_drive.collection)


def _app():
    from fleetmine.cli import app

    return app


def test_cli_adapt_eval_and_detect(mined_drive, tmp_path: Path) -> None:
    from fleetmine.core.mcapio import RecordingReader

    runner = CliRunner()
    spec = f"{mined_drive.recording}:{mined_drive.gt_dir}"
    out = tmp_path / "run"
    res = runner.invoke(_app(), ["adapt", "--mined", str(mined_drive.recording), "--collection",
                                 str(mined_drive.collection), "--eval", spec, "--steps", "3", "--eval-every", "0",
                                 "--threads", "1", "-o", str(out)])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "adaptation.json").read_text())
    assert summary["fleetmine"] == "adaptation" and summary["version"] == 1
    assert summary["classes"] == ["car", "pedestrian", "cyclist"]
    curve = summary["setups"]["tracks_subselection"]["curve"]
    assert [p["step"] for p in curve] == [0, 3] and set(curve[0]["ap"]) == {"car", "pedestrian", "cyclist"}
    assert (out / summary["plot"]).stat().st_size > 1000 and (out / "detector.pt").is_file()
    report = (out / "report.html").read_text()  # adapt writes the run's report beside its outputs
    assert "tracks_subselection" in report and "report.html" in res.output

    res = runner.invoke(_app(), ["eval", "detection", spec, "--weights", str(out / "detector.pt"),
                                 "--json", str(tmp_path / "e.json")])
    assert res.exit_code == 0, res.output
    figures = json.loads((tmp_path / "e.json").read_text())
    assert figures["images"] == 6 and set(figures["kitti_r40"]["car"]) == {"easy", "moderate", "hard"}

    sidecar = tmp_path / "det.mcap"
    res = runner.invoke(_app(), ["detect", str(mined_drive.recording), "--weights", str(out / "detector.pt"),
                                 "--threshold", "0.0", "-o", str(sidecar)])
    assert res.exit_code == 0, res.output
    with RecordingReader(sidecar) as reader:
        assert reader.topics() == {"/cam_left/detections": "foxglove.ImageAnnotations"}
        msgs = [m.decode() for m in reader.messages()]
    assert len(msgs) == 6 and sum(len(m.points) for m in msgs) > 0
    assert all(len(p.points) == 4 for m in msgs for p in m.points)


def test_cli_errors_are_clear(mined_drive, tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(_app(), ["adapt", "-o", str(tmp_path / "x")])
    assert res.exit_code == 1 and "training set is empty" in " ".join(res.output.split())
    (tmp_path / "bad.pt").write_bytes(b"junk")
    res = runner.invoke(_app(), ["detect", str(mined_drive.recording), "--weights", str(tmp_path / "bad.pt")])
    assert res.exit_code == 1 and "does not load" in " ".join(res.output.split())
    res = runner.invoke(_app(), ["adapt", "--mined", str(mined_drive.recording), "-o", str(tmp_path / "y")])
    assert res.exit_code == 1 and "collection" in res.output
