"""Discovery, adaptation and fleet sections from summaries and a ledger built here, and bad input."""

from __future__ import annotations

import json
import re
from html import unescape
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fleetmine.core.errors import ReportError
from fleetmine.report import build_report


def _cells(html: str, caption: str) -> list[list[str]]:
    start = html.index(f"<caption>{caption}")
    body = html[start: html.index("</table>", start)]
    return [[unescape(c) for c in re.findall(r"<td>(.*?)</td>", r, re.S)] for r in re.findall(r"<tr>(.*?)</tr>", body, re.S)
            if "<td>" in r]


def test_discovery_and_adaptation_sections(stage_writers, tmp_path: Path) -> None:
    disc_dir, adapt_dir = tmp_path / "discovered", tmp_path / "adapted"
    disc_dir.mkdir()
    adapt_dir.mkdir()
    stage_writers.discovery(disc_dir)
    stage_writers.adaptation(adapt_dir)
    result = build_report(tmp_path)
    assert {"discovery", "adaptation"} <= set(result.sections)
    html = result.path.read_text()
    sizes = _cells(html, "clusters by size")
    assert [r[:3] for r in sizes] == [["0", "50", "car"], ["1", "30", "pedestrian"], ["2", "20", "-"]]
    assert any("galleries/cluster_002.png" in m and "not found" in m for m in result.missing)
    section = html[html.index('id="galleries"'):html.index('id="adaptation"')]
    assert section.count("<img") == 2 and "cluster 0 · 50 tracks · mostly car" in section
    evaluation = _cells(html, "clustering quality")
    assert [r[2] for r in evaluation] == ["0.000", "0.100", "0.200"]
    ap = {r[0]: r for r in _cells(html, "AP per class")}
    assert ap["tracks_subselection"][3] == "0.400 → 0.600"  # car AP at steps 0 and 200
    assert "car: AP vs update steps" in html and "mAP: AP vs update steps" in html


def test_fleet_section_from_a_ledger_in_the_folder(stage_writers, tmp_path: Path) -> None:
    stage_writers.ledger(tmp_path)
    result = build_report(tmp_path)
    assert "fleet" in result.sections
    html = result.path.read_text()
    workers = {r[0]: r for r in _cells(html, "per-worker throughput")}
    assert workers["w1"][1:3] == ["host-a", "2"] and workers["w2"][2] == "1"
    failures = _cells(html, "failures")
    assert len(failures) == 1 and "truncated at byte 17" in failures[0][4]
    assert "3 done" in html and "1 failed" in html and "1 pending" in html
    assert "jobs by state over time" in html


def test_empty_folder_is_a_report_of_what_is_missing(tmp_path: Path) -> None:
    result = build_report(tmp_path)
    assert result.sections == ("overview",)
    assert any("mining output" in m for m in result.missing)
    assert "Missing here" in result.path.read_text()


def test_foreign_folder_is_a_one_line_error(tmp_path: Path) -> None:
    from fleetmine.cli import app

    (tmp_path / "notes.txt").write_text("not fleetmine's")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "x.json").write_text("{}")
    with pytest.raises(ReportError, match="holds nothing fleetmine wrote"):
        build_report(tmp_path)
    assert not (tmp_path / "report.html").exists()
    result = CliRunner().invoke(app, ["report", str(tmp_path)], env={"COLUMNS": "200"})
    assert result.exit_code == 1
    assert result.output.strip().count("\n") == 0 and result.output.startswith("error:")


def test_a_broken_summary_spoils_only_its_section(stage_writers, tmp_path: Path) -> None:
    (tmp_path / "discovery.json").write_text(json.dumps({"fleetmine": "discovery", "version": 1,
                                                         "cluster_sizes": {"0": "many"}}))
    stage_writers.adaptation(tmp_path)
    result = build_report(tmp_path)
    html = result.path.read_text()
    assert {"discovery", "adaptation"} <= set(result.sections)
    assert "could not be made" in html[html.index('id="discovery"'):html.index('id="adaptation"')]


def test_fleet_store_results_with_repeated_ids(stage_writers, mined_drive, tmp_path: Path) -> None:
    """A fleet folder: ledger + store/results/<sha>/mine-x/ folders that all name their recording
    ``recording``; each run gets its own sections (and its frames)."""
    import shutil

    stage_writers.ledger(tmp_path)
    for sha in ("aa11", "bb22"):
        res = tmp_path / "store" / "results" / sha / "mine-0.1.0"
        res.mkdir(parents=True)
        for suffix in (".tracks.mcap", ".mining.json"):
            shutil.copy(mined_drive.mined / f"drive{suffix}", res / f"recording{suffix}")
    (tmp_path / "store" / "logs").mkdir()
    shutil.copy(mined_drive.recording, tmp_path / "store" / "logs" / "recording.mcap")
    result = build_report(tmp_path)
    mining = [s for s in result.sections if s.startswith("mining-")]
    assert mining == ["mining-store-results-aa11-mine-0.1.0-recording", "mining-store-results-bb22-mine-0.1.0-recording"]
    assert "fleet" in result.sections
    html = result.path.read_text()
    assert html.count('data:image/jpeg;base64,') == 12  # the frames of both runs
