"""The real case of detector adaptation: tracks mined from real KITTI stereo, AP on real labels.

    PYTHONPATH=. .venv/bin/python benchmarks/adaptation_real.py [--real ../shared/data/real]
        [--work benchmark-adaptation/work] [--weights SOURCE.pt] [--steps 200] [--lr 5e-5]
        [--out benchmark-adaptation-real] [--threads 1]

One command, no labels used for training:

1. The real KITTI stereo of ``--real`` (``kitti_odometry_color_seq02_20f``: 20 colour stereo
   pairs of odometry sequence 02; ``kitti_object_stereo_rcnn_demo``: one object-benchmark pair)
   is laid out as KITTI Raw drives (``image_02`` / ``image_03``, ``timestamps.txt`` from
   ``times.txt``, ``calib_cam_to_cam.txt`` from the P2 / P3 rows: symlinks under ``--work``,
   nothing copied into the repository), ingested with ``fleetmine.ingest`` and mined with
   ``fleetmine.mining`` (default configuration, whatever the mining stage does today).
2. The source detector is the synthetic one of ``benchmarks/adaptation.py`` (domain A labels;
   ``--work/source.pt``, trained there when missing) or ``--weights``.
3. Setups, each evaluated on the real labelled left images of ``kitti_tracking_left_0001_0016``
   (6 images: KITTI tracking 0001 frames 10 / 15 / 20, 0016 frames 2 / 7 / 12): ``source``;
   ``bn_stats`` (BatchNorm statistics re-estimated on the mined real frames, no weight change);
   ``tracks_subselection`` (fine-tuned on the mined tracks with anchor subselection, BatchNorm
   frozen, from the source) and ``bn_tracks_subselection`` (the same from ``bn_stats``).
   AP (pycocotools; IoU 0.7 car, 0.5 pedestrian / cyclist) and KITTI R40 (moderate).

Writes OUT/adaptation.json, OUT/ap_curves.png, OUT/detections_real.png (source above,
adapted below, ground truth in white, on the real frame 0001/000010) and
OUT/mined_tracks_real.png (what the adaptation learns from: the mined frame with the most
positive boxes, positives in colour, ignore boxes in white, the background mask tinted blue). The evaluation set is
tiny (6 images), so the figures say whether anything moves, not how much.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime as dt  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from fleetmine.adaptation.adapt import parse_class_map  # noqa: E402
from fleetmine.adaptation.data import DetectionSample  # noqa: E402
from fleetmine.adaptation.drawing import draw_detections, save_png  # noqa: E402
from fleetmine.adaptation.engine import TrainConfig, detect, reestimate_batchnorm, train  # noqa: E402
from fleetmine.adaptation.experiment import ExperimentConfig, source_checkpoint  # noqa: E402
from fleetmine.adaptation.labelled import kitti_samples  # noqa: E402
from fleetmine.adaptation.metrics import kitti_ap  # noqa: E402
from fleetmine.adaptation.mined import mined_samples  # noqa: E402
from fleetmine.samples import WORLD  # noqa: E402
from fleetmine.adaptation.model import load_detector, save_detector  # noqa: E402
from fleetmine.adaptation.subselect import SubselectionRules  # noqa: E402
from fleetmine.adaptation.summary import SetupResult, curve_point, write_summary  # noqa: E402
from fleetmine.core.errors import FleetmineError  # noqa: E402

EVAL_SET = "kitti_tracking_left_0001_0016"
FIGURE_FRAME = "0001/000010"


def _args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--real", type=Path, default=Path("../shared/data/real"))
    p.add_argument("--work", type=Path, default=Path("benchmark-adaptation/work"),
                   help="the synthetic benchmark's cache (source.pt) and this script's drives / mining")
    p.add_argument("--weights", type=Path, help="source detector (default WORK/source.pt)")
    p.add_argument("--class-map", help="'coco' or NAME=CLASS,... for the outputs of a --weights checkpoint")
    p.add_argument("--out", type=Path, default=Path("benchmark-adaptation-real"))
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--lr", type=float, default=5e-5)
    p.add_argument("--eval-every", type=int, default=50)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--remine", action="store_true", help="mine again even when the mined output exists")
    return p.parse_args(argv)


def _p_row(calib: Path, key: str) -> str:
    for line in calib.read_text().splitlines():
        if line.startswith(key + ":"):
            return line.split(":", 1)[1].strip()
    raise SystemExit(f"{calib}: no {key} row")


def _raw_drive(base: Path, date: str, number: int, left: list[Path], right: list[Path], times_s: list[float],
               calib: Path, size: tuple[int, int]) -> Path:
    """A KITTI Raw ``_sync`` drive of symlinks to real stereo pairs (calibration from P2 / P3)."""
    drive = base / date / f"{date}_drive_{number:04d}_sync"
    start = dt.datetime.strptime(date, "%Y_%m_%d").replace(hour=12)
    w, h = size
    (base / date).mkdir(parents=True, exist_ok=True)
    (base / date / "calib_cam_to_cam.txt").write_text(
        "R_rect_00: 1 0 0 0 1 0 0 0 1\n"
        f"S_rect_02: {w:.6e} {h:.6e}\nP_rect_02: {_p_row(calib, 'P2')}\n"
        f"S_rect_03: {w:.6e} {h:.6e}\nP_rect_03: {_p_row(calib, 'P3')}\n")
    for folder, files in (("image_02", left), ("image_03", right)):
        data = drive / folder / "data"
        data.mkdir(parents=True, exist_ok=True)
        for i, src in enumerate(files):
            link = data / f"{i:010d}.png"
            if not link.exists():
                link.symlink_to(src.resolve())
        stamps = [(start + dt.timedelta(seconds=t)).strftime("%Y-%m-%d %H:%M:%S.%f") + "000" for t in times_s]
        (drive / folder / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    return drive


def _drives(real: Path, work: Path) -> list[Path]:
    import cv2

    base = work / "real_raw"
    out = []
    seq = real / "kitti_odometry_color_seq02_20f" / "sequences" / "02"
    if seq.is_dir():
        left = sorted((seq / "image_2").glob("*.png"))
        right = [seq / "image_3" / p.name for p in left]
        times = [float(v) for v in (seq / "times.txt").read_text().split()[: len(left)]]
        h, w = cv2.imread(str(left[0])).shape[:2]
        out.append(_raw_drive(base, "2011_10_03", 2, left, right, times, seq / "calib.txt", (w, h)))
    demo = real / "kitti_object_stereo_rcnn_demo" / "demo"
    if demo.is_dir():
        h, w = cv2.imread(str(demo / "left.png")).shape[:2]
        out.append(_raw_drive(base, "2011_09_26", 9000, [demo / "left.png"], [demo / "right.png"], [0.0],
                              demo / "calib.txt", (w, h)))
    return out


def _mine(drives: list[Path], work: Path, remine: bool) -> tuple[list[DetectionSample], dict]:
    from fleetmine.ingest import ingest_path
    from fleetmine.mining import mine_recording

    samples: list[DetectionSample] = []
    stats: dict[str, object] = {}
    for drive in drives:
        name = drive.name
        rec = work / f"real_{name}.mcap"
        if not rec.is_file():
            ingest_path(drive, rec, vehicle="kitti", overwrite=True)
        mined = work / f"real_{name}_mined"
        if remine or not (mined / "collection").is_dir():
            result = mine_recording(rec, mined, overwrite=True)
            s = result.statistics
            stats[name] = {"frames": s.frames, "proposals": s.proposals, "tracks": s.tracks, "known": s.known,
                           "unknown": s.unknown}
        else:  # reused: the counts from the mining summary written beside it
            import json

            summary = mined / f"{rec.stem}.mining.json"
            counts = json.loads(summary.read_text()).get("statistics", {}) if summary.is_file() else {}
            stats[name] = {"note": "mined output reused (--remine to mine again)",
                           **{k: counts[k] for k in ("frames", "proposals", "tracks", "known", "unknown") if k in counts}}
        try:
            part = mined_samples(rec, mined / "collection")
        except FleetmineError as err:
            stats[name] = {**stats[name], "samples_error": str(err)}  # type: ignore[dict-item]
            continue
        samples += part
        counts: dict[str, int] = {}
        for s in part:
            for c in s.classes:
                counts[c] = counts.get(c, 0) + 1
        stats[name] = {**stats[name], "frames_used": len(part), "positives": counts,  # type: ignore[dict-item]
                       "ignore_boxes": int(sum(len(s.ignore_boxes) for s in part))}
    return samples, stats


def _point(detector, evaluation, step: int) -> dict:
    point = curve_point(detector, evaluation, step)
    dets = detect(detector, [s.image for s in evaluation], score_threshold=0.01)
    point["kitti_r40_moderate"] = {c: _clean(kitti_ap(evaluation, dets, c)["moderate"]) for c in detector.classes}
    return point


def _clean(v: float) -> float | None:
    return None if math.isnan(v) else round(v, 4)


def _figure(before, after, sample: DetectionSample, path: Path) -> Path:
    rows = []
    for det in (before, after):
        d = detect(det, [sample.image], score_threshold=0.3)[0]
        rows.append(draw_detections(sample.image, d, classes=list(det.classes), truth=sample, threshold=0.3))
    return save_png(path, np.concatenate(rows, axis=0))


def _mined_figure(samples: list[DetectionSample], path: Path) -> Path:
    """The mined frame with the most positives: positive track boxes in colour, ignore boxes
    (unknown tracks, other classes, predicted boxes) in white, ground / tall-structure mask tinted."""
    from fleetmine.adaptation.engine import Detections

    best = max(samples, key=lambda s: (len(s.boxes), len(s.ignore_boxes)))
    image = best.image.copy()
    if best.neg_mask is not None:
        tint = np.array([40, 110, 255], np.float32)  # background (ground / tall structure) tinted blue
        image[best.neg_mask] = (0.55 * image[best.neg_mask] + 0.45 * tint).astype(np.uint8)
    boxes = Detections(boxes=best.boxes, scores=np.ones(len(best.boxes), np.float32), classes=best.classes)
    ignore = DetectionSample(key=best.key, image=image, boxes=np.asarray(best.ignore_boxes, np.float32).reshape(-1, 4),
                             classes=("ignore",) * len(np.asarray(best.ignore_boxes).reshape(-1, 4)))
    return save_png(path, draw_detections(image, boxes, classes=["car", "pedestrian", "cyclist"], truth=ignore,
                                          threshold=0.0))


def main(argv: list[str] | None = None) -> int:
    import torch

    args = _args(argv)
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    args.work.mkdir(parents=True, exist_ok=True)
    source = args.weights or source_checkpoint(dataclasses.replace(ExperimentConfig(), threads=args.threads), args.work,
                                               world=WORLD, progress=lambda w, d, n: None)
    drives = _drives(args.real, args.work)
    if not drives:
        print(f"no real KITTI stereo under {args.real}", file=sys.stderr)
        return 2
    mined, stats = _mine(drives, args.work, args.remine)
    evaluation = kitti_samples(args.real / EVAL_SET)
    class_map = parse_class_map(args.class_map)
    load = lambda path: load_detector(path, class_map=class_map)  # noqa: E731
    src = load(source)
    results = [SetupResult(name="source", description="synthetic source detector (domain A labels), not adapted",
                           curve=(_point(src, evaluation, 0),))]
    adapted = None
    if mined:
        bn = load(source)
        reestimate_batchnorm(bn, [s.image for s in mined])
        bn_path = save_detector(bn, args.out / "work_bn.pt")
        results.append(SetupResult(name="bn_stats", description="BatchNorm statistics re-estimated on the mined real "
                                   "frames, weights unchanged", curve=(_point(bn, evaluation, 0),)))
        for name, start_from in (("tracks_subselection", source), ("bn_tracks_subselection", bn_path)):
            t0 = time.perf_counter()
            det = load(start_from)
            run = train(det, [mined], TrainConfig(steps=args.steps, lr=args.lr, subselection=SubselectionRules(),
                                                  seed=args.seed, eval_every=args.eval_every, threads=args.threads,
                                                  freeze_bn=True),
                        evaluate=lambda d, s: _point(d, evaluation, s))
            results.append(SetupResult(name=name, description=f"fine-tuned {args.steps} steps on the mined real tracks "
                                       f"with subselection, from {'bn_stats' if 'bn' in name else 'source'}",
                                       curve=run.curve, seconds=time.perf_counter() - t0))
            adapted = det
        bn_path.unlink(missing_ok=True)
    figure = None
    frame = next((s for s in evaluation if s.key == FIGURE_FRAME), evaluation[0])
    if adapted is not None:
        figure = _figure(src, adapted, frame, args.out / "detections_real.png")
        _mined_figure(mined, args.out / "mined_tracks_real.png")
    gt = {c: sum(x == c for s in evaluation for x in s.classes) for c in src.classes}
    write_summary(args.out, src.classes, results, seconds=time.perf_counter() - start,
                  extra={"source": str(source), "mining": stats, "eval_set": EVAL_SET, "eval_images": len(evaluation),
                         "eval_objects": gt, "mined_frames": len(mined),
                         "mined_positives": int(sum(len(s.boxes) for s in mined)),
                         "figure": None if figure is None else figure.name})
    print(f"\nREAL KITTI: mined {len(mined)} frames; per drive: {stats}")
    print(f"evaluation: {len(evaluation)} real labelled images of {EVAL_SET}, objects {gt}")
    print(f"\n{'setup':24s} {'step':>5s} " + " ".join(f"{c:>10s}" for c in src.classes) + "   KITTI R40 moderate")
    for r in results:
        for p in r.curve:
            ap = " ".join(f"{(p['ap'][c] if p['ap'][c] is not None else float('nan')):10.3f}" for c in src.classes)
            print(f"{r.name:24s} {p['step']:5d} {ap}   {p['kitti_r40_moderate']}")
    print(f"\nwhole run {time.perf_counter() - start:.0f} s; summary {args.out / 'adaptation.json'}"
          + (f", figure {figure}" if figure else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
