"""Object statistics of real KITTI streets vs the synthetic street, side by side.

    .venv/bin/python benchmarks/world_vs_kitti.py [--seeds 0 1 2 3 4] [--frames 40] [--stride 2]
        [--labels ../shared/data/real/kitti_tracking_labels] [--markdown]

KITTI: the 20 KITTI Tracking training sequences' label_02, oxts and calib (``fleetmine.samples.
statistics``). Synthetic: full-size KITTI-like drives (1242x375) of the ``default`` and the
``real-calibrated`` street profiles, the left camera's ground truth on every ``stride``-th frame.
Counted within 80 m and for 2D boxes >= 10 px high (full resolution), known classes only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fleetmine.samples import generate  # noqa: E402 - after the sys.path entry above
from fleetmine.samples.statistics import (  # noqa: E402
    GROUPS,
    SceneStatistics,
    distance_gap,
    drive_object_frames,
    kitti_object_frames,
    statistics,
)

DEFAULT_LABELS = ROOT.parent / "shared" / "data" / "real" / "kitti_tracking_labels"


def _kitti_ego_speed(labels: Path) -> float:
    speeds = [float(line.split()[8]) for f in sorted((labels / "training" / "oxts").glob("*.txt"))
              for line in f.read_text().splitlines() if line.strip()]
    return float(np.mean(speeds))


def synthetic(profile: str, seeds: list[int], frames: int, stride: int) -> tuple[SceneStatistics, float]:
    rows, n, ego = [], 0, []
    for seed in seeds:
        drive = generate(kind="kitti", frames=frames, seed=seed, size="full", world=profile)
        r, k = drive_object_frames(drive, stride=stride)
        rows += r
        n += k
        ego.append(drive.ego.speed)
    return statistics(profile, rows, n), float(np.mean(ego))


def _rows(stats: list[SceneStatistics], ego: list[float]) -> list[tuple[str, list[str]]]:
    def pct(v: float) -> str:
        return f"{100 * v:.1f} %"

    out: list[tuple[str, list[str]]] = [
        ("object-frames / tracks / frames", [f"{s.object_frames} / {s.tracks} / {s.frames}" for s in stats]),
        ("known objects per frame", [f"{s.per_frame:.2f}" for s in stats]),
        ("ego speed (m/s, mean)", [f"{e:.1f}" for e in ego]),
    ]
    out += [(f"tracks: {g}", [pct(s.classes[g]) for s in stats]) for g in GROUPS]
    out += [(f"distance {k} m (all known)", [pct(s.distance[k]) for s in stats]) for k in stats[0].distance]
    out += [(f"distance {k} m (cars)", [pct(s.distance_car[k]) for s in stats]) for k in stats[0].distance_car]
    for g in ("car", "van", "truck", "person", "cyclist"):
        out.append((f"size h x w x l: {g}", ["x".join(f"{v:.2f}" for v in s.sizes[g]) if g in s.sizes else "-"
                                             for s in stats]))
    out += [(f"occlusion level {k}", [pct(s.occlusion[k]) for s in stats]) for k in range(4)]
    out.append(("truncated > 0.1", [pct(s.truncated) for s in stats]))
    for g in ("car", "person", "cyclist"):
        out.append((f"moving tracks: {g}", [pct(s.moving[g]) if g in s.moving else "-" for s in stats]))
        out.append((f"speed of movers: {g} (m/s)", [f"{s.speed[g]:.1f}" if g in s.speed else "-" for s in stats]))
    out.append(("distance gap to KITTI (TV)", [f"{distance_gap(stats[0], s):.3f}" for s in stats]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--labels", type=Path, default=DEFAULT_LABELS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--stride", type=int, default=2)
    parser.add_argument("--markdown", action="store_true", help="Print a Markdown table (for the README).")
    args = parser.parse_args()
    started = time.perf_counter()
    rows, frames = kitti_object_frames(args.labels)
    kitti = statistics("KITTI Tracking (real)", rows, frames)
    default, ego_d = synthetic("default", args.seeds, args.frames, args.stride)
    calibrated, ego_c = synthetic("real-calibrated", args.seeds, args.frames, args.stride)
    stats, ego = [kitti, default, calibrated], [_kitti_ego_speed(args.labels), ego_d, ego_c]
    head = ["measure", "KITTI Tracking (real)", "synthetic default", "synthetic real-calibrated"]
    table = _rows(stats, ego)
    if args.markdown:
        print("| " + " | ".join(head) + " |")
        print("|" + "---|" * len(head))
        for name, values in table:
            print(f"| {name} | " + " | ".join(values) + " |")
    else:
        width = max(len(n) for n, _ in table)
        print(f"{head[0]:<{width}}  " + "  ".join(f"{h:>26}" for h in head[1:]))
        for name, values in table:
            print(f"{name:<{width}}  " + "  ".join(f"{v:>26}" for v in values))
    print(f"\nseeds {args.seeds}, {args.frames} frames each, every {args.stride}th frame; "
          f"{time.perf_counter() - started:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
