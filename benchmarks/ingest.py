"""Ingest throughput benchmark: KITTI Raw -> unified MCAP vs copying the files, vs kitti2mcap.

    .venv/bin/python benchmarks/ingest.py [--frames 300] [--unique 20] [--runs 5] [--workdir DIR]
                                          [--no-kitti2mcap] [--kitti2mcap PATH]

1. Builds a seeded full-size (1242x375) KITTI Raw stereo drive with ``fleetmine.samples``:
   ``--unique`` frames are rendered and written as a ``--frames``-frame drive (image_00..03 + oxts,
   frame i uses rendered frame i mod unique, timestamps at 10 Hz), so the benchmark stays fast;
   ``--unique 300`` renders every frame (about 3 minutes). Empty-ish ``velodyne_points`` (one
   point per scan) are written only because kitti2mcap counts frames by them; both converters
   run without lidar.
2. Works in /dev/shm when it has room (RAM: both timings measure software, not disk writeback),
   reads the tree once, then ``--runs`` (RUNS = 5) times, alternating: ``shutil.copytree`` of the
   drive, ``ingest_path`` in a fresh subprocess (its own wall time, a second drive in the same
   process, and peak RSS from VmHWM), and ``kitti2mcap`` (PyPI; found on PATH, at ``--kitti2mcap``,
   or installed into a venv under /tmp) on the same drive with all four cameras.
3. Peak RSS of ingesting a 100- and a 1,000-frame small drive (memory must stay flat).

Every timing printed is the median of the same ``--runs`` runs (each run's values are listed);
kitti2mcap is compared by process wall time with our process wall time, both medians. Targets:
ingest <= 1.25x copy time, >= 3x faster than kitti2mcap, RSS(1000) <= 1.5x RSS(100).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fleetmine.core.time import format_iso_ns, parse_iso_ns
from fleetmine.samples import generate, write_kitti_raw

REPO = Path(__file__).resolve().parents[1]

DATE = "2011_09_26"
RUNS = 5  # runs per timing; every figure printed is the median of these (README: "medians of 5 runs")
K2M_VENV = Path(tempfile.gettempdir()) / "fleetmine-kitti2mcap-venv"
# Peak RSS from VmHWM: getrusage's ru_maxrss survives execve, so a child would report the
# benchmark process's own peak.
_CHILD = r"""
import json, re, sys, time
from pathlib import Path
from fleetmine.ingest import ingest_path
t = time.perf_counter()
s = ingest_path(sys.argv[1], sys.argv[2], lidar=False)
dt = time.perf_counter() - t
hwm = int(re.search(r"VmHWM:\s+(\d+) kB", Path("/proc/self/status").read_text()).group(1))
warm = None
if len(sys.argv) > 3:  # a second drive in the same process: a worker's steady state (imports done)
    Path(sys.argv[2]).unlink()
    t = time.perf_counter()
    ingest_path(sys.argv[1], sys.argv[2], lidar=False)
    warm = time.perf_counter() - t
print(json.dumps({"seconds": dt, "warm_seconds": warm, "bytes": s.bytes, "messages": sum(s.frames.values()),
                  "images": sum(n for k, n in s.frames.items() if k.endswith("/image")), "rss_mb": hwm / 1024}))
"""


def build_drive(base: Path, *, frames: int, unique: int, size: str, seed: int = 0) -> Path:
    """A ``frames``-frame KITTI drive made of ``unique`` rendered frames (see module docstring)."""
    rendered = write_kitti_raw(generate(kind="kitti", frames=unique, seed=seed, size=size), base / "rendered")
    drive = base / DATE / f"{DATE}_drive_0001_sync"
    for calib in rendered.parent.glob("calib_*.txt"):
        (base / DATE).mkdir(parents=True, exist_ok=True)
        shutil.copy(calib, base / DATE / calib.name)
    for folder in ("image_00", "image_01", "image_02", "image_03", "oxts"):
        src = rendered / folder
        if not src.is_dir():
            continue
        (drive / folder / "data").mkdir(parents=True)
        lines = (src / "timestamps.txt").read_text().splitlines()
        suffix = ".txt" if folder == "oxts" else ".png"
        t0 = parse_iso_ns(lines[0])
        period = parse_iso_ns(lines[1]) - t0 if len(lines) > 1 else 100_000_000
        blobs = [(src / "data" / f"{i:010d}{suffix}").read_bytes() for i in range(unique)]
        for i in range(frames):
            (drive / folder / "data" / f"{i:010d}{suffix}").write_bytes(blobs[i % unique])
        (drive / folder / "timestamps.txt").write_text("".join(format_iso_ns(t0 + i * period) + "\n" for i in range(frames)))
        if (src / "dataformat.txt").is_file():
            shutil.copy(src / "dataformat.txt", drive / folder / "dataformat.txt")
    velo = drive / "velodyne_points"
    (velo / "data").mkdir(parents=True)
    for i in range(frames):
        (velo / "data" / f"{i:010d}.bin").write_bytes(b"\0" * 16)
    for name in ("timestamps.txt", "timestamps_start.txt", "timestamps_end.txt"):
        shutil.copy(drive / "image_00" / "timestamps.txt", velo / name)
    shutil.rmtree(base / "rendered")
    return drive


def _tree_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _warm(path: Path) -> None:
    for p in path.rglob("*"):
        if p.is_file():
            p.read_bytes()


def time_copy(drive: Path, work: Path) -> float:
    dst = work / "copy"
    shutil.rmtree(dst, ignore_errors=True)
    t = time.perf_counter()
    shutil.copytree(drive, dst)
    dt = time.perf_counter() - t
    shutil.rmtree(dst)
    return dt


def run_ingest(drive: Path, out: Path, *, warm: bool = False) -> dict:
    out.unlink(missing_ok=True)
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(drive), str(out), *(["warm"] if warm else [])],
                          capture_output=True, text=True, cwd=REPO, check=True)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["process_seconds"] = time.perf_counter() - t
    out.unlink()
    return result


def find_kitti2mcap(explicit: str | None, install: bool) -> Path | None:
    for candidate in (explicit, shutil.which("kitti2mcap"), str(K2M_VENV / "bin" / "kitti2mcap")):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    if not install:
        return None
    print(f"installing kitti2mcap into {K2M_VENV} ...", flush=True)
    try:
        subprocess.run([sys.executable, "-m", "venv", str(K2M_VENV)], check=True, capture_output=True)
        subprocess.run([str(K2M_VENV / "bin" / "pip"), "install", "-q", "kitti2mcap"], check=True,
                       capture_output=True, timeout=600)
    except (subprocess.SubprocessError, OSError) as err:
        print(f"kitti2mcap not installable: {err}")
        return None
    return K2M_VENV / "bin" / "kitti2mcap"


def run_kitti2mcap(exe: Path, base: Path, out: Path) -> tuple[float, int]:
    out.unlink(missing_ok=True)
    t = time.perf_counter()
    subprocess.run([str(exe), "--date", DATE, "--drive", "0001", "--kitti-dir", str(base), "--output", str(out),
                    "--cameras", "0,1,2,3", "--no-lidar"], check=True, capture_output=True)
    dt = time.perf_counter() - t
    size = out.stat().st_size
    out.unlink()
    return dt, size


def rss_flatness(work: Path) -> tuple[float, float]:
    """Peak RSS (MB) ingesting a 100- and a 1,000-frame small-size drive."""
    peaks = []
    for frames in (100, 1000):
        base = work / f"rss{frames}"
        drive = build_drive(base, frames=frames, unique=10, size="small")
        peaks.append(run_ingest(drive, work / f"rss{frames}.mcap")["rss_mb"])
        shutil.rmtree(base)
    return peaks[0], peaks[1]


def _scratch_root() -> str | None:
    """RAM-backed /dev/shm when it has room (no disk writeback noise in either timing), else TMPDIR."""
    shm = Path("/dev/shm")
    if shm.is_dir() and shutil.disk_usage(shm).free > 6e9:
        return str(shm)
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--unique", type=int, default=20, help="rendered frames the drive is made of")
    ap.add_argument("--runs", type=int, default=RUNS, help="runs per timing (medians are printed)")
    ap.add_argument("--workdir", type=Path, default=None,
                    help="scratch folder (default: a temp dir under /dev/shm if it has 6 GB free, removed after)")
    ap.add_argument("--no-kitti2mcap", action="store_true")
    ap.add_argument("--kitti2mcap", default=None, help="path of the kitti2mcap executable")
    ap.add_argument("--no-install", action="store_true", help="do not pip-install kitti2mcap into a /tmp venv")
    args = ap.parse_args()

    work = args.workdir or Path(tempfile.mkdtemp(prefix="fleetmine-bench-", dir=_scratch_root()))
    work.mkdir(parents=True, exist_ok=True)
    try:
        t = time.perf_counter()
        drive = build_drive(work / "kitti", frames=args.frames, unique=args.unique, size="full")
        total = _tree_bytes(drive)
        print(f"drive: {args.frames} frames ({args.unique} rendered), 4 cameras 1242x375 + oxts, "
              f"{total / 1e6:.0f} MB, built in {time.perf_counter() - t:.1f} s")
        _warm(drive)
        exe = None
        if not args.no_kitti2mcap:
            exe = find_kitti2mcap(args.kitti2mcap, install=not args.no_install)
            if exe is None:
                print("kitti2mcap: not available, comparison skipped")
        copies, ingests, k2m = [], [], []
        for _ in range(max(1, args.runs)):
            copies.append(time_copy(drive, work))
            ingests.append(run_ingest(drive, work / "out.mcap", warm=True))
            if exe is not None:
                k2m.append(run_kitti2mcap(exe, work / "kitti", work / "k2m.mcap"))
        runs = len(copies)

        def each(values: list[float]) -> str:
            return " / ".join(f"{v:.3f}" for v in values)

        copy_s = statistics.median(copies)
        ing_s = statistics.median(r["seconds"] for r in ingests)
        warm_s = statistics.median(r["warm_seconds"] for r in ingests)
        proc_s = statistics.median(r["process_seconds"] - r["warm_seconds"] for r in ingests)
        print(f"medians of {runs} runs")
        print(f"ingest, first drive of a process: {ing_s:.3f} s ({proc_s:.3f} s with interpreter start)  "
              f"{args.frames / ing_s:.0f} frames/s  {total / 1e6 / ing_s:.0f} MB/s  [{each([r['seconds'] for r in ingests])}]")
        print(f"ingest, next drive (warm worker): {warm_s:.3f} s  {args.frames / warm_s:.0f} frames/s  "
              f"{ingests[0]['images'] / warm_s:.0f} images/s  {total / 1e6 / warm_s:.0f} MB/s  "
              f"[{each([r['warm_seconds'] for r in ingests])}]")
        print(f"copytree: {copy_s:.3f} s  {total / 1e6 / copy_s:.0f} MB/s  [{each(copies)}]")
        first_ratios = [r["seconds"] / c for r, c in zip(ingests, copies)]
        warm_ratios = [r["warm_seconds"] / c for r, c in zip(ingests, copies)]
        print(f"ratio ingest/copy, median of the per-run ratios (copy timed in the same run): first "
              f"{statistics.median(first_ratios):.2f}x, warm {statistics.median(warm_ratios):.2f}x  (target <= 1.25x); "
              f"per run first {' / '.join(f'{x:.2f}' for x in first_ratios)}, warm "
              f"{' / '.join(f'{x:.2f}' for x in warm_ratios)}; ratio of the medians first {ing_s / copy_s:.2f}x, "
              f"warm {warm_s / copy_s:.2f}x")
        print(f"peak RSS of the ingest process: {statistics.median(r['rss_mb'] for r in ingests):.0f} MB")
        if k2m:
            k2m_s = statistics.median(s for s, _ in k2m)
            k2m_bytes = k2m[0][1]
            print(f"kitti2mcap: {k2m_s:.2f} s process wall [{each([s for s, _ in k2m])}], {k2m_bytes / 1e6:.0f} MB "
                  f"output (raw mono8/rgb8 Image, ROS 2 CDR) vs ours {ingests[0]['bytes'] / 1e6:.0f} MB (PNG passthrough)")
            print(f"speed ratio fleetmine/kitti2mcap: {k2m_s / proc_s:.1f}x  (process wall, medians, target >= 3x)")
        small, large = rss_flatness(work)
        print(f"peak RSS small drive: 100 frames {small:.0f} MB, 1000 frames {large:.0f} MB, "
              f"ratio {large / small:.2f}x  (target <= 1.5x)")
    finally:
        if args.workdir is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
