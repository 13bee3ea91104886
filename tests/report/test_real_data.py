"""The report and the layout of a real recording: EuRoC MH_01 stereo (../shared/data/real, skipped
when absent), ingested and mined here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleetmine.report import build_report, write_layout
from fleetmine.report.layout import check_layout

pytestmark = [pytest.mark.realdata, pytest.mark.slow]


def test_report_and_layout_of_real_euroc_stereo(real_data: Path, tmp_path: Path) -> None:
    from fleetmine.core.mcapio import RecordingReader
    from fleetmine.ingest import ingest_path
    from fleetmine.mining import mine_recording

    mcap = tmp_path / "euroc.mcap"
    ingest_path(real_data / "euroc_mh01_stereo", mcap)
    mined = mine_recording(mcap, tmp_path / "mined")
    result = build_report(tmp_path)
    assert result.sections[:3] == ("overview", "recording-euroc", "mining-euroc")
    html = result.path.read_text()
    assert html.count("data:image/jpeg;base64,") == 6
    assert "euroc: " in html and "stereo: cam_left + cam_right" in html
    assert f"<td>{mined.statistics.proposals}</td>" in html
    layout = json.loads(write_layout(mcap, tmp_path / "layout.json", sidecar=mined.sidecar).path.read_text())
    topics: set[str] = set()
    for path in (mcap, mined.sidecar):
        with RecordingReader(path) as reader:
            topics |= set(reader.topics())
    assert check_layout(layout, topics) == []
    assert "Image!cam0" in layout["configById"] and "3D!scene" in layout["configById"]
