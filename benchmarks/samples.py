"""Synthetic-world benchmark: generation speed and stereo realism (SGBM D1 against GT disparity).

Renders a seeded full-size KITTI-like drive per domain, runs OpenCV StereoSGBM (KITTI-style
parameters, grey images) on every ``--stride``-th pair and prints:
  * frames/s generated (both views + ground truth), and its ratio to the SGBM time per frame
    measured in the same run (a machine-independent-ish figure);
  * KITTI D1: share of pixels with valid GT *and* a valid SGBM disparity whose error is > 3 px
    and > 5 % of the GT disparity; density: share of valid-GT pixels where SGBM gives a value.

Run: .venv/bin/python benchmarks/samples.py [--frames 100] [--domains default dusk]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class Result:
    domain: str
    frames: int
    generate_s: float
    cpu_s: float
    sgbm_s: float
    d1: float
    density: float


def sgbm():
    import cv2

    bs = 5
    return cv2.StereoSGBM_create(minDisparity=0, numDisparities=128, blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
                                 disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                                 preFilterCap=63, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def d1_counts(disp: np.ndarray, gt: np.ndarray) -> tuple[int, int, int]:
    """(bad, valid-both, valid-GT) pixel counts of one frame."""
    valid_gt = gt > 0
    both = valid_gt & (disp > 0)
    err = np.abs(disp - gt)
    bad = both & (err > 3.0) & (err > 0.05 * gt)
    return int(bad.sum()), int(both.sum()), int(valid_gt.sum())


def run(domain: str, frames: int, stride: int, seed: int) -> Result:
    import cv2

    from fleetmine.samples import generate

    drive = generate(kind="kitti", frames=frames, seed=seed, size="full", domain=domain)
    matcher = sgbm()
    bad = both = valid = 0
    gen = match = cpu = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    for frame in drive.frames():
        t1 = time.perf_counter()
        gen += t1 - t0
        cpu += time.process_time() - c0
        if frame.index % stride == 0:
            left = cv2.cvtColor(frame.left, cv2.COLOR_RGB2GRAY)
            right = cv2.cvtColor(frame.right, cv2.COLOR_RGB2GRAY)
            disp = matcher.compute(left, right).astype(np.float32) / 16.0
            counts = d1_counts(disp, frame.disparity)
            bad, both, valid = bad + counts[0], both + counts[1], valid + counts[2]
            match += time.perf_counter() - t1
        t0, c0 = time.perf_counter(), time.process_time()
    pairs = len(range(0, frames, stride))
    return Result(domain=domain, frames=frames, generate_s=gen, cpu_s=cpu, sgbm_s=match / pairs, d1=bad / max(both, 1),
                  density=both / max(valid, 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--stride", type=int, default=2, help="run SGBM on every n-th frame")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--domains", nargs="+", default=["default", "dusk"])
    args = parser.parse_args()
    print(f"synthetic KITTI-like drive, 1242x375 stereo, seed {args.seed}, {args.frames} frames per domain")
    print(f"{'domain':<14} {'frames/s':>9} {'s/frame':>8} {'cpu s/frame':>12} {'x SGBM':>7} {'D1':>7} {'density':>8}")
    for domain in args.domains:
        r = run(domain, args.frames, args.stride, args.seed)
        per_frame = r.generate_s / r.frames
        print(f"{r.domain:<14} {r.frames / r.generate_s:9.2f} {per_frame:8.3f} {r.cpu_s / r.frames:12.3f} "
              f"{per_frame / r.sgbm_s:7.2f} "
              f"{100 * r.d1:6.2f}% {100 * r.density:7.1f}%")
    print("cpu s/frame: process CPU time (all threads) per generated frame; x SGBM: generation wall time per frame")
    print("/ StereoSGBM wall time per pair in the same run (the baseline)")


if __name__ == "__main__":
    main()
