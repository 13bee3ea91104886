"""Discovery benchmark (the paper's Fig. 4) on a seeded synthetic ground-truth collection.

    .venv/bin/python benchmarks/discovery.py                    # seeds 1000-1031, packaged embedder
    .venv/bin/python benchmarks/discovery.py --train            # also retrain the embedder (seeds 0-23)

The collection: ``--seeds`` synthetic KITTI-like street drives (small size, 120 frames, every 3rd
frame rendered), each object's visible ground-truth boxes one track (``fleetmine.samples.collection``),
14 classes of which 8 (traffic_cone, pole, road_sign, rubbish_bin, bench, potted_tree, fire_hydrant,
bollard) are never seen by the embedding, which is trained on the 6 known classes of drives with
other seeds (0-23). Rendered drives and crops are cached under --work (gitignored), so only the
first run renders (~1 min per drive on a busy 2-core host).

Printed: the tracks per class, AMI / homogeneity / completeness vs the allowed outlier fraction for
Triplet-HDBSCAN, RCNN-feature-HDBSCAN, colour-histogram-HDBSCAN, k-means and GMM (k = the number of
GT classes, on the triplet embedding), on all tracks and on the unseen classes; the timings; the
targets (Triplet-HDBSCAN beats every other method on homogeneity at every fraction >= 10 %, and
reaches >= 0.8 at 30 %). Written to --out: evaluation.png, evaluation.json, discovery.json and
galleries/ (one PNG row per Triplet-HDBSCAN cluster, overview.png, index.html).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from fleetmine.discovery.compare import compare_methods  # noqa: E402
from fleetmine.discovery.crops import CropConfig, load_track_crops  # noqa: E402
from fleetmine.discovery.evaluation import plot_sweep, sweep_table  # noqa: E402
from fleetmine.discovery.gallery import cluster_infos, write_galleries  # noqa: E402
from fleetmine.samples.collection import SyntheticCollectionConfig, class_counts, make_gt_collection  # noqa: E402

console = Console()
ROOT = Path(__file__).resolve().parent


def _seeds(text: str) -> tuple[int, ...]:
    a, _, b = text.partition("-")
    return tuple(range(int(a), int(b or a) + 1))


def _args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="1000-1031", help="Benchmark drive seeds A-B (held out).")
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--stride", type=int, default=3)
    p.add_argument("--work", type=Path, default=ROOT / ".cache" / "discovery")
    p.add_argument("--out", type=Path, default=Path("out/discovery-bench"))
    p.add_argument("--weights", type=Path, default=None, help="Triplet checkpoint (default: the packaged one).")
    p.add_argument("--train", action="store_true", help="Retrain the embedder on seeds --train-seeds first.")
    p.add_argument("--train-seeds", default="0-23")
    p.add_argument("--iterations", type=int, default=1500)
    p.add_argument("--min-size", type=int, default=14)
    p.add_argument("--crop-size", type=int, default=128, help="Crop size (the CLI default, 128; 64 is cheaper).")
    return p.parse_args()


def _train(args: argparse.Namespace) -> Path:
    from fleetmine.discovery.training import TrainConfig, from_collection, train
    from fleetmine.samples import KNOWN_CLASSES

    coll = make_gt_collection(args.work / "train", SyntheticCollectionConfig(seeds=_seeds(args.train_seeds)))
    data = from_collection(coll, classes=KNOWN_CLASSES, crop_config=CropConfig(size=args.crop_size))
    out = args.out / "triplet_small.pt"
    result = train(TrainConfig(out=out, iterations=args.iterations, warmup=2 * args.iterations // 3), data)
    console.print(f"trained {out} in {result.seconds:.0f} s ({result.iterations} iterations)")
    return out


def _print(points, seconds: dict[str, float]) -> None:
    for subset in ("all", "unseen"):
        for metric in ("homogeneity", "ami", "completeness"):
            rows = sweep_table(points, metric, subset)
            table = Table(*rows[0], title=f"{metric} vs outlier fraction ({subset} tracks)")
            for row in rows[1:]:
                table.add_row(*row)
            console.print(table)
    console.print("seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in seconds.items()))


def _targets(points) -> bool:
    h = {(p.method, p.outlier_fraction): p.homogeneity for p in points if p.subset == "all"}
    ok = True
    for f in sorted({f for _, f in h if f >= 0.1}):
        best_other = max(v for (m, g), v in h.items() if g == f and not m.startswith("triplet-hdbscan"))
        good = h[("triplet-hdbscan", f)] > best_other
        ok &= good
        console.print(f"{'PASS' if good else 'FAIL'} homogeneity at {f:.0%}: triplet-hdbscan "
                      f"{h[('triplet-hdbscan', f)]:.3f} vs best other {best_other:.3f}")
    good = h[("triplet-hdbscan", 0.3)] >= 0.8
    console.print(f"{'PASS' if good else 'FAIL'} homogeneity at 30 % >= 0.8: {h[('triplet-hdbscan', 0.3)]:.3f}")
    return ok and good


def main() -> None:
    args = _args()
    t0 = time.perf_counter()
    weights = _train(args) if args.train else args.weights
    cfg = SyntheticCollectionConfig(seeds=_seeds(args.seeds), frames=args.frames, frame_stride=args.stride)
    coll = make_gt_collection(args.work / "bench", cfg)
    seconds = {"render": time.perf_counter() - t0}
    t1 = time.perf_counter()
    recordings = [p.parent.name.split("=", 1)[1] for p in sorted((coll / "tracks").glob("recording=*/part-0.parquet"))
                  if any(p.parent.name.endswith(f"_s{seed:04d}") for seed in cfg.seeds)]
    crops = load_track_crops(coll, CropConfig(size=args.crop_size), recordings=recordings)
    seconds["crops"] = time.perf_counter() - t1
    known = crops.known
    console.print(f"{len(crops)} GT tracks, {len(crops.crops)} crops, {len(set(crops.labels))} classes "
                  f"({len(set(crops.labels[~known]))} unseen in training): {class_counts(crops.labels.tolist())}")
    result = compare_methods(crops, unseen=~known, weights=weights, min_cluster_size=args.min_size,
                             min_samples=args.min_size)
    seconds |= result.seconds
    _print(result.points, seconds)
    passed = _targets(result.points)
    args.out.mkdir(parents=True, exist_ok=True)
    plot_sweep(result.points, str(args.out / "evaluation.png"),
               title=f"{len(crops)} synthetic GT tracks, seeds {args.seeds} (embedding trained on seeds 0-23, known classes)")
    (args.out / "evaluation.json").write_text(json.dumps([p.to_json() for p in result.points], indent=1))
    best = result.clusterings["triplet-hdbscan"]
    galleries = write_galleries(args.out, crops.crops[np.maximum(result.chosen, 0)], best.labels, best.probabilities,
                                crops.labels)
    infos = cluster_infos(best.labels, crops.labels)
    summary = {"fleetmine": "discovery", "version": 1, "collection": str(coll), "embedder": "triplet-small",
               "method": best.method, "min_cluster_size": args.min_size, "min_samples": args.min_size,
               "tracks": len(best.labels), "clusters": best.n_clusters, "noise": best.noise,
               "outlier_share": round(best.noise / len(best.labels), 4),
               "cluster_sizes": {str(i.cluster_id): i.size for i in infos},
               "cluster_labels": {str(i.cluster_id): {"label": i.label, "share": round(i.share or 0, 4)} for i in infos},
               "evaluation": [p.to_json() for p in result.points], "evaluation_plot": "evaluation.png",
               "galleries": {str(k): v for k, v in galleries.items()}, "seconds": {k: round(v, 2) for k, v in seconds.items()},
               "targets_passed": bool(passed)}
    (args.out / "discovery.json").write_text(json.dumps(summary, indent=1))
    console.print(f"triplet-hdbscan: {best.n_clusters} clusters, {best.noise} noise of {len(best.labels)}; "
                  f"outputs in {args.out} (evaluation.png, galleries/overview.png); total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
