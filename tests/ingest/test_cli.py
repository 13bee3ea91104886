"""``fleetmine ingest``: auto-detection, format subcommands, summary table, exit codes."""

from __future__ import annotations

from pathlib import Path

import typer
from ingest_builders import write_kitti
from typer.testing import CliRunner

from fleetmine.ingest.cli import register


def _app() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def _root() -> None:
        pass

    register(app)
    return app


def test_auto_detects_and_prints_summary(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=2)
    out = tmp_path / "d.mcap"
    result = CliRunner().invoke(_app(), ["ingest", str(tree.drive), "-o", str(out), "--vehicle", "car-1"])
    assert result.exit_code == 0, result.output
    assert "detected format: kitti" in result.output
    assert "/cam_left/image" in result.output and "MB/s" in result.output
    assert out.is_file()


def test_named_format_strict_failure_exits_1_without_output(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=3, blank=(1,))
    out = tmp_path / "d.mcap"
    result = CliRunner().invoke(_app(), ["ingest", "kitti", str(tree.drive), "-o", str(out), "--strict", "--no-lidar"])
    assert result.exit_code == 1
    assert "error:" in result.output and "line 2 is blank" in " ".join(result.output.split())
    assert not out.exists()


def test_unknown_input_and_existing_output(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    result = CliRunner().invoke(_app(), ["ingest", str(tmp_path / "empty")])
    assert result.exit_code == 1 and "not a recording fleetmine recognises" in " ".join(result.output.split())
    tree = write_kitti(tmp_path / "raw", frames=1)
    (tmp_path / "x.mcap").write_bytes(b"")
    result = CliRunner().invoke(_app(), ["ingest", "kitti", str(tree.drive), "-o", str(tmp_path / "x.mcap")])
    assert result.exit_code == 1 and "--overwrite" in result.output


def test_help_lists_every_format() -> None:
    result = CliRunner().invoke(_app(), ["ingest", "--help"])
    assert result.exit_code == 0
    for name in ("kitti", "robotcar", "rosbag", "euroc"):
        assert name in result.output
