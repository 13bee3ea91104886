"""Streaming: peak memory does not grow with the drive length (measured in a fresh process)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from ingest_builders import write_kitti

_CHILD = r"""
import json, re, sys
from pathlib import Path
from fleetmine.ingest import ingest_path
summary = ingest_path(sys.argv[1], sys.argv[2])
hwm = int(re.search(r"VmHWM:\s+(\d+) kB", Path("/proc/self/status").read_text()).group(1))
print(json.dumps({"images": summary.frames["/cam_left/image"], "hwm_kb": hwm}))
"""


def _peak_kb(drive: Path, out: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(drive), str(out)], capture_output=True, text=True,
                          check=True, timeout=300)
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").is_file() or not re.search(
    "VmHWM", Path("/proc/self/status").read_text()), reason="needs Linux /proc VmHWM")
def test_peak_rss_is_flat_in_drive_length(tmp_path: Path) -> None:
    # ~150 kB noise PNGs: the long drive holds ~130 MB of images, as much as the whole process
    short = write_kitti(tmp_path / "short", frames=40, size=(256, 192), oxts=False, velodyne=False)
    long = write_kitti(tmp_path / "long", frames=400, size=(256, 192), oxts=False, velodyne=False)
    a = _peak_kb(short.drive, tmp_path / "short.mcap")
    b = _peak_kb(long.drive, tmp_path / "long.mcap")
    assert (a["images"], b["images"]) == (40, 400)
    assert b["hwm_kb"] <= 1.5 * a["hwm_kb"], (a, b)
