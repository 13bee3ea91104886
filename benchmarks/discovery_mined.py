"""Discovery on *mined* tracks (not ground-truth tracks): the same evaluation as
benchmarks/discovery.py, on the tracks the mining stage finds in seeded synthetic drives.

    .venv/bin/python benchmarks/discovery_mined.py                 # held-out seeds 5000-5011

Each drive (KITTI-like street, small, 120 frames, every 3rd rendered, as in benchmarks/discovery.py)
is rendered with its ground truth (``fleetmine.samples.collection``), mined with
``fleetmine.mining.mine_recording`` (the default front end and back end, the recording id of the
drive), and every mined track takes the ground-truth class of the GT track it overlaps (box IoU
>= 0.5 in >= 50 % of its observed frames; ``fleetmine.discovery.mined_gt``); unmatched mined
tracks (background, fragments) are counted and left out. Then the five methods of Fig. 4 are
compared on those tracks (``compare_methods``: triplet / RCNN-feature / colour-histogram HDBSCAN,
k-means, GMM), with the unseen classes (never in the embedding's training) reported separately.
Seeds 5000-5011 were used for nothing else (the embedding: seeds 0-23; the GT benchmark: 1000-1031).
Drives, mining outputs and crops are cached under --work.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from discovery import _print, _seeds, _targets, console  # noqa: E402

from fleetmine.discovery.compare import compare_methods  # noqa: E402
from fleetmine.discovery.crops import CropConfig, load_track_crops  # noqa: E402
from fleetmine.discovery.evaluation import plot_sweep  # noqa: E402
from fleetmine.discovery.gallery import cluster_infos, write_galleries  # noqa: E402
from fleetmine.discovery.mined_gt import label_mined_tracks  # noqa: E402
from fleetmine.samples.collection import SyntheticCollectionConfig, class_counts, make_gt_collection  # noqa: E402
from fleetmine.samples import KNOWN_CLASSES  # noqa: E402

ROOT = Path(__file__).resolve().parent


def _args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="5000-5011", help="Drive seeds A-B (held out).")
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--stride", type=int, default=3)
    p.add_argument("--work", type=Path, default=ROOT / ".cache" / "discovery-mined")
    p.add_argument("--out", type=Path, default=Path("out/discovery-mined"))
    p.add_argument("--min-size", type=int, default=14)
    p.add_argument("--crop-size", type=int, default=128)
    return p.parse_args()


def _mine(gt: Path, mined: Path) -> float:
    from fleetmine.mining import mine_recording

    t0 = time.perf_counter()
    for mcap in sorted(gt.parent.glob("*.mcap")):
        rec = mcap.name[: -len(".mcap")]
        if not (mined / "collection" / "tracks" / f"recording={rec}").is_dir():
            (mined / f"{rec}.tracks.mcap").unlink(missing_ok=True)
            result = mine_recording(mcap, mined, recording=rec)
            console.print(f"mined {rec}: {result.statistics.tracks} tracks ({result.statistics.known} known)")
    return time.perf_counter() - t0


def main() -> None:
    args = _args()
    t0 = time.perf_counter()
    cfg = SyntheticCollectionConfig(seeds=_seeds(args.seeds), frames=args.frames, frame_stride=args.stride)
    gt = make_gt_collection(args.work / "drives", cfg,
                            progress=lambda d, n: console.print(f"rendered {d}/{n}"))
    seconds = {"render": time.perf_counter() - t0}
    seconds["mine"] = _mine(gt, args.work / "mined")
    evalc = args.work / "eval-collection"
    shutil.rmtree(evalc, ignore_errors=True)
    report = label_mined_tracks(args.work / "mined" / "collection", gt, evalc, known_classes=KNOWN_CLASSES)
    gt_tracks = sum(1 for _ in (gt / "tracks").glob("recording=*/part-0.parquet"))
    console.print(f"{report.mined} mined tracks, {report.matched} matched to a GT track "
                  f"({report.matched / report.mined:.0%}); mining label agrees for {report.mined_label_agrees}; "
                  f"by GT class {report.by_class} ({gt_tracks} recordings)")
    t1 = time.perf_counter()
    crops = load_track_crops(evalc, CropConfig(size=args.crop_size, search=(gt.parent,)))
    seconds["crops"] = time.perf_counter() - t1
    known = crops.known
    console.print(f"{len(crops)} mined tracks with a GT class, {len(crops.crops)} crops, {len(set(crops.labels))} "
                  f"classes ({len(set(crops.labels[~known]))} unseen in training): {class_counts(crops.labels.tolist())}")
    result = compare_methods(crops, unseen=~known, min_cluster_size=args.min_size, min_samples=args.min_size)
    seconds |= result.seconds
    _print(result.points, seconds)
    passed = _targets(result.points)
    args.out.mkdir(parents=True, exist_ok=True)
    plot_sweep(result.points, str(args.out / "evaluation.png"),
               title=f"{len(crops)} mined tracks (GT-matched), seeds {args.seeds}")
    (args.out / "evaluation.json").write_text(json.dumps([p.to_json() for p in result.points], indent=1))
    best = result.clusterings["triplet-hdbscan"]
    write_galleries(args.out, crops.crops[np.maximum(result.chosen, 0)], best.labels, best.probabilities, crops.labels)
    infos = cluster_infos(best.labels, crops.labels)
    summary = {"mined": report.mined, "matched": report.matched, "by_class": report.by_class,
               "clusters": best.n_clusters, "noise": best.noise, "targets_passed": bool(passed),
               "cluster_labels": {str(i.cluster_id): {"label": i.label, "share": round(i.share or 0, 4), "size": i.size}
                                  for i in infos},
               "evaluation": [p.to_json() for p in result.points], "seconds": {k: round(v, 1) for k, v in seconds.items()}}
    (args.out / "discovery.json").write_text(json.dumps(summary, indent=1))
    console.print(f"triplet-hdbscan: {best.n_clusters} clusters, {best.noise} noise of {len(best.labels)}; outputs in "
                  f"{args.out}; total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
