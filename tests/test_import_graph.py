"""The import DAG of DESIGN.md 1: core imports no stage (and no torch/zenoh/rosbags); a stage
imports only core and *earlier* stages; samples imports only core. ``report`` comes last (it reads
every stage's outputs); a stage's ``cli.py`` may also import ``fleetmine.report``, so that
``fleetmine mine`` (or discover, adapt) can write the report of what it just wrote.

The product does not depend on its test bed: no stage imports ``fleetmine.samples`` (the synthetic
world) except in its ``cli.py``, which may wire it in (``discover --synthetic``); training and
experiments take the world as an argument. Within a package, modules import each other without
cycles (a registry imports its plugins lazily; shared helpers live in a third module)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fleetmine"
ORDER = ["core", "samples", "ingest", "mining", "discovery", "adaptation", "fleet", "report"]
CLI_MAY_IMPORT = {"report", "samples"}
TEST_BED = "samples"  # below every stage in ORDER, but only their cli.py may import it
HEAVY = {"torch", "torchvision", "zenoh", "rosbags"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _allowed(stage: str) -> set[str]:
    if stage == "core":
        return {"core"}
    if stage == "samples":
        return {"core", "samples"}
    return set(ORDER[: ORDER.index(stage) + 1]) - {TEST_BED}


def _violations(stage_dir: Path, stage: str) -> list[str]:
    found = []
    for path in stage_dir.rglob("*.py"):
        for name in _imports(path):
            parts = name.split(".")
            if parts[0] == "fleetmine" and len(parts) > 1 and parts[1] in ORDER and parts[1] not in _allowed(stage):
                if path.name == "cli.py" and parts[1] in CLI_MAY_IMPORT:
                    continue
                found.append(f"{path} imports {name}")
            if stage == "core" and parts[0] in HEAVY:
                found.append(f"{path} imports {name}")
    return found


@pytest.mark.parametrize("stage", ORDER)
def test_stage_imports_only_earlier_stages(stage: str) -> None:
    stage_dir = PACKAGE / stage
    if not stage_dir.is_dir():
        pytest.skip(f"stage {stage} not present")
    assert _violations(stage_dir, stage) == []


def test_checker_catches_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "core"
    bad.mkdir()
    (bad / "x.py").write_text("import torch\nfrom fleetmine.mining import pipeline\n")
    found = _violations(bad, "core")
    assert len(found) == 2


def test_core_import_loads_no_heavy_module() -> None:
    import subprocess
    import sys

    code = ("import sys, fleetmine.core, fleetmine.core.check, fleetmine.core.collection;"
            "print(','.join(sorted(m for m in %r if m in sys.modules)))" % sorted(HEAVY))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_cli_exception_is_only_for_cli_modules(tmp_path: Path) -> None:
    stage = tmp_path / "mining"
    stage.mkdir()
    (stage / "cli.py").write_text("from fleetmine.report import build_report\n")
    (stage / "pipeline.py").write_text("from fleetmine.report import build_report\n")
    assert _violations(stage, "mining") == [f"{stage / 'pipeline.py'} imports fleetmine.report"]


@pytest.mark.parametrize("stage", ["ingest", "mining", "discovery", "adaptation", "fleet"])
def test_stages_do_not_import_the_test_bed(tmp_path: Path, stage: str) -> None:
    """Not at module level, not inside a function; a stage's cli.py may wire the synthetic world in."""
    folder = tmp_path / stage
    folder.mkdir()
    (folder / "cli.py").write_text("from fleetmine.samples import WORLD\n")
    (folder / "train.py").write_text("def f():\n    from fleetmine.samples.drive import generate\n")
    (folder / "gt.py").write_text("import fleetmine.samples\n")
    assert sorted(_violations(folder, stage)) == [f"{folder / 'gt.py'} imports fleetmine.samples",
                                                  f"{folder / 'train.py'} imports fleetmine.samples.drive"]


def test_report_import_loads_no_heavy_module() -> None:
    """fleetmine.report reads outputs: importing it loads neither torch nor the plotting stack."""
    import subprocess
    import sys

    heavy = sorted(HEAVY | {"matplotlib", "jinja2", "trackeval"})
    code = ("import sys, fleetmine.report, fleetmine.report.cli;"
            "print(','.join(sorted(m for m in %r if m in sys.modules)))" % heavy)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


# -- no import cycles within a package ------------------------------------------------------------
def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_import_nodes(tree: ast.AST):  # -> Iterator[ast.Import | ast.ImportFrom]
    """Import statements anywhere (lazy ones in functions included), except under ``if TYPE_CHECKING:``
    (annotations only: never executed, so no cycle at run time)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def _module_graph(root: Path) -> dict[str, set[str]]:
    """module -> the modules of the same tree it imports (``from pkg import sub`` counts as pkg.sub)."""
    paths = {_module_name(p, root): p for p in root.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        targets: set[str] = set()
        for node in _runtime_import_nodes(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names if a.name in paths)
            elif node.module and node.level == 0:
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    if sub in paths:
                        targets.add(sub)
                    elif node.module in paths:
                        targets.add(node.module)
        graph[name] = targets - {name}
    return graph


def _package_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components (> 1 module) among the modules of each package (Tarjan)."""
    def package(module: str) -> str:
        return ".".join(module.split(".")[:2])

    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if package(w) != package(v):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(cycles)


def test_no_import_cycles_within_a_package() -> None:
    assert _package_cycles(_module_graph(PACKAGE)) == []


def test_cycle_finder_sees_lazy_imports_and_ignores_type_checking_ones(tmp_path: Path) -> None:
    root = tmp_path / "fleetmine"
    (root / "mining").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "mining" / "__init__.py").write_text("")
    (root / "mining" / "registry.py").write_text("def make():\n    from fleetmine.mining import plugin\n")
    (root / "mining" / "plugin.py").write_text("from fleetmine.mining.registry import make\n")
    (root / "mining" / "typed.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from fleetmine.mining.user import X\n")
    (root / "mining" / "user.py").write_text("import fleetmine.mining.typed\n")
    (root / "mining" / "other.py").write_text("from fleetmine.core import errors\n")
    graph = _module_graph(root)
    assert graph["fleetmine.mining.registry"] == {"fleetmine.mining.plugin"}
    assert graph["fleetmine.mining.typed"] == set()
    assert _package_cycles(graph) == [["fleetmine.mining.plugin", "fleetmine.mining.registry"]]
