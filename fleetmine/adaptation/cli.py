"""``fleetmine adapt``, ``fleetmine eval detection`` and ``fleetmine detect`` (thin: stage API calls)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from fleetmine.core.cli import eval_group
from fleetmine.core.errors import FleetmineError

__all__ = ["register"]

console = Console()


def _fail(err: Exception) -> typer.Exit:
    from rich.markup import escape

    Console(stderr=True).print(f"[red]error:[/red] {escape(str(err))}")
    return typer.Exit(code=1)


def _bar() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=console, transient=False)


def adapt_command(
    mined: list[Path] = typer.Option([], "--mined", help="Mined recording (repeatable); its tracks are in --collection."),
    collection: Path | None = typer.Option(None, "--collection", help="Track collection folder (fleetmine mine -o DIR -> DIR/collection)."),
    labelled: list[str] = typer.Option([], "--labelled", help="Labelled data for joint training: REC.mcap:GT_DIR, COCO ANN.json[:IMAGES] or a KITTI folder."),
    evaluation: list[str] = typer.Option([], "--eval", help="Labelled data for the AP curve: REC.mcap:GT_DIR, COCO ANN.json[:IMAGES] or a KITTI folder."),
    new_classes_from: Path | None = typer.Option(None, "--new-classes-from",
                                                 help="Discovery folder (fleetmine discover -o DIR): learn new classes from its clusters."),
    cluster: list[str] = typer.Option([], "--cluster",
                                      help="ID=NAME: cluster ID of --new-classes-from becomes class NAME (repeatable; clusters may share a name)."),
    keep_known: bool = typer.Option(False, "--keep-known", help="New classes: keep the known classes' outputs too."),
    coco_class_map: str | None = typer.Option(None, "--coco-class-map", help="COCO labelled data: CATEGORY=CLASS,... (default person, car, bicycle)."),
    weights: Path | None = typer.Option(None, "--weights", help="Detector checkpoint to start from (default: a fresh tiny detector)."),
    class_map: str | None = typer.Option(None, "--class-map", help="'coco' or NAME=CLASS,... for the checkpoint's outputs."),
    variant: str = typer.Option("full", help="Subselection: full, negatives1, negatives2 or none (stock labels)."),
    steps: int = typer.Option(300, help="Update steps (one image each)."),
    lr: float = typer.Option(1e-4, help="Adam learning rate (x0.1 for the last third)."),
    eval_every: int = typer.Option(100, help="Steps between AP evaluations (0: start and end only)."),
    frame_step: int = typer.Option(1, help="Use every n-th mined frame."),
    seed: int = typer.Option(0, help="Sampling, augmentation and initialisation seed."),
    threads: int = typer.Option(2, help="Torch threads."),
    resume: bool = typer.Option(True, help="Resume from OUT/checkpoints/last.pt when it exists."),
    out: Path = typer.Option(..., "-o", "--out", help="Output folder: detector.pt, adaptation.json, ap_curves.png."),
) -> None:
    """Adapt a detector with mined tracks (anchor subselection) and/or labelled data; AP curve on --eval."""
    from fleetmine.adaptation.adapt import AdaptConfig, adapt, parse_class_map
    from fleetmine.adaptation.categories import parse_cluster_names
    from fleetmine.adaptation.engine import TrainConfig

    try:
        config = AdaptConfig(out=out, mined=tuple(mined), collection=collection, labelled=tuple(labelled),
                             evaluation=tuple(evaluation), weights=weights, class_map=parse_class_map(class_map),
                             variant=variant, frame_step=frame_step, new_classes=parse_cluster_names(cluster),
                             discovery=new_classes_from, keep_known=keep_known,
                             labelled_class_map=parse_class_map(coco_class_map),
                             train=TrainConfig(steps=steps, lr=lr, eval_every=eval_every, seed=seed, threads=threads,
                                               resume=resume))
        with _bar() as bar:
            task = bar.add_task("training", total=steps)
            result = adapt(config, progress=lambda p: bar.update(task, completed=p.step,
                                                                  description=f"training  loss {p.loss:.3f}"))
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    console.print(_curve_table(result.setup))
    console.print(f"detector {result.detector}\nsummary  {result.summary}")
    _report(out)


def _report(folder: Path) -> None:
    """The HTML report beside the outputs (``fleetmine report``)."""
    from fleetmine.report.cli import write_stage_report

    try:
        write_stage_report(console, folder, folder / "report.html")
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err


def _fmt(value: float | None) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.3f}"


def _curve_table(setup) -> Table:
    classes = list(setup.curve[0]["ap"]) if setup.curve else []
    table = Table("step", *classes, "mAP", title=f"{setup.name}: AP on the evaluation set (IoU 0.7 car, 0.5 others)")
    for point in setup.curve:
        table.add_row(str(point["step"]), *(_fmt(point["ap"][c]) for c in classes), _fmt(point["map"]))
    return table


def eval_detection(
    data: list[str] = typer.Argument(..., help="Labelled data: REC.mcap:GT_DIR (synthetic), COCO ANN.json[:IMAGES] or a KITTI folder."),
    weights: Path = typer.Option(..., "--weights", help="Detector checkpoint."),
    class_map: str | None = typer.Option(None, "--class-map", help="'coco' or NAME=CLASS,..."),
    coco_class_map: str | None = typer.Option(None, "--coco-class-map", help="COCO labelled data: CATEGORY=CLASS,..."),
    json_out: Path | None = typer.Option(None, "--json", help="Also write the figures as JSON here."),
) -> None:
    """AP per class (pycocotools; IoU 0.7 car, 0.5 others) and KITTI easy / moderate / hard (R40)."""
    from fleetmine.adaptation.adapt import load_data_spec, parse_class_map
    from fleetmine.adaptation.engine import detect
    from fleetmine.adaptation.metrics import coco_ap, kitti_ap
    from fleetmine.adaptation.model import load_detector

    try:
        detector = load_detector(weights, class_map=parse_class_map(class_map))
        extra = [c for c in detector.classes if c not in ("car", "pedestrian", "cyclist")]  # e.g. new categories
        samples = [s for spec in data for s in load_data_spec(spec, extra_classes=extra,
                                                              class_map=parse_class_map(coco_class_map))]
        dets = detect(detector, [s.image for s in samples], score_threshold=0.01)
        coco = coco_ap(samples, dets, detector.classes)
        kitti = {c: kitti_ap(samples, dets, c) for c in detector.classes}
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    table = Table("class", "AP (COCO-style)", "KITTI easy", "KITTI moderate", "KITTI hard", "GT boxes",
                  title=f"{len(samples)} images, {weights.name} (KITTI: R40)")
    for c in detector.classes:
        n = sum(cls == c for s in samples for cls in s.classes)
        table.add_row(c, _fmt(coco[c]), *(_fmt(kitti[c][d]) for d in ("easy", "moderate", "hard")), str(n))
    console.print(table)
    if json_out is not None:
        def clean(v: float) -> float | None:
            return None if math.isnan(v) else v

        json_out.write_text(json.dumps({"images": len(samples), "ap": {c: clean(v) for c, v in coco.items()},
                                        "kitti_r40": {c: {d: clean(v) for d, v in k.items()} for c, k in kitti.items()}},
                                       indent=2) + "\n")


def detect_command(
    recording: Path = typer.Argument(..., help="Unified MCAP recording."),
    weights: Path = typer.Option(..., "--weights", help="Detector checkpoint."),
    class_map: str | None = typer.Option(None, "--class-map", help="'coco' or NAME=CLASS,..."),
    camera: str | None = typer.Option(None, "--camera", help="Camera (default: the first)."),
    threshold: float = typer.Option(0.5, help="Minimum detection score."),
    out: Path | None = typer.Option(None, "-o", "--out", help="Sidecar path (default REC.detections.mcap)."),
    overwrite: bool = typer.Option(False, help="Replace an existing sidecar."),
) -> None:
    """Detect objects in every frame; write them as a foxglove.ImageAnnotations sidecar MCAP."""
    from fleetmine.adaptation.adapt import parse_class_map
    from fleetmine.adaptation.model import load_detector
    from fleetmine.adaptation.sidecar import write_detections

    try:
        detector = load_detector(weights, class_map=parse_class_map(class_map))
        with _bar() as bar:
            task = bar.add_task("detecting", total=None)
            result = write_detections(recording, detector, out=out, camera=camera, score_threshold=threshold,
                                      overwrite=overwrite,
                                      progress=lambda done, total: bar.update(task, completed=done, total=total or None))
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    console.print(f"{result.detections} detections in {result.frames} frames -> {result.sidecar}")


def register(app: typer.Typer) -> None:
    """Add ``adapt``, ``detect`` and ``eval detection`` to the root command."""
    app.command("adapt")(adapt_command)
    app.command("detect")(detect_command)
    eval_group(app).command("detection")(eval_detection)
