"""``fleetmine mine``, ``fleetmine merge`` and ``fleetmine eval tracking`` (thin: stage API calls)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from fleetmine.core.cli import eval_group
from fleetmine.core.errors import FleetmineError
from fleetmine.core.terminal import no_cut

__all__ = ["register", "statistics_table", "timing_table"]

console = Console(stderr=False)


def _fail(err: Exception) -> typer.Exit:
    from rich.markup import escape

    Console(stderr=True).print(f"[red]error:[/red] {escape(str(err))}")
    return typer.Exit(code=1)


TABLE1_COLUMNS = ("frames", "proposals", "tracklets", "selected", "tracks", "known", "unknown")


def statistics_table(stats: Any, title: str = "mining statistics (Table 1)", *, transpose: bool = False) -> Table:
    """The KTC-style counts as a rich table: one row (the paper's layout, 90 columns wide) or, with
    ``transpose``, one count per row (fits 80 columns); values are never cut."""
    values = [str(getattr(stats, k)) for k in TABLE1_COLUMNS] + [f"{stats.compression:.1f}"]
    names = [*TABLE1_COLUMNS, "proposals / track"]
    if transpose:
        table = Table("count", "value", title=title)
        for name, value in zip(names, values, strict=True):
            table.add_row(name, value)
        table.columns[1].justify = "right"
        return no_cut(table)
    table = Table(*names, title=title)
    table.add_row(*values)
    return no_cut(table)


def timing_table(seconds: dict[str, float], frames: int, cpu: dict[str, float] | None = None) -> Table:
    """Per-stage wall seconds, ms per frame and frames/s (and CPU ms per frame when given)."""
    columns = ["stage", "seconds", "ms / frame", "frames / s"] + (["CPU ms / frame"] if cpu else [])
    table = Table(*columns, title="time per stage (wall; CPU = this process, all threads)")
    for name, value in seconds.items():
        per = 1000.0 * value / max(frames, 1)
        fps = frames / value if value > 0 else float("inf")
        row = [name, f"{value:.2f}", f"{per:.1f}", f"{fps:.1f}"]
        if cpu:
            row.append(f"{1000.0 * cpu[name] / max(frames, 1):.1f}" if name in cpu else "")
        table.add_row(*row)
    return no_cut(table)


def _config(config_path: Path | None, proposals: str | None, weights: Path | None, egomotion: str | None = None):
    from fleetmine.mining.config import MiningConfig, load_config

    config = load_config(config_path)
    if proposals is None and weights is None and egomotion is None:
        return config
    mapping = config.to_mapping()
    front = dict(mapping.get("frontend", {}))
    section = dict(front.get("proposals", {}))
    if proposals is not None:
        section["generator"] = proposals
    if weights is not None:
        section["weights"] = str(weights)
    front["proposals"] = section
    if egomotion is not None:
        front["egomotion"] = {**front.get("egomotion", {}), "source": egomotion}
    mapping["frontend"] = front
    return MiningConfig.from_mapping(mapping, source="command line")


EGOMOTION_NAMES = {"tf": "/tf", "gps": "/gps fixes", "vo": "visual odometry", "none": "nothing (identity poses)"}


# Image widths below which mining recalls far fewer objects than at the sensors' full size
# (KITTI 1242x375 and RobotCar 1280x960 stereo, RGB-D 640x480): the samples' "small" sizes are below.
MIN_STEREO_WIDTH = 800
MIN_RGBD_WIDTH = 480


def resolution_warning(recording: Path, camera: str | None = None) -> str | None:
    """A sentence saying that the recording's images are too small to mine well, or None."""
    from fleetmine.core.mcapio import RecordingReader
    from fleetmine.mining.pipeline import detect_sensors

    try:
        with RecordingReader(recording) as reader:
            setup = detect_sensors(reader, camera)
            cal = reader.calibration(setup.camera)
    except (FleetmineError, OSError, KeyError):
        return None  # mining itself reports what is wrong with the recording
    floor = MIN_STEREO_WIDTH if setup.kind == "stereo" else MIN_RGBD_WIDTH
    if cal.width >= floor:
        return None
    return (f"{setup.camera} images are {cal.width}x{cal.height}: below {floor} px wide mining finds far fewer "
            "objects than at the sensor's full resolution (KITTI 1242x375, RobotCar 1280x960, RGB-D 640x480); "
            "mine full-size recordings (fleetmine samples make / demo --size full, the default)")


def mine(recording: Path = typer.Argument(..., help="Unified MCAP recording (stereo or RGB-D)."),
         out: Path | None = typer.Option(None, "-o", "--out", help="Output directory (default: beside the recording)."),
         config: Path | None = typer.Option(None, "--config", help="Mining config TOML (see fleetmine/mining/default.toml)."),
         proposals: str | None = typer.Option(None, "--proposals", help="Proposal generator name (default ground_grid)."),
         weights: Path | None = typer.Option(None, "--weights", help="Local checkpoint for the proposal generator."),
         camera: str | None = typer.Option(None, "--camera", help="Camera to mine (default: auto-detected)."),
         egomotion: str | None = typer.Option(
             None, "--egomotion", help="Pose source: auto (/tf, else precise /gps, else visual odometry; the "
             "default), tf, gps, vo or none."),
         pair_tolerance_ms: float | None = typer.Option(
             None, "--pair-tolerance-ms", help="How far apart the two images of a stereo / RGB-D frame may be "
             "(default: half the camera's frame period)."),
         overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing sidecar."),
         report: bool = typer.Option(True, "--report/--no-report", help="Write <recording>.report.html beside the "
                                     "outputs (fleetmine report)."),
         ) -> None:
    """Mine category-agnostic object tracks from a recording; writes <recording>.tracks.mcap and the collection."""
    from fleetmine.mining.pipeline import mine_recording

    columns = (TextColumn("mining"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn())
    warning = resolution_warning(recording, camera) if recording.is_file() else None
    if warning:
        console.print(f"[yellow]warning:[/yellow] {warning}", soft_wrap=True)
    try:
        cfg = _config(config, proposals, weights, egomotion)
        with Progress(*columns, console=console) as bar:
            task = bar.add_task("frames", total=None)
            tolerance = None if pair_tolerance_ms is None else round(pair_tolerance_ms * 1e6)
            result = mine_recording(recording, out or recording.parent, config=cfg, camera=camera, overwrite=overwrite,
                                    pair_tolerance_ns=tolerance,
                                    progress=lambda done, total: bar.update(task, completed=done, total=total or None))
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    console.print(timing_table(result.seconds, result.statistics.frames, result.cpu_seconds))
    console.print(statistics_table(result.statistics, transpose=console.width < 100))
    if result.sensors is not None:
        right = f" + {result.sensors.right}" if result.sensors.right else ""
        console.print(f"sensors    {result.sensors.kind}: {result.sensors.camera}{right}; ego-motion from "
                      f"{EGOMOTION_NAMES.get(result.sensors.egomotion, result.sensors.egomotion)}")
    console.print(f"sidecar    {result.sidecar}\ncollection {result.collection}  (recording={result.recording})\n"
                  f"{result.frames_per_second:.2f} frames/s overall; config {result.config_digest}", soft_wrap=True)
    if report:
        _write_report(Path(result.sidecar).parent, result)


def _write_report(folder: Path, result: Any) -> None:
    try:
        from fleetmine.report.cli import write_stage_report
    except ImportError:  # a vehicle-side install without the report extra
        return
    try:
        write_stage_report(console, folder, folder / f"{result.recording}.report.html", recording=result.recording,
                           reference_s=result.seconds.get("total"))
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err


def merge(inputs: list[Path] = typer.Argument(..., help="MCAP files to merge (recording, sidecars)."),
          out: Path = typer.Option(..., "-o", "--out", help="The merged MCAP file (must not exist).")) -> None:
    """Merge MCAP files by log time into one new file (e.g. a recording and its tracks sidecar)."""
    from fleetmine.mining.output.writeback import merge_recordings

    try:
        path = merge_recordings(inputs, out)
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    console.print(f"wrote {path}")


def report_tables(report: Any) -> list[Table]:
    """The figures of a TrackingReport as rich tables that fit 80 columns (the metrics wrapped into
    rows of four metric/value pairs, never cut)."""
    per_row = 4
    metrics = Table(*(["metric", "value"] * per_row), title="tracking metrics (class-agnostic, box IoU)")
    items = [(k, f"{v:.0f}" if k == "IDSW" else f"{v:.3f}") for k, v in report.metrics.items()]
    for start in range(0, len(items), per_row):
        chunk = items[start:start + per_row]
        chunk += [("", "")] * (per_row - len(chunk))
        metrics.add_row(*(cell for pair in chunk for cell in pair))
    recall = Table("group", "recalled", "eligible", "recall", title="track recall (IoU >= 0.5, >= 50 % of >= 5 frames)")
    for group, (hit, total) in report.recall.items():
        recall.add_row(group, str(hit), str(total), f"{report.recall_of(group):.3f}")
    tables = [no_cut(metrics), no_cut(recall)]
    if report.proposal_recall:
        budgets = next(iter(report.proposal_recall.values())).keys()
        prop = Table("group", *(f"@{b}" for b in budgets), title="proposal recall (IoU >= 0.5) vs proposals per frame")
        for group, values in report.proposal_recall.items():
            prop.add_row(group, *(f"{v:.3f}" for v in values.values()))
        tables.append(no_cut(prop))
    return tables


def eval_tracking(pred: Path = typer.Argument(..., help="Tracks sidecar MCAP or track collection directory."),
                  gt: Path = typer.Argument(...,
                                            help="Synthetic ground-truth directory, KITTI tracking label_02 file, or a recording ingested "
                                                 "with kitti-tracking / kitti-object."),
                  recording: str | None = typer.Option(None, "--recording", help="Recording id inside a collection.")
                  ) -> None:
    """Evaluate mined tracks: HOTA, DetA, AssA, DetRe, OWTA, MOTA, IDF1, track recall (known/unknown, near/far)."""
    from fleetmine.mining import evaluate_tracking

    try:
        report = evaluate_tracking(pred, gt, recording=recording)
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    console.print(f"{report.frames} frames, {report.gt_tracks} GT tracks, {report.pred_tracks} predicted tracks")
    for table in report_tables(report):
        console.print(table)


def register(app: typer.Typer) -> None:
    """Add ``mine``, ``merge`` and ``eval tracking`` to the root command."""
    app.command("mine")(mine)
    app.command("merge")(merge)
    eval_group(app).command("tracking")(eval_tracking)
