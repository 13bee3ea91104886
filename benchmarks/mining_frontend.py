"""Mining front-end benchmark on a seeded synthetic KITTI-like drive.

    .venv/bin/python benchmarks/mining_frontend.py --frames 30 --seed 0 --size full

Prints, for the default front end with full- and half-resolution SGBM: per-step ms/frame
(decode, depth, ground, ego-motion (stereo VO), proposals, classify), proposals per frame,
proposal recall at IoU 0.5 vs the number of proposals per frame for known / unknown ground truth
(visible >= 50 %) nearer / farther than 30 m, VO drift against the true poses, and each figure's
ratio to the full-resolution run (the baseline measured in the same run; absolute times are not
comparable across machines or loads).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace

import numpy as np

from fleetmine.core.frames import Image, StereoFrame
from fleetmine.mining.frontend import FrontEnd, FrontEndConfig
from fleetmine.mining.proposal_eval import RecallCounter
from fleetmine.samples import generate

GROUPS = ("known <30 m", "unknown <30 m", "known >=30 m", "unknown >=30 m")


@dataclass(frozen=True, kw_only=True, eq=False)
class Rendered:
    frame: StereoFrame
    objects: list
    pose: np.ndarray


def render(frames: int, seed: int, size: str) -> tuple[list[Rendered], object]:
    drive = generate(kind="kitti", frames=frames, seed=seed, size=size)
    out = []
    for f in drive.frames():
        t = f.timestamp_ns
        left = Image.from_array(f.left, camera="cam_left", log_time_ns=t, encoding="png")
        right = Image.from_array(f.right, camera="cam_right", log_time_ns=t, encoding="png")
        out.append(Rendered(frame=StereoFrame(log_time_ns=t, left=left, right=right, rig=drive.rig),
                            objects=list(f.objects), pose=f.pose))
    return out, drive.rig


def group(obj) -> str | None:
    if obj.visible_fraction < 0.5:
        return None
    return f"{'known' if obj.known else 'unknown'} {'<30 m' if obj.distance < 30 else '>=30 m'}"


def run(config: FrontEndConfig, frames: list[Rendered], rig) -> dict:
    fe = FrontEnd(config, rig=rig)
    recall = RecallCounter(budgets=(10, 25, 50, 100, 200, 300))
    counts, drift = [], []
    first_inv = np.linalg.inv(frames[0].pose)
    start = time.perf_counter()
    for i, r in enumerate(frames):
        data, obs = fe.process(r.frame, i)
        counts.append(len(obs))
        boxes = np.array([o.box for o in obs], float).reshape(-1, 4)
        for name in GROUPS:
            recall.add(name, [o.box2d for o in r.objects if group(o) == name], boxes)
        truth = first_inv @ r.pose
        drift.append(float(np.linalg.norm(data.pose[:3, 3] - truth[:3, 3])))
    wall = time.perf_counter() - start
    travelled = float(np.linalg.norm((first_inv @ frames[-1].pose)[:3, 3]))
    return {"ms": fe.ms_per_frame(), "proposals": float(np.mean(counts)), "recall": recall, "wall_fps": len(frames) / wall,
            "drift_m": drift[-1], "travelled_m": travelled, "classifier": fe.classifier.name}


def print_report(results: dict[str, dict], n_frames: int) -> None:
    base = results["full-res depth"]
    print(f"\n## per-step ms/frame ({n_frames} frames; ratio to full-res depth in brackets)")
    steps = list(base["ms"])
    print(f"{'step':<12}" + "".join(f"{name:>26}" for name in results))
    for step in steps:
        row = f"{step:<12}"
        for res in results.values():
            v, b = res["ms"][step], base["ms"][step]
            row += f"{v:>17.1f} ({v / b if b > 0 else float('nan'):>5.2f}x)"
        print(row)
    print(f"{'frames/s':<12}" + "".join(f"{1000 / r['ms']['total']:>26.2f}" for r in results.values()))
    print(f"{'proposals':<12}" + "".join(f"{r['proposals']:>26.1f}" for r in results.values()))
    print(f"{'VO drift':<12}" + "".join(f"{r['drift_m']:>18.2f} m /{r['travelled_m']:>4.0f} m" for r in results.values()))
    for name, res in results.items():
        rc = res["recall"]
        print(f"\n## proposal recall at IoU 0.5 vs proposals per frame: {name} (classifier {res['classifier']})")
        print(f"{'group':<16}{'GT':>6}" + "".join(f"{'@' + str(k):>8}" for k in rc.budgets))
        for g in GROUPS:
            rec = rc.recall(g)
            print(f"{g:<16}{rc.totals.get(g, 0):>6}" + "".join(f"{rec[k]:>8.3f}" for k in rc.budgets))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", default="full", choices=("full", "small"))
    parser.add_argument("--classifier", default="crop_cnn")
    args = parser.parse_args()
    t = time.perf_counter()
    frames, rig = render(args.frames, args.seed, args.size)
    print(f"rendered {len(frames)} {args.size} frames (seed {args.seed}) in {time.perf_counter() - t:.1f} s; "
          f"{rig.left.width}x{rig.left.height}, f = {rig.left.fx:.1f} px, b = {rig.baseline:.3f} m")
    full = FrontEndConfig.from_mapping({"classifier": {"name": args.classifier}, "egomotion": {"source": "vo"}})
    half = replace(full, depth=replace(full.depth, half_resolution=True))
    results = {"full-res depth": run(full, frames, rig), "half-res depth": run(half, frames, rig)}
    print_report(results, len(frames))


if __name__ == "__main__":
    main()
