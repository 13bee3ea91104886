"""``fleetmine layout``: the Foxglove layout's panels and topics, checked against the files."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from fleetmine.core.mcapio import RecordingReader
from fleetmine.report.layout import PANEL_TYPES, check_layout, layout_topics, write_layout


def _topics(*paths: Path) -> dict[str, str]:
    topics: dict[str, str] = {}
    for path in paths:
        with RecordingReader(path) as reader:
            topics.update(reader.topics())
    return topics


def test_layout_names_only_topics_of_the_files(mined_drive, tmp_path: Path) -> None:
    from fleetmine.cli import app

    out = tmp_path / "layout.json"
    result = CliRunner().invoke(app, ["layout", str(mined_drive.recording), "-o", str(out)], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    layout = json.loads(out.read_text())
    sidecar = mined_drive.mined / "drive.tracks.mcap"
    topics = _topics(mined_drive.recording, sidecar)
    assert check_layout(layout, topics) == []
    assert {pid.split("!")[0] for pid in layout["configById"]} == PANEL_TYPES
    with RecordingReader(mined_drive.recording) as reader:
        cameras = reader.cameras()
    images = {cfg["imageMode"]["imageTopic"]: cfg["imageMode"] for pid, cfg in layout["configById"].items()
              if pid.startswith("Image!")}
    assert sorted(images) == sorted(f"/{cam}/image" for cam in cameras)
    assert images["/cam_left/image"]["annotations"] == {"/cam_left/tracks": {"visible": True}}
    scene = layout["configById"]["3D!scene"]
    assert {"/tracks/scene", "/tf"} <= set(scene["topics"]) and scene["followTf"] == "cam_left"
    assert layout["configById"]["Plot!tracks"]["paths"][0]["value"] == "/cam_left/tracks.texts.@length"
    assert layout_topics(layout) <= set(topics)


def test_check_layout_finds_problems(mined_drive, tmp_path: Path) -> None:
    result = write_layout(mined_drive.recording, tmp_path / "layout.json")
    layout = json.loads(result.path.read_text())
    topics = _topics(mined_drive.recording)  # without the sidecar the tracks topics do not exist
    problems = check_layout(layout, topics)
    assert any("'/cam_left/tracks'" in p for p in problems) and any("'/tracks/scene'" in p for p in problems)
    layout["configById"]["Table!x"] = {}
    layout["layout"] = "Image!cam0"
    problems = check_layout(layout, _topics(mined_drive.recording, result.sidecar))
    assert any("'Table!x'" in p for p in problems) and any("not placed" in p for p in problems)


def test_layout_without_sidecar_has_no_track_panels(mined_drive, tmp_path: Path) -> None:
    import shutil

    lone = tmp_path / "lone.mcap"
    shutil.copy(mined_drive.recording, lone)
    result = write_layout(lone, tmp_path / "layout.json")
    assert result.sidecar is None
    layout = json.loads(result.path.read_text())
    assert not any(pid.startswith("Plot!") for pid in layout["configById"])
    assert check_layout(layout, _topics(lone)) == []
