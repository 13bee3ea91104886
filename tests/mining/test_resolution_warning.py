"""``fleetmine mine`` and ``fleetmine demo`` say when a recording's images are too small to mine well."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleetmine.mining.cli import resolution_warning
from fleetmine.samples import generate, write_mcap


@pytest.mark.parametrize(("kind", "size", "warned"), [("kitti", "small", "414x125"), ("kitti", "full", None),
                                                      ("rgbd", "small", "320x240"), ("rgbd", "full", None)])
def test_resolution_warning(tmp_path: Path, kind: str, size: str, warned: str | None) -> None:
    mcap = write_mcap(generate(kind=kind, frames=1, seed=0, size=size), tmp_path / "d.mcap")
    warning = resolution_warning(mcap)
    if warned is None:
        assert warning is None
    else:
        assert warning is not None and warned in warning and "full" in warning


def test_mine_prints_the_warning(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from fleetmine.cli import app

    mcap = write_mcap(generate(kind="kitti", frames=3, seed=0, size="small"), tmp_path / "d.mcap")
    result = CliRunner().invoke(app, ["mine", str(mcap), "-o", str(tmp_path / "out"), "--no-report"],
                                env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    assert "warning:" in result.output and "414x125" in result.output
