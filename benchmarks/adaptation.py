"""Detector adaptation benchmark: the paper's fine-tuning experiment on the synthetic world.

    .venv/bin/python benchmarks/adaptation.py [--quick] [--out DIR] [--work DIR] [--source-steps N]
                                              [--adapt-steps N] [--eval-every N] [--threads 2]

Domain A (``default`` look) labelled drives train a source detector (tiny backbone); domain B
(``dusk``: low, warm light, more noise) drives are mined with ``fleetmine.mining`` and the
detector is adapted with the mined tracks; AP (pycocotools; IoU 0.7 cars, 0.5 pedestrians and
cyclists) on held-out labelled B drives, per setup, as curves vs update steps. Prints a table,
writes OUT/adaptation.json and OUT/ap_curves.png. The baseline of the same run is the source
detector (step 0 of every curve). Seeds: see ``ExperimentConfig`` (none of them was tuned on
the evaluation drives; the self-detection confidence is tuned on A's validation drive).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from fleetmine.adaptation.experiment import ExperimentConfig, quick_config, run_experiment
from fleetmine.samples import WORLD


def _args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes for tests (about a minute)")
    p.add_argument("--out", type=Path, default=Path("benchmark-adaptation"))
    p.add_argument("--work", type=Path, default=None, help="cache of rendered / mined data (default OUT/work)")
    p.add_argument("--source-steps", type=int)
    p.add_argument("--adapt-steps", type=int)
    p.add_argument("--eval-every", type=int)
    p.add_argument("--adapt-lr", type=float)
    p.add_argument("--target-domain")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, help="training seed (a cached source checkpoint in --work is reused as is)")
    p.add_argument("--start-from-bn-stats", action="store_true",
                   help="fine-tune from the source with BatchNorm statistics re-estimated on B's mined frames")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = _args(argv)
    config = quick_config() if args.quick else ExperimentConfig()
    changes = {k: v for k, v in {"source_steps": args.source_steps, "adapt_steps": args.adapt_steps,
                                 "eval_every": args.eval_every, "adapt_lr": args.adapt_lr, "target_domain": args.target_domain,
                                 "threads": args.threads, "seed": args.seed,
                                 "start_from_bn_stats": args.start_from_bn_stats or None}.items() if v is not None}
    config = dataclasses.replace(config, **changes)
    last = [0.0]

    def progress(what: str, done: int, total: int) -> None:
        now = time.perf_counter()
        if now - last[0] > 20 or done == total:
            last[0] = now
            print(f"  {what}  {done}/{total}", file=sys.stderr, flush=True)

    start = time.perf_counter()
    results = run_experiment(config, args.work or args.out / "work", args.out, world=WORLD, progress=progress)
    classes = list(results[0].curve[0]["ap"])
    print(f"\nAP on held-out domain-{config.target_domain} drives {list(config.target_eval_seeds)} (pycocotools; IoU 0.7 car, 0.5 others)")
    for title, points in (("at the last step", lambda c: c[-1:]), ("mean over the evaluated steps > 0", lambda c: c[1:] or c)):
        print(f"\n{title}\n{'setup':22s} " + " ".join(f"{c:>10s}" for c in classes) + f" {'mAP':>7s}  steps  seconds")
        for r in results:
            pts = points(list(r.curve))
            mean = lambda key: float(np.mean([(p["map"] if key is None else p["ap"][key]) or 0.0 for p in pts]))  # noqa: E731
            cells = " ".join(f"{mean(c):10.3f}" for c in classes)
            print(f"{r.name:22s} {cells} {mean(None):7.3f} {pts[-1]['step']:6d} {r.seconds:8.1f}")
    print(f"\nwhole run {time.perf_counter() - start:.0f} s; summary {args.out / 'adaptation.json'}, "
          f"plot {args.out / 'ap_curves.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
