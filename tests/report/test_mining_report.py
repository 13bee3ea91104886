"""The report of a mining output: sections, Table 1, timings, frames, evaluation, self-containment."""

from __future__ import annotations

import json
import re
import shutil
from html import unescape
from pathlib import Path

import pytest

from fleetmine.core.collection import read_table
from fleetmine.report import build_report
from fleetmine.report.render import REPORT_NAME


def _table_after(html: str, caption: str) -> list[list[str]]:
    """Rows (cells as text) of the table whose caption starts with ``caption``."""
    start = html.index(f"<caption>{caption}")
    body = html[start: html.index("</table>", start)]
    return [[unescape(cell) for cell in re.findall(r"<td>(.*?)</td>", row)] for row in re.findall(r"<tr>(.*?)</tr>", body, re.S)
            if "<td>" in row]


def test_mine_cli_wrote_summary_and_report(mined_drive) -> None:
    summary = json.loads((mined_drive.mined / "drive.mining.json").read_text())
    stats = read_table(mined_drive.mined / "collection", "statistics").to_pylist()[0]
    assert summary["fleetmine"] == "mining" and summary["version"] == 1
    assert summary["statistics"] == {k: stats[k] for k in summary["statistics"]}
    assert summary["seconds"]["total"] > 0 and summary["sensors"]["egomotion"] in {"tf", "gps", "vo", "none"}
    report = mined_drive.mined / "drive.report.html"
    assert report.is_file()
    assert f"report     {report}" in mined_drive.mine_output.replace("\n", " ").replace("  ", " ") or \
        str(report) in mined_drive.mine_output.replace("\n", "")
    assert "% of mining's" in mined_drive.mine_output


def test_report_of_the_demo_layout(mined_drive, tmp_path: Path) -> None:
    result = build_report(mined_drive.root, tmp_path / "r.html")
    assert result.sections == ("overview", "recording-drive", "mining-drive", "evaluation-drive")
    html = result.path.read_text()
    stats = read_table(mined_drive.mined / "collection", "statistics").to_pylist()[0]
    row = _table_after(html, "mining statistics")[0]
    assert row[:7] == [str(stats[k]) for k in ("frames", "proposals", "tracklets", "selected", "tracks", "known",
                                               "unknown")]
    stages = [r[0] for r in _table_after(html, "time per stage")]
    assert {"tracklets", "selection", "merging", "writeback", "total"} <= set(stages)
    metrics = dict((r[0], r[1]) for r in _table_after(html, "tracking metrics"))
    assert {"HOTA", "OWTA", "DetRe", "IDF1"} <= set(metrics)
    assert 0.0 <= float(metrics["HOTA"]) <= 1.0
    assert len(re.findall(r'<img src="data:image/jpeg;base64,', html)) == 6  # the frame strip
    assert "frame 0 " in html or "frame " in html
    # self-contained: every image inline, nothing fetched from anywhere
    assert not re.search(r'(src|href)="(?!data:|#)', html)
    assert "http://" not in html and "https://" not in html


def test_evaluation_matches_the_mining_stage(mined_drive, tmp_path: Path) -> None:
    from fleetmine.mining import evaluate_tracking

    expected = evaluate_tracking(mined_drive.mined / "drive.tracks.mcap", mined_drive.ground_truth)
    html = build_report(mined_drive.root, tmp_path / "r.html").path.read_text()
    metrics = dict((r[0], r[1]) for r in _table_after(html, "tracking metrics"))
    assert metrics["HOTA"] == f"{expected.metrics['HOTA']:.3f}"
    recall = {r[0]: (int(r[1]), int(r[2])) for r in _table_after(html, "track recall (IoU")}
    assert recall == expected.recall
    bands = _table_after(html, "track recall by distance band")
    assert [b[0] for b in bands] == ["0-10 m", "10-20 m", "20-30 m", "30-45 m", ">= 45 m"]
    eligible = sum(int(b[1].split("/")[1]) for b in bands if b[1] != "-")
    assert eligible >= 1


def test_partial_folder_reports_what_is_there_and_missing(mined_drive, tmp_path: Path) -> None:
    """Only the sidecar: tracks come from it, the missing summary and collection are named."""
    folder = tmp_path / "partial"
    folder.mkdir()
    shutil.copy(mined_drive.mined / "drive.tracks.mcap", folder)
    result = build_report(folder)
    assert result.path == folder / REPORT_NAME
    assert "mining-drive" in result.sections and "evaluation-drive" not in result.sections
    assert any("drive.mining.json" in m for m in result.missing)
    html = result.path.read_text()
    assert "tracks read from" in html and ">sidecar<" in html
    assert "Missing here" in html


def test_one_recording_of_many(mined_drive, tmp_path: Path) -> None:
    folder = tmp_path / "two"
    shutil.copytree(mined_drive.mined, folder)
    for suffix in (".tracks.mcap", ".mining.json"):
        shutil.copy(folder / f"drive{suffix}", folder / f"other{suffix}")
    both = build_report(folder, tmp_path / "both.html")
    assert {"mining-drive", "mining-other"} <= set(both.sections)
    one = build_report(folder, tmp_path / "one.html", recording="other")
    assert "mining-other" in one.sections and "mining-drive" not in one.sections


@pytest.mark.parametrize("frames", [0, 2])
def test_frame_count(mined_drive, tmp_path: Path, frames: int) -> None:
    html = build_report(mined_drive.mined, tmp_path / "r.html", frames=frames).path.read_text()
    assert len(re.findall(r'data:image/jpeg;base64,', html)) == frames


@pytest.mark.slow
def test_demo_ends_with_the_report(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fleetmine.cli import app

    out = tmp_path / "demo"
    result = CliRunner().invoke(app, ["demo", "-o", str(out), "--frames", "8", "--seed", "2", "--size", "small"], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    last = [line for line in result.output.splitlines() if line.strip()][-1]
    assert last.startswith("report ") and str(out / "report.html") in last and "% of mining's" in last
    html = (out / "report.html").read_text()
    for section in ("overview", "recording-drive", "mining-drive", "evaluation-drive"):
        assert f'id="{section}"' in html
    assert (out / "layout.json").is_file() and (out / "mined" / "drive.mining.json").is_file()
    assert "…" not in result.output


def test_collection_alone(mined_drive, tmp_path: Path) -> None:
    """A bare collection folder: the mining section from its tables, Table 1 from its statistics."""
    folder = tmp_path / "collection"
    shutil.copytree(mined_drive.mined / "collection", folder)
    result = build_report(folder)
    assert result.sections == ("overview", "mining-drive")
    stats = read_table(folder, "statistics").to_pylist()[0]
    row = _table_after(result.path.read_text(), "mining statistics")[0]
    assert row[4] == str(stats["tracks"]) and row[0] == str(stats["frames"])


def test_ground_truth_of_another_drive_is_not_used(mined_drive, tmp_path: Path) -> None:
    folder = mined_drive.copy(tmp_path / "copy").root
    stamps = folder / "ground_truth" / "timestamps.txt"
    stamps.write_text(stamps.read_text() + "1780315299000000000\n")  # one frame more than the recording
    result = build_report(folder)
    html = result.path.read_text()
    section = html[html.index('id="evaluation-drive"'):]
    assert "belongs to another drive" in section and "tracking metrics" not in section
