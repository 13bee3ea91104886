"""Mining benchmark: speed, Table 1 statistics and tracking quality on seeded synthetic drives.

    .venv/bin/python benchmarks/mining.py                       # KITTI-like full size + RGB-D airport, 100 frames
    .venv/bin/python benchmarks/mining.py --frames 30 --size small --kinds kitti

For each drive kind it renders (or reuses, under --work) a seeded drive as unified MCAP plus its
ground truth, then prints

* frames/s overall and per stage (front-end steps, tracklets, selection, merging, write-back) of the
  median of --repeat runs, and
  the ratio to a baseline measured in the same run: reading + decoding the recording's images;
* the statistics of the mining paper's Table 1 (frames, proposals, tracklets, selected, tracks);
* HOTA, DetA, AssA, DetRe, OWTA, MOTA, IDF1, track recall (known / unknown, < 30 m / >= 30 m) and
  proposal recall vs proposals per frame (fleetmine.mining.evaluation defines them);
* the same back end on oracle observations (perfect proposals from the GT masks): an ablation.

Targets checked at the end: >= 5 frames/s (full size), track recall >= 0.8 within 30 m for known and
for unknown classes, proposals / tracks >= 10.

    .venv/bin/python benchmarks/mining.py --per-kind            # quality per source kind, tuning + held-out seeds

reports KITTI-like, RobotCar and RGB-D drives on named tuning seeds and ten held-out seeds (mean
and worst): see benchmarks/mining_kinds.py.
"""

from __future__ import annotations

import os
import sys

THREADS = "2"
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, THREADS)

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from fleetmine.core.mcapio import RecordingReader  # noqa: E402
from fleetmine.mining import evaluate_tracking, load_config, mine_frames, mine_recording  # noqa: E402
from fleetmine.mining.cli import report_tables, statistics_table, timing_table  # noqa: E402
from fleetmine.mining.oracle import oracle_from_ground_truth  # noqa: E402
from fleetmine.mining.pipeline import detect_sensors  # noqa: E402

console = Console(width=140)


@dataclass(frozen=True, kw_only=True)
class Outcome:
    kind: str
    fps: float
    known_near: float
    unknown_near: float
    compression: float
    hota: float
    oracle_known_near: float
    oracle_unknown_near: float
    oracle_hota: float


def _set_threads(threads: int) -> None:
    import cv2

    cv2.setNumThreads(threads)
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:
        pass


def make_drive(kind: str, frames: int, seed: int, size: str, work: Path) -> tuple[Path, Path]:
    """The drive's MCAP and ground-truth directory (rendered once per kind/size/frames/seed)."""
    from fleetmine.samples import GroundTruthSink, McapSink, feed, generate

    root = work / f"{kind}_{size}_{frames}f_s{seed}"
    mcap, gt = root / "drive.mcap", root / "gt"
    if mcap.is_file() and gt.is_dir():
        return mcap, gt
    root.mkdir(parents=True, exist_ok=True)
    drive = generate(kind=kind, frames=frames, seed=seed, size=size)
    start = time.perf_counter()
    with console.status(f"rendering {frames} {size} {kind} frames"):
        feed(drive, [McapSink(drive, mcap), GroundTruthSink(drive, gt)])
    console.print(f"rendered {kind} drive in {time.perf_counter() - start:.1f} s -> {root}")
    return mcap, gt


def describe_objects(gt: Path) -> str:
    import pyarrow.parquet as pq

    table = pq.read_table(gt / "objects.parquet", columns=["track_id", "cls", "known"]).to_pylist()
    tracks = {r["track_id"]: (r["cls"], r["known"]) for r in table}
    known = sum(1 for _, k in tracks.values() if k)
    classes = sorted({c for c, _ in tracks.values()})
    return f"{len(tracks)} objects ({known} known, {len(tracks) - known} unknown): {', '.join(classes)}"


def decode_baseline(mcap: Path) -> float:
    """Seconds to read and decode every image of the mined camera(s): the I/O floor of mining."""
    start = time.perf_counter()
    with RecordingReader(mcap) as reader:
        setup = detect_sensors(reader)
        topics = [f"/{setup.camera}/image", f"/{setup.right}/image" if setup.right else f"/{setup.camera}/depth"]
        from fleetmine.core.mcapio import decode_image

        for message in reader.messages(topics):
            decode_image(message).to_array()
    return time.perf_counter() - start


def _proposals(result) -> dict[int, np.ndarray]:
    return {i: np.asarray(b, dtype=np.float64).reshape(-1, 4) for i, b in result.proposal_boxes.items()}


def print_in_range_recall(sidecar: Path, gt: Path) -> None:
    """Track recall split at the RGB-D sensor's range: objects beyond it have no depth at all."""
    from fleetmine.mining.evaluation import track_recall
    from fleetmine.mining.evaluation_io import load_sequence
    from fleetmine.samples.writers.common import DEPTH_MAX_M

    recall = track_recall(load_sequence(sidecar, gt), distance_split=DEPTH_MAX_M)
    parts = [f"{group} {recall[group][0]}/{recall[group][1]}" for group in ("known_near", "unknown_near") if group in recall]
    console.print(f"track recall within the {DEPTH_MAX_M:g} m RGB-D sensor range (no depth beyond it): " + ", ".join(parts))


def run_kind(kind: str, args: argparse.Namespace) -> Outcome:
    console.rule(f"[bold]{kind} drive: {args.frames} frames, size {args.size}, seed {args.seed}")
    mcap, gt = make_drive(kind, args.frames, args.seed, args.size, Path(args.work))
    console.print(describe_objects(gt))
    out = Path(args.work) / f"{kind}_{args.size}_{args.frames}f_s{args.seed}" / "mined"
    config = load_config(args.config)
    runs = []  # (wall, cpu, decode baseline, result); every run mines the same drive into the same outputs
    for _ in range(max(1, args.repeat)):
        baseline = decode_baseline(mcap)
        start, cpu = time.perf_counter(), time.process_time()
        result = mine_recording(mcap, out, config=config, overwrite=True, keep_proposals=True)
        runs.append((time.perf_counter() - start, time.process_time() - cpu, baseline, result))
    wall, cpu, baseline, result = sorted(runs, key=lambda r: r[0])[len(runs) // 2]  # the median run by wall time
    frames = result.statistics.frames
    console.print(timing_table(result.seconds, frames, result.cpu_seconds))
    if result.overlapped:
        console.print("front end overlapped: decode, depth, ground, egomotion and the proposals' ground grid of the next frames ran in a "
                      "background thread (with overlap_observe proposals and classify in a second one) beside the "
                      "other stages; each stage's wall and CPU are those of its own "
                      "thread (CPU without OpenCV's worker threads), so the stage rows add up to more than the "
                      "total wall, whose CPU is the whole process")
    each = ", ".join(f"{frames / r[0]:.2f}" for r in runs)
    each_cpu = ", ".join(f"{1000 * r[1] / frames:.0f}" for r in runs)
    console.print(f"[bold]{frames / wall:.2f} frames/s overall[/bold], median of {len(runs)} run(s) [{each}] "
                  f"({wall:.1f} s wall, {cpu:.1f} s CPU of this process = {1000 * cpu / frames:.0f} CPU ms/frame "
                  f"(runs: {each_cpu}; 5 frames/s on 2 cores needs <= 400 = 2 x 200 ms), "
                  f"load average {os.getloadavg()[0]:.1f}); "
                  f"decode baseline of that run {frames / baseline:.1f} frames/s -> mining costs "
                  f"{wall / baseline:.1f}x reading the images")
    console.print(statistics_table(result.statistics))
    report = evaluate_tracking(result.sidecar, gt, proposals=_proposals(result))
    for table in report_tables(report):
        console.print(table)
    if result.sensors is not None and result.sensors.kind == "rgbd":
        print_in_range_recall(result.sidecar, gt)

    with RecordingReader(mcap) as reader:
        setup = detect_sensors(reader)
        rig = reader.stereo_rig(setup.camera, setup.right) if setup.right else None
        calibration = rig.left if rig is not None else reader.calibration(setup.camera)
    stream = oracle_from_ground_truth(gt, calibration, baseline=rig.baseline if rig is not None else 0.0,
                                      camera=setup.camera)
    from fleetmine.samples import KNOWN_CLASSES

    oracle = mine_frames(stream, out.with_name("oracle"), recording="oracle", source=f"oracle:{gt}", config=config,
                         classes=list(KNOWN_CLASSES), overwrite=True, keep_proposals=True)
    console.rule(f"{kind}: oracle observations (perfect proposals from GT masks and GT depth; ablation)")
    console.print(statistics_table(oracle.statistics, title="oracle statistics"))
    oracle_report = evaluate_tracking(oracle.sidecar, gt, proposals=_proposals(oracle))
    for table in report_tables(oracle_report):
        console.print(table)
    return Outcome(kind=kind, fps=frames / wall, known_near=report.recall_of("known_near"),
                   unknown_near=report.recall_of("unknown_near"), compression=result.statistics.compression,
                   hota=report.metrics["HOTA"], oracle_known_near=oracle_report.recall_of("known_near"),
                   oracle_unknown_near=oracle_report.recall_of("unknown_near"), oracle_hota=oracle_report.metrics["HOTA"])


def summary(outcomes: list[Outcome], size: str) -> None:
    table = Table("drive", "frames/s", "recall known <30m", "recall unknown <30m", "proposals/track", "HOTA",
                  "oracle: known", "oracle: unknown", "oracle HOTA", title="summary (targets: >= 5 f/s full size, "
                  "recall >= 0.8, compression >= 10)")
    for o in outcomes:
        def mark(value: float, target: float) -> str:
            return f"{value:.2f}" + (" ok" if value >= target else " [red]below[/red]")
        table.add_row(o.kind, mark(o.fps, 5.0) if size == "full" else f"{o.fps:.2f}", mark(o.known_near, 0.8),
                      mark(o.unknown_near, 0.8), mark(o.compression, 10.0), f"{o.hota:.3f}",
                      f"{o.oracle_known_near:.2f}", f"{o.oracle_unknown_near:.2f}", f"{o.oracle_hota:.3f}")
    console.print(table)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--size", choices=("small", "full"), default="full")
    parser.add_argument("--kinds", default="kitti,rgbd", help="comma-separated drive kinds")
    parser.add_argument("--work", default="/tmp/fleetmine-bench-mining", help="where drives and outputs go")
    parser.add_argument("--config", default=None, help="mining config TOML")
    parser.add_argument("--threads", type=int, default=int(THREADS))
    parser.add_argument("--repeat", type=int, default=3,
                        help="mine each drive this many times; speed figures are those of the median run")
    parser.add_argument("--per-kind", action="store_true",
                        help="quality per source kind on the tuning seeds and held-out seeds (benchmarks/mining_kinds.py); "
                             "--kinds defaults to kitti,robotcar,rgbd and --frames to 20 / 12 / 30 there")
    parser.add_argument("--held-out", default=None,
                        help="--per-kind: held-out seeds, comma-separated, ranges allowed: 11-20,25 (default 11-20; RGB-D also 21-35; none: tuning only)")
    parser.add_argument("--held-out-only", action="store_true", help="--per-kind: skip the tuning seeds")
    parser.add_argument("--tuning", default=None,
                        help="--per-kind: tuning seeds instead of 1-10, e.g. 1-10,31-50 (the extra tuning seeds of "
                             "session 21; never the held-out 11-30 / 11-35)")
    parser.add_argument("--depth-sensor", default="xtion-pro-live",
                        help="RGB-D drives' depth sensor model: xtion-pro-live (default) or ideal (exact, 10 m)")
    parser.add_argument("--world", default="default", help="street profile of the drives: default or real-calibrated")
    args = parser.parse_args(argv)
    _set_threads(args.threads)
    if args.per_kind:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from mining_kinds import run_per_kind

        if "--kinds" not in (argv if argv is not None else sys.argv):
            args.kinds = "kitti,robotcar,rgbd"
        if "--frames" not in (argv if argv is not None else sys.argv) and "-n" not in (argv if argv is not None else sys.argv):
            args.frames = None
        run_per_kind(args, console)
        return 0
    outcomes = [run_kind(kind, args) for kind in args.kinds.split(",")]
    summary(outcomes, args.size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
