"""Read MCAP files with a second, independent implementation: the TypeScript ``@mcap/core`` reader.

    from helpers_ts import decode_with_ts, summary_with_ts, node_available
    messages = decode_with_ts(path, ["/cam_left/image", "/cam_left/calibration"])
    messages[0]["message"]["data"]   # {"$bytes": n, "head": "8950...", "sha256": "..."}

Runs ``node tests/js/decode_mcap.mjs FILE [TOPIC...]``; the first call runs ``npm ci`` in
``tests/js`` when ``node_modules`` is missing (once, under a file lock, so pytest-xdist workers do
not race). Load this module by path (``importlib.util.spec_from_file_location``) or put ``tests/``
on ``sys.path``: pytest's importlib mode does not.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["JS_DIR", "decode_with_ts", "ensure_node_modules", "node_available", "summary_with_ts"]

JS_DIR = Path(__file__).resolve().parent / "js"
_SCRIPT = JS_DIR / "decode_mcap.mjs"


def node_available() -> bool:
    """True if ``node`` and ``npm`` are on PATH."""
    return shutil.which("node") is not None and shutil.which("npm") is not None


def ensure_node_modules(timeout_s: float = 300) -> None:
    """Run ``npm ci`` in tests/js once if its node_modules is missing."""
    if (JS_DIR / "node_modules" / "@mcap" / "core").is_dir():
        return
    with open(JS_DIR / ".npm-ci.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (JS_DIR / "node_modules" / "@mcap" / "core").is_dir():
            return
        subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=JS_DIR, check=True,
                       timeout=timeout_s, env={**os.environ, "npm_config_update_notifier": "false"})


def _run(path: str | os.PathLike[str], topics: Sequence[str]) -> list[dict[str, Any]]:
    ensure_node_modules()
    proc = subprocess.run(["node", str(_SCRIPT), str(path), *topics], capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise RuntimeError(f"the TypeScript MCAP reader failed on {str(path)!r}: {proc.stderr.strip()}")
    return [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]


def decode_with_ts(path: str | os.PathLike[str], topics: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Messages of ``topics`` (all if empty) decoded by @mcap/core + protobufjs, in log-time order.

    Each is ``{"topic", "schema", "encoding", "logTime", "publishTime", "message"}`` with times as
    decimal strings (ns) and byte fields summarised as ``{"$bytes", "head", "sha256"}``.
    """
    return [row for row in _run(path, topics) if row.get("kind") == "message"]


def summary_with_ts(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The file summary as the TypeScript reader sees it (channels, counts, attachments, metadata)."""
    rows = _run(path, ["/__no_such_topic__"])
    return next(row for row in rows if row.get("kind") == "summary")
