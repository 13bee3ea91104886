"""Detector adaptation benchmark: the paper's fine-tuning experiment on the synthetic world.

    .venv/bin/python benchmarks/adaptation.py [--quick] [--out DIR] [--work DIR] [--source-steps N]
                                              [--adapt-steps N] [--eval-every N] [--threads 2]
                                              [--part all|fine-tuning|new-category]

Domain A (``default`` look) labelled drives train a source detector (tiny backbone); domain B
(``dusk``: low, warm light, more noise) drives are mined with ``fleetmine.mining`` and the
detector is adapted with the mined tracks; AP (pycocotools; IoU 0.7 cars, 0.5 pedestrians and
cyclists) on held-out labelled B drives, per setup, as curves vs update steps. Prints a table,
writes OUT/adaptation.json and OUT/ap_curves.png. The baseline of the same run is the source
detector (step 0 of every curve). Seeds: see ``ExperimentConfig`` (none of them was tuned on
the evaluation drives; the self-detection confidence is tuned on A's validation drive).

The new-category part (``fleetmine.adaptation.newclass_experiment``): a ground-truth track
collection of A-look drives (seeds 51-58) is clustered with ``fleetmine.discovery``, the clusters
whose majority (>= 60 %) is a class the embedding never saw become new detector classes, the
source detector gets a fresh classification layer for them and is trained on the clusters' tracks
with subselection; AP per new class (IoU 0.5) on held-out drives 71-73. Written to OUT/new_category/.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from fleetmine.adaptation.experiment import ExperimentConfig, quick_config, run_experiment, source_checkpoint
from fleetmine.adaptation.newclass_experiment import NewClassConfig, quick_new_class_config, run_new_class_experiment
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
    p.add_argument("--part", choices=("all", "fine-tuning", "new-category"), default="all")
    p.add_argument("--new-class-steps", type=int)
    p.add_argument("--new-class-setups", help="comma-separated: clusters, clusters_known, clusters_stock, perfect_clusters")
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
    work = args.work or args.out / "work"
    if args.part in ("all", "fine-tuning"):
        _fine_tuning(config, work, args.out, progress)
    if args.part in ("all", "new-category"):
        nconfig = quick_new_class_config() if args.quick else NewClassConfig()
        nconfig = dataclasses.replace(nconfig, threads=args.threads, **({"seed": args.seed} if args.seed is not None else {}),
                                      **({"steps": args.new_class_steps} if args.new_class_steps else {}),
                                      **({"setups": tuple(args.new_class_setups.split(","))} if args.new_class_setups
                                         else {}))
        _new_category(nconfig, source_checkpoint(config, work, world=WORLD, progress=progress), work / "new_category",
                      args.out / "new_category", progress)
    print(f"\nwhole run {time.perf_counter() - start:.0f} s")
    return 0


def _fine_tuning(config: ExperimentConfig, work: Path, out: Path, progress) -> None:
    results = run_experiment(config, work, out, world=WORLD, progress=progress)
    classes = list(results[0].curve[0]["ap"])
    print(f"\nAP on held-out domain-{config.target_domain} drives {list(config.target_eval_seeds)} (pycocotools; IoU 0.7 car, 0.5 others)")
    for title, points in (("at the last step", lambda c: c[-1:]), ("mean over the evaluated steps > 0", lambda c: c[1:] or c)):
        print(f"\n{title}\n{'setup':22s} " + " ".join(f"{c:>10s}" for c in classes) + f" {'mAP':>7s}  steps  seconds")
        for r in results:
            pts = points(list(r.curve))
            mean = lambda key: float(np.mean([(p["map"] if key is None else p["ap"][key]) or 0.0 for p in pts]))  # noqa: E731
            cells = " ".join(f"{mean(c):10.3f}" for c in classes)
            print(f"{r.name:22s} {cells} {mean(None):7.3f} {pts[-1]['step']:6d} {r.seconds:8.1f}")
    print(f"summary {out / 'adaptation.json'}, plot {out / 'ap_curves.png'}")


def _new_category(config: NewClassConfig, source: Path, work: Path, out: Path, progress) -> None:
    result = run_new_class_experiment(config, source, work, out, world=WORLD, progress=progress)
    print(f"\nNEW CATEGORIES from discovered clusters (training drives {list(config.train_seeds)}, "
          f"held-out drives {list(config.eval_seeds)})")
    if not result.names:
        print(f"  no cluster is mostly one of {list(config.target_classes)}: no new-category detector trained")
    for cid, info in result.clusters.items():
        print(f"  cluster {cid:3d} -> {info['class']:14s} {info['size']:4d} tracks, majority {info['majority']} "
              f"{info['share']:.2f}: {info['tracks_by_label']}")
    for r in result.setups:
        classes = list(r.curve[0]["ap"]) if r.curve else []
        print(f"\n{r.name} ({r.extra.get('frames')} frames, positives {r.extra.get('positives')}, {r.seconds:.0f} s): "
              "AP (pycocotools, IoU 0.5) on the held-out drives")
        print(f"  {'step':>6s} " + " ".join(f"{c:>14s}" for c in classes))
        for p in r.curve:
            print(f"  {p['step']:6d} " + " ".join(f"{(p['ap'][c] if p['ap'][c] is not None else float('nan')):14.3f}"
                                                for c in classes))
    print(f"summary {result.summary}, detector {result.detector}, figure {result.figure}")


if __name__ == "__main__":
    raise SystemExit(main())
