"""``fleetmine adapt`` as a library call: frozen ``AdaptConfig`` -> ``adapt`` -> outputs in a folder.

Writes ``OUT/detector.pt`` (the adapted checkpoint), ``OUT/adaptation.json`` (one setup, named by
the variant) and ``OUT/ap_curves.png``; training checkpoints go to ``OUT/checkpoints/last.pt`` and
a run started again over the same ``OUT`` resumes there.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from fleetmine.adaptation.data import DetectionSample
from fleetmine.adaptation.engine import Progress, TrainConfig, train
from fleetmine.adaptation.model import DEFAULT_CLASSES, build_detector, load_detector, save_detector
from fleetmine.adaptation.subselect import SubselectionRules
from fleetmine.adaptation.summary import SetupResult, curve_point, write_summary
from fleetmine.core.errors import AdaptationError

__all__ = ["VARIANTS", "AdaptConfig", "AdaptResult", "adapt", "load_data_spec"]

VARIANTS = {"full": "tracks_subselection", "negatives1": "negatives1", "negatives2": "negatives2", "none": "tracks_stock"}


@dataclass(frozen=True, kw_only=True)
class AdaptConfig:
    """One adaptation run.

    Attributes:
        mined: recordings whose tracks are in ``collection`` (subselection applies to them).
        collection: the track collection folder (``fleetmine mine -o DIR`` writes DIR/collection).
        labelled: labelled data specs for joint training (``REC.mcap:GT_DIR`` or a KITTI folder).
        evaluation: labelled data specs for the AP curve (none: no curve).
        weights: the checkpoint to start from (None: a fresh tiny detector).
        class_map: checkpoint category -> fleetmine class (e.g. COCO person -> pedestrian).
        variant: ``full`` subselection, ``negatives1``, ``negatives2`` or ``none`` (stock labels).
        frame_step: use every n-th mined frame.
    """

    out: Path
    mined: tuple[Path, ...] = ()
    collection: Path | None = None
    labelled: tuple[str, ...] = ()
    evaluation: tuple[str, ...] = ()
    weights: Path | None = None
    class_map: Mapping[str, str] | None = None
    variant: str = "full"
    frame_step: int = 1
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise AdaptationError(f"unknown variant {self.variant!r}; use one of {', '.join(VARIANTS)}.")
        if self.mined and self.collection is None:
            raise AdaptationError("mined recordings need the track collection they were mined into (collection=).")
        if not self.mined and not self.labelled:
            raise AdaptationError("the training set is empty: give mined recordings or labelled data.")


@dataclass(frozen=True, kw_only=True)
class AdaptResult:
    detector: Path
    summary: Path
    setup: SetupResult


def load_data_spec(spec: str) -> list[DetectionSample]:
    """``REC.mcap:GT_DIR`` (synthetic ground truth) or a KITTI tracking / object folder."""
    from fleetmine.adaptation.labelled import ground_truth_samples, kitti_samples

    head, sep, tail = spec.partition(".mcap:")
    if sep:
        return ground_truth_samples(head + ".mcap", tail)
    if Path(spec).is_dir():
        return kitti_samples(spec)
    raise AdaptationError(f"labelled data {spec!r} is neither REC.mcap:GT_DIR nor a KITTI folder.")


def _datasets(config: AdaptConfig) -> tuple[list[list[DetectionSample]], list[DetectionSample]]:
    from fleetmine.adaptation.mined import mined_samples

    mined: list[DetectionSample] = []
    for rec in config.mined:
        mined += mined_samples(rec, config.collection, step=config.frame_step)  # type: ignore[arg-type]
    sets = [mined] if mined else []
    for spec in config.labelled:
        sets.append(load_data_spec(spec))
    if not any(sets):
        raise AdaptationError("the training set is empty: the mined recordings and labelled data gave no frames.")
    evaluation = [s for spec in config.evaluation for s in load_data_spec(spec)]
    return sets, evaluation


def adapt(config: AdaptConfig, *, progress: Callable[[Progress], None] | None = None) -> AdaptResult:
    """Adapt (or train) a detector as ``config`` says and write the outputs."""
    start = time.perf_counter()
    sets, evaluation = _datasets(config)
    if config.weights is not None:
        detector = load_detector(config.weights, class_map=config.class_map)
    else:
        detector = build_detector(DEFAULT_CLASSES, seed=config.train.seed)
    rules = None if config.variant == "none" else SubselectionRules.named(config.variant)
    train_config = TrainConfig(**{**config.train.__dict__, "subselection": rules,
                                  "checkpoint_dir": config.out / "checkpoints"})
    evaluate = (lambda d, s: curve_point(d, evaluation, s)) if evaluation else None
    run = train(detector, sets, train_config, progress=progress, evaluate=evaluate)
    out = save_detector(detector, config.out / "detector.pt")
    name = VARIANTS[config.variant] if config.mined else "labelled"
    desc = (f"{run.steps} steps on {sum(len(s) for s in sets)} frames ({len(config.mined)} mined recordings, "
            f"{len(config.labelled)} labelled sets), variant {config.variant}")
    setup = SetupResult(name=name, description=desc, curve=run.curve, seconds=run.seconds,
                        extra={"losses": list(run.losses), "resumed_from": run.resumed_from})
    summary = write_summary(config.out, detector.classes, [setup], seconds=time.perf_counter() - start,
                            extra={"detector": out.name})
    return AdaptResult(detector=out, summary=summary, setup=setup)


def parse_class_map(text: str | None) -> dict[str, str] | None:
    """``"person=pedestrian,car=car"`` -> mapping; ``coco`` -> the paper's COCO mapping."""
    from fleetmine.adaptation.model import COCO_TO_CLASSES

    if not text:
        return None
    if text == "coco":
        return dict(COCO_TO_CLASSES)
    pairs: Sequence[str] = [p for p in text.split(",") if p.strip()]
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise AdaptationError(f"class map entry {pair!r} is not NAME=CLASS.")
        out[key.strip()] = value.strip()
    return out
