"""The paper's fine-tuning experiment on the synthetic world with a domain gap.

A source detector is trained on labelled drives of domain A, then adapted to domain B without B's
labels using tracks mined from B's drives, and evaluated on held-out labelled B drives. Setups
(each an AP curve vs update steps, all starting from the same source checkpoint):

* ``source_only``: no adaptation; ``bn_stats``: only BatchNorm statistics re-estimated on B's
  unlabelled frames (every fine-tuning setup keeps BatchNorm statistics frozen, so their
  differences come from their labels); ``gt_upper_bound``: B's ground truth, stock labels;
* ``self_detections``: the source detector's own B detections above a confidence tuned on A's
  validation frames (best F1), stock labels (the paper's baseline);
* ``tracks_stock``: the mined B tracks with stock labels (what subselection is measured against);
* ``tracks_subselection``: the mined tracks with anchor subselection (the paper's method);
* ``joint``: the same plus A's labels, each step's image drawn from either with p = 0.5;
* ``negatives1`` / ``negatives2``: the ablations of ``subselect.SubselectionRules``.

The drives come from the ``world`` the caller hands in (``ExperimentWorld``; the benchmark and the
tests hand in ``fleetmine.samples.WORLD``): adaptation does not import the synthetic world.
"""

from __future__ import annotations

import logging
import pickle
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fleetmine.adaptation.data import DetectionSample, synthetic_samples
from fleetmine.adaptation.engine import TrainConfig, detect, reestimate_batchnorm, train
from fleetmine.adaptation.metrics import iou_for
from fleetmine.adaptation.model import build_detector, load_detector, save_detector
from fleetmine.adaptation.subselect import SubselectionRules
from fleetmine.adaptation.summary import SetupResult, curve_point, write_summary

__all__ = ["SETUPS", "ExperimentConfig", "ExperimentWorld", "run_experiment", "source_checkpoint"]

log = logging.getLogger(__name__)

SETUPS = {
    "source_only": "source detector (domain A labels), not adapted",
    "bn_stats": "source detector with BatchNorm statistics re-estimated on B's unlabelled frames, weights unchanged",
    "gt_upper_bound": "fine-tuned on domain B ground truth (upper bound)",
    "self_detections": "fine-tuned on the source detector's own B detections above a tuned confidence, stock labels",
    "tracks_stock": "fine-tuned on mined B tracks, stock anchor labels (no subselection)",
    "tracks_subselection": "fine-tuned on mined B tracks with anchor subselection (the paper's method)",
    "joint": "tracks + subselection, jointly with domain A labels (p = 0.5 each)",
    "negatives1": "tracks + subselection, negatives also from the potential-object region",
    "negatives2": "tracks + subselection, unknown tracks not ignored",
}


@dataclass(frozen=True, kw_only=True)
class ExperimentConfig:
    """Sizes, seeds and steps of the experiment (defaults: the benchmark's full run).

    Seeds: A drives train the source detector (``source_val_seeds`` tune the self-detection
    confidence); B train drives are mined (their labels are used only by ``gt_upper_bound``);
    ``target_eval_seeds`` are held out for every reported AP.
    """

    source_domain: str = "default"
    target_domain: str = "overcast_blue"
    size: str = "small"
    frames: int = 40
    frame_step: int = 2
    mined_step: int = 1
    eval_min_height_px: float = 8.0
    source_seeds: tuple[int, ...] = (11, 12, 13, 14)
    source_val_seeds: tuple[int, ...] = (15,)
    target_train_seeds: tuple[int, ...] = (21, 22, 23)
    target_eval_seeds: tuple[int, ...] = (41, 42, 43)
    source_steps: int = 1000
    source_lr: float = 1e-3
    adapt_steps: int = 200
    adapt_lr: float = 5e-5
    freeze_bn: bool = True
    start_from_bn_stats: bool = False
    eval_every: int = 50
    setups: tuple[str, ...] = tuple(SETUPS)
    seed: int = 0
    threads: int = 1


Progress = Callable[[str, int, int], None]  # (what, done, total)


def _cached(path: Path, make: Callable[[], object]) -> object:
    if path.is_file():
        with path.open("rb") as fh:
            return pickle.load(fh)
    value = make()
    tmp = path.with_name(f".{path.name}.partial")
    with tmp.open("wb") as fh:
        pickle.dump(value, fh, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(path)
    return value


class ExperimentWorld(Protocol):
    """Seeded labelled drives (``fleetmine.samples.WORLD`` is one): ``generate`` returns a drive whose
    frames carry their ground-truth objects; ``record`` writes it as a unified MCAP + GT folder."""

    def generate(self, *, kind: str, frames: int, seed: int, size: str, domain: str) -> Any: ...

    def record(self, drive: Any, mcap: Path, gt_dir: Path) -> None: ...


def _labelled(config: ExperimentConfig, world: ExperimentWorld, seeds: Sequence[int], domain: str,
              min_height_px: float = 6.0) -> list[DetectionSample]:
    out: list[DetectionSample] = []
    for seed in seeds:
        drive = world.generate(kind="kitti", frames=config.frames, seed=seed, size=config.size, domain=domain)
        out += synthetic_samples(drive, step=config.frame_step, min_height_px=min_height_px)
    return out


def _mined(config: ExperimentConfig, world: ExperimentWorld, work: Path
           ) -> tuple[list[DetectionSample], list[DetectionSample], dict]:
    """(mined samples, GT samples of the same frames, mining statistics) of the B train drives."""
    from fleetmine.adaptation.labelled import ground_truth_samples
    from fleetmine.adaptation.mined import mined_samples
    from fleetmine.mining import mine_recording

    mined, gt, stats = [], [], {}
    for seed in config.target_train_seeds:
        drive = world.generate(kind="kitti", frames=config.frames, seed=seed, size=config.size,
                               domain=config.target_domain)
        name = f"b_{config.target_domain}_{seed}"
        rec, gt_dir, mined_dir = work / f"{name}.mcap", work / f"{name}_gt", work / f"{name}_mined"
        if not rec.exists():
            world.record(drive, rec, gt_dir)
        if not mined_dir.exists():
            result = mine_recording(rec, mined_dir, overwrite=True)
            stats[seed] = {"tracks": result.statistics.tracks, "known": result.statistics.known,
                           "unknown": result.statistics.unknown}
        mined += mined_samples(rec, mined_dir / "collection", step=config.mined_step)
        gt += ground_truth_samples(rec, gt_dir, step=config.mined_step)
    return mined, gt, stats


def _f1_threshold(detector, samples: Sequence[DetectionSample]) -> float:
    """The confidence with the best F1 (greedy IoU matching per class) on labelled ``samples``."""
    from fleetmine.core.geometry import box_iou_matrix

    dets = detect(detector, [s.image for s in samples], score_threshold=0.05)
    best, best_f1 = 0.5, -1.0
    for thr in np.arange(0.3, 0.96, 0.05):
        tp = fp = n_gt = 0
        for s, d in zip(samples, dets):
            n_gt += len(s.boxes)
            keep = d.scores >= thr
            boxes, classes = d.boxes[keep], [c for c, k in zip(d.classes, keep) if k]
            used = np.zeros(len(s.boxes), bool)
            for box, cls in zip(boxes, classes):
                ious = box_iou_matrix(box[None], s.boxes)[0] if len(s.boxes) else np.zeros(0)
                ok = [i for i in np.argsort(-ious) if not used[i] and s.classes[i] == cls and ious[i] >= iou_for(cls)]
                if ok:
                    used[ok[0]] = True
                    tp += 1
                else:
                    fp += 1
        f1 = 2 * tp / max(2 * tp + fp + (n_gt - tp), 1)
        if f1 > best_f1:
            best, best_f1 = float(thr), f1
    return round(best, 2)


def _self_samples(detector, samples: Sequence[DetectionSample], threshold: float) -> list[DetectionSample]:
    dets = detect(detector, [s.image for s in samples], score_threshold=threshold)
    return [DetectionSample(key=s.key, image=s.image, boxes=d.boxes, classes=d.classes) for s, d in zip(samples, dets)]


def _source(config: ExperimentConfig, work: Path, data_a: list[DetectionSample], progress: Progress | None) -> Path:
    path = work / "source.pt"
    if path.is_file():
        return path
    detector = build_detector(seed=config.seed)
    cb = None if progress is None else (lambda p: progress(f"source loss {p.loss:.3f}", p.step, p.total))
    train(detector, [data_a], TrainConfig(steps=config.source_steps, lr=config.source_lr, seed=config.seed,
                                          checkpoint_dir=work / "source_ckpt", checkpoint_every=250,
                                          threads=config.threads), progress=cb)
    return save_detector(detector, path)


def source_checkpoint(config: ExperimentConfig, work_dir: str | Path, *, world: ExperimentWorld,
                      progress: Progress | None = None) -> Path:
    """The source detector of ``config`` (trained on A's labels), cached as ``work_dir/source.pt``."""
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    if (work / "source.pt").is_file():
        return work / "source.pt"
    import torch

    torch.set_num_threads(config.threads)
    tag = f"{config.size}_{config.frames}_{config.frame_step}"
    data_a = _cached(work / f"a_{tag}.pkl", lambda: _labelled(config, world, config.source_seeds, config.source_domain))
    return _source(config, work, data_a, progress)


def run_experiment(config: ExperimentConfig, work_dir: str | Path, out_dir: str | Path, *, world: ExperimentWorld,
                   progress: Progress | None = None) -> list[SetupResult]:
    """Run every setup of ``config.setups`` on drives of ``world``; writes ``out_dir/adaptation.json``
    and the plot. Rendered samples, mined drives and the source checkpoint are cached in ``work_dir``."""
    import torch

    torch.set_num_threads(config.threads)
    start = time.perf_counter()
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    tag = f"{config.size}_{config.frames}_{config.frame_step}"
    btag = f"{config.target_domain}_{tag}_{config.mined_step}_{config.eval_min_height_px:g}"
    data_a = _cached(work / f"a_{tag}.pkl", lambda: _labelled(config, world, config.source_seeds, config.source_domain))
    val_a = _cached(work / f"aval_{tag}.pkl", lambda: _labelled(config, world, config.source_val_seeds, config.source_domain))
    seeds = "-".join(map(str, config.target_eval_seeds))
    eval_b = _cached(work / f"beval_{btag}_{seeds}.pkl", lambda: _labelled(config, world, config.target_eval_seeds, config.target_domain,
                                                                   config.eval_min_height_px))
    mined_b, gt_b, stats = _cached(work / f"bmined_{btag}.pkl", lambda: _mined(config, world, work))
    source = _source(config, work, data_a, progress)
    src = load_detector(source)
    threshold = _f1_threshold(src, val_a)
    source_point = curve_point(src, eval_b, 0)
    source_on_a = curve_point(src, val_a, 0)
    start_point, start_ckpt = source_point, source
    if config.start_from_bn_stats:  # every fine-tuning setup starts from the BN-adapted source
        adapted = load_detector(source)
        reestimate_batchnorm(adapted, [s.image for s in mined_b])
        start_ckpt = save_detector(adapted, work / "source_bn.pt")
        start_point = curve_point(adapted, eval_b, 0)
    rules = SubselectionRules()
    plans = {
        "gt_upper_bound": ([gt_b], None), "self_detections": ([_self_samples(src, gt_b, threshold)], None),
        "tracks_stock": ([mined_b], None), "tracks_subselection": ([mined_b], rules),
        "joint": ([mined_b, data_a], rules), "negatives1": ([mined_b], SubselectionRules.named("negatives1")),
        "negatives2": ([mined_b], SubselectionRules.named("negatives2")),
    }
    steps = sorted({0, *range(config.eval_every or config.adapt_steps, config.adapt_steps + 1,
                              config.eval_every or config.adapt_steps), config.adapt_steps})
    results = []
    for name in config.setups:
        t0 = time.perf_counter()
        if name == "source_only":
            curve = tuple({**source_point, "step": s} for s in steps)
        elif name == "bn_stats":
            detector = load_detector(source)
            reestimate_batchnorm(detector, [s.image for s in mined_b])
            point = curve_point(detector, eval_b, 0)
            curve = tuple({**point, "step": s} for s in steps)
        else:
            datasets, rule = plans[name]
            detector = load_detector(start_ckpt)
            cb = None if progress is None else (lambda p, n=name: progress(f"{n} loss {p.loss:.3f}", p.step, p.total))
            run = train(detector, datasets, TrainConfig(steps=config.adapt_steps, lr=config.adapt_lr, subselection=rule,
                                                        seed=config.seed, eval_every=config.eval_every,
                                                        threads=config.threads, freeze_bn=config.freeze_bn),
                        progress=cb, evaluate=lambda d, s: start_point if s == 0 else curve_point(d, eval_b, s))
            curve = run.curve
        results.append(SetupResult(name=name, description=SETUPS[name], curve=tuple(curve),
                                   seconds=time.perf_counter() - t0))
    extra = {"config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in config.__dict__.items()},
             "self_detection_threshold": threshold, "source_on_domain_a": source_on_a, "mining": stats,
             "data": {"source_frames": len(data_a), "mined_frames": len(mined_b), "eval_frames": len(eval_b),
                      "mined_positives": int(sum(len(s.boxes) for s in mined_b)),
                      "gt_positives": int(sum(len(s.boxes) for s in gt_b))}}
    write_summary(out_dir, src.classes, results, seconds=time.perf_counter() - start, extra=extra)
    return results


def quick_config() -> ExperimentConfig:
    """A minutes-sized variant for tests (tiny drives, few steps)."""
    return replace(ExperimentConfig(), frames=12, frame_step=3, mined_step=3, source_seeds=(11, 12), source_val_seeds=(15,),
                   target_train_seeds=(21,), target_eval_seeds=(31,), source_steps=40, adapt_steps=10, eval_every=5)
