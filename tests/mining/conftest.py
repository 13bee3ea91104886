"""Fixtures of the mining back-end tests. ``synth.py`` (hand-built scenes) is registered as module
``mining_synth`` and ``tests/helpers_ts.py`` as ``helpers_ts``, since pytest's importlib mode puts
no test folder on ``sys.path``."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _register(name: str, path: Path) -> None:
    if name in sys.modules:
        return
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)


_register("mining_synth", HERE / "synth.py")
if (HERE.parent / "helpers_ts.py").is_file():
    _register("helpers_ts", HERE.parent / "helpers_ts.py")
