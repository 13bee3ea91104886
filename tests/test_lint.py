"""The code passes ``ruff check`` with the project's rules (``[tool.ruff]`` in pyproject.toml:
pyflakes and pycodestyle at 160 columns): unused imports, undefined names, shadowed loop
variables and the like fail the suite, not a later review."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ("fleetmine", "tests", "benchmarks", "tools")


def _ruff(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ruff", *args], cwd=cwd, capture_output=True, text=True, timeout=300, check=False)


def test_the_code_passes_ruff() -> None:
    result = _ruff("check", "--no-cache", "--output-format", "concise", *CHECKED)
    assert result.returncode == 0, f"ruff check found problems:\n{result.stdout}{result.stderr}"


def test_ruff_uses_the_project_rules_and_reports_a_finding(tmp_path: Path) -> None:
    """The check above is not vacuous: with the project's settings ruff reports an unused import
    and a line over 160 columns in a file, and passes the same file cleaned."""
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\nX = '" + "x" * 170 + "'\n")
    result = _ruff("check", "--no-cache", "--output-format", "concise", "--config", str(ROOT / "pyproject.toml"), str(bad))
    assert result.returncode == 1
    assert "F401" in result.stdout and "E501" in result.stdout
    bad.write_text("X = 'x'\n")
    assert _ruff("check", "--no-cache", "--config", str(ROOT / "pyproject.toml"), str(bad)).returncode == 0
