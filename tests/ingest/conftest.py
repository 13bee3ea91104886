"""Fixtures of the ingest tests. ``builders.py`` / ``rosbuild.py`` (source trees and bags built in code) and
``tests/helpers_ts.py`` (the TypeScript reader) are registered as modules ``ingest_builders`` and
``helpers_ts``, since pytest's importlib mode puts no test folder on ``sys.path``."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _register(name: str, path: Path) -> None:
    if name in sys.modules:
        return
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)


_register("ingest_builders", HERE / "builders.py")
_register("rosbuild", HERE / "rosbuild.py")
if (HERE.parent / "helpers_ts.py").is_file():
    _register("helpers_ts", HERE.parent / "helpers_ts.py")
