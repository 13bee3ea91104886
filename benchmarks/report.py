"""Report benchmark: the time ``fleetmine report`` takes against the mining time of the same drive.

    .venv/bin/python benchmarks/report.py                    # 100 small KITTI-like frames, seed 11
    .venv/bin/python benchmarks/report.py --frames 100 --size full --seed 11

Renders a seeded synthetic drive in the demo's layout (unified MCAP, ground truth, ``mined/``),
mines it (timed: ``mine_recording``, the baseline), then builds the HTML report of the folder
four ways and prints each time and its ratio to the mining time:

* right after mining, of ``mined/`` alone, as ``fleetmine mine`` does (it has no ground truth);
* of the whole folder with the evaluation, after the evaluation, as ``fleetmine demo`` does;
* the same again in the same process (warm: libraries loaded, files in the page cache);
* as a fresh ``fleetmine report`` process (cold: imports matplotlib, jinja2 and trackeval itself).

Target: the report in the ``mine`` / ``demo`` process < 10 % of the mining time (100 frames).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "2")

import argparse  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

TARGET = 0.10


def _drive(work: Path, frames: int, seed: int, size: str) -> tuple[Path, Path]:
    from fleetmine.ingest import ingest_path
    from fleetmine.samples import GroundTruthSink, KittiRawSink, feed, generate

    drive = generate(kind="kitti", frames=frames, seed=seed, size=size)
    drive_dir, gt_dir = feed(drive, [KittiRawSink(drive, work / "kitti_raw"), GroundTruthSink(drive, work / "ground_truth")])
    ingest_path(drive_dir, work / "drive.mcap", vehicle="bench-car")
    shutil.rmtree(work / "kitti_raw")
    return work / "drive.mcap", Path(gt_dir)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--size", default="small", choices=("small", "full"))
    parser.add_argument("--work", type=Path, default=None, help="Keep the outputs here (default: a temp folder).")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="fleetmine-report-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    mcap, _ = _drive(work, args.frames, args.seed, args.size)

    from fleetmine.mining import evaluate_tracking, mine_recording
    from fleetmine.report import build_report

    t0 = time.perf_counter()
    mined = mine_recording(mcap, work / "mined", overwrite=True)
    mining_s = time.perf_counter() - t0
    # what `fleetmine mine` does next: the report of its output folder (first use of matplotlib here)
    after_mine = build_report(work / "mined", work / "mined" / "drive.report.html", recording=mined.recording)
    # what `fleetmine demo` does: evaluate (step 5), then the report of the whole folder, evaluation included
    evaluate_tracking(mined.sidecar, work / "ground_truth")
    demo = build_report(work, work / "report.html")
    warm = build_report(work, work / "report.html")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fleetmine.cli", "report", str(work), "-o", str(work / "report-cold.html")],
                   check=True, capture_output=True)
    cold_s = time.perf_counter() - t0
    size_mb = (work / "report.html").stat().st_size / 1e6
    print(f"drive: {args.frames} {args.size} frames, seed {args.seed}; {mined.statistics.tracks} tracks; "
          f"report {size_mb:.2f} MB, sections {', '.join(demo.sections)}")
    print(f"mining (baseline)                        {mining_s:7.2f} s")
    rows = (("after `fleetmine mine` (mined/, no GT)", after_mine.seconds),
            ("as in `fleetmine demo` (with evaluation)", demo.seconds),
            ("the same again (warm)", warm.seconds), ("`fleetmine report` (a new process)", cold_s))
    for name, seconds in rows:
        print(f"{name:<40} {seconds:7.2f} s = {100 * seconds / mining_s:5.1f} % of mining")
    ok = max(after_mine.seconds, demo.seconds) < TARGET * mining_s
    print(f"target: report in the mine / demo process < {100 * TARGET:.0f} % of mining: {'met' if ok else 'NOT met'}")
    print(f"outputs: {work}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
