"""``fleetmine ingest``: source recordings -> unified MCAP, with a progress bar and a summary table.

``fleetmine ingest PATH`` detects the format; ``fleetmine ingest kitti|robotcar|rosbag|euroc PATH``
names it. The CLI is thin: it calls ``fleetmine.ingest.ingest_path`` and renders what it reports.
"""

from __future__ import annotations

from pathlib import Path

import typer
import typer.core
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from fleetmine.core.errors import FleetmineError
from fleetmine.core.terminal import no_cut
from fleetmine.ingest.api import detect_format, ingest_path
from fleetmine.ingest.base import IngestOptions, IngestSummary
from fleetmine.ingest.base import Progress as IngestProgress
from fleetmine.ingest.registry import SOURCES

__all__ = ["register"]

_AUTO = "auto"


class _IngestGroup(typer.core.TyperGroup):
    """A group whose first argument may be a PATH instead of a format: then the format is detected."""

    def parse_args(self, ctx, args: list[str]) -> list[str]:  # ctx: typer's click Context
        if args and not args[0].startswith("-") and args[0] not in self.commands:
            args = [_AUTO, *args]
        return super().parse_args(ctx, args)


ingest_app = typer.Typer(
    cls=_IngestGroup,
    help=("Convert a recording into one unified MCAP file (Foxglove protobuf schemas).\n\n"
          "fleetmine ingest PATH detects the format (and says which); fleetmine ingest FORMAT PATH names it "
          "(kitti, kitti-tracking, kitti-odometry, kitti-object, robotcar, rosbag, euroc). "
          "The output is written under a temporary name and renamed only when complete: an error or "
          "Ctrl-C never leaves a partial file."),
    no_args_is_help=True,
)

OutputOpt = typer.Option(None, "-o", "--output", help="Output MCAP (default: ./<drive, session or bag name>.mcap).")
VehicleOpt = typer.Option("unknown", "--vehicle", help="Vehicle / rig id for the fleetmine.recording metadata.")
SequenceOpt = typer.Option(None, "--sequence", help="Sequence name for the metadata (default: the input's name).")
StrictOpt = typer.Option(False, "--strict", help="Turn every skip (missing frame, blank timestamp, corrupt image) into an error.")
OverwriteOpt = typer.Option(False, "--overwrite", help="Replace an existing output file.")


def _default_output(path: Path) -> Path:
    name = path.resolve().name
    return Path.cwd() / f"{Path(name).stem if path.is_file() else name}.mcap"


def _run(path: Path, fmt: str | None, output: Path | None, options: IngestOptions, overwrite: bool) -> None:
    console = Console(stderr=True)
    try:
        if fmt is None:
            fmt = detect_format(path)
            console.print(f"detected format: [bold]{fmt}[/bold] ({SOURCES[fmt].description})")
        out = output or _default_output(path)
        summary = _with_progress(console, path, fmt, out, options, overwrite)
    except FleetmineError as err:
        console.print(f"[red]error:[/red] {err}", markup=True, highlight=False)
        raise typer.Exit(1) from err
    except FileExistsError as err:
        console.print(f"[red]error:[/red] {err} (use --overwrite)")
        raise typer.Exit(1) from err
    except KeyboardInterrupt as err:
        console.print("[yellow]interrupted; no output file was written[/yellow]")
        raise typer.Exit(130) from err
    Console().print(summary_table(summary))


def _with_progress(console: Console, path: Path, fmt: str, out: Path, options: IngestOptions,
                   overwrite: bool) -> IngestSummary:
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[mb]:.1f} MB read"), TimeRemainingColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        task: TaskID = bar.add_task(f"ingest {fmt}", total=None, mb=0.0)

        def report(p: IngestProgress) -> None:
            bar.update(task, completed=p.done, total=p.total, mb=p.bytes_read / 1e6, description=f"{fmt}: {p.stage}")

        return ingest_path(path, out, format=fmt, vehicle=options.vehicle, sequence=options.sequence,
                           strict=options.strict, lidar=options.lidar, progress=report, options=options,
                           overwrite=overwrite)


def summary_table(summary: IngestSummary) -> Table:
    """The closing table: messages and skips per topic, duration, size and speed."""
    table = Table(title=f"{summary.format} -> {summary.output}", show_footer=True)
    table.add_column("topic", footer="total")
    table.add_column("messages", justify="right", footer=str(sum(summary.frames.values())))
    table.add_column("skipped", justify="right", footer=str(summary.total_skipped))
    skipped_per_topic: dict[str, int] = {}
    for reason, n in summary.skipped.items():
        topic = reason.split(": ", 1)[0]
        skipped_per_topic[topic] = skipped_per_topic.get(topic, 0) + n
    for topic in sorted(set(summary.frames) | set(skipped_per_topic)):
        table.add_row(topic, str(summary.frames.get(topic, 0)), str(skipped_per_topic.get(topic, 0)))
    for reason, n in sorted(summary.skipped.items()):
        table.add_row(f"  [dim]skipped: {reason}[/dim]", "", str(n))
    for stream, kind in sorted(summary.ignored.items()):
        table.add_row(f"  [dim]not converted: {stream} ({kind})[/dim]", "", "")
    table.caption = (f"duration {summary.duration_ns / 1e9:.3f} s   output {summary.bytes / 1e6:.1f} MB   "
                     f"{summary.seconds:.2f} s wall   {summary.mb_per_s:.1f} MB/s")
    return no_cut(table)


@ingest_app.command(_AUTO, hidden=True)
def auto(
    path: Path = typer.Argument(..., exists=True,
                                help="A KITTI Raw drive or Tracking/Odometry/Object folder, RobotCar session, ROS bag (or folder of bags) or EuRoC mav0."),
    output: Path | None = OutputOpt, vehicle: str = VehicleOpt, sequence: str | None = SequenceOpt,
    strict: bool = StrictOpt, overwrite: bool = OverwriteOpt,
    no_lidar: bool = typer.Option(False, "--no-lidar", help="Skip lidar scans."),
) -> None:
    """Detect the format of PATH and ingest it."""
    _run(path, None, output, IngestOptions(vehicle=vehicle, sequence=sequence, strict=strict, lidar=not no_lidar),
         overwrite)


@ingest_app.command("kitti")
def kitti(
    drive_dir: Path = typer.Argument(..., exists=True, file_okay=False,
                                     help="<base>/<date>/<date>_drive_NNNN_sync (or _extract); calibration in <base>/<date>/."),
    output: Path | None = OutputOpt, vehicle: str = VehicleOpt, sequence: str | None = SequenceOpt,
    strict: bool = StrictOpt, overwrite: bool = OverwriteOpt,
    no_lidar: bool = typer.Option(False, "--no-lidar", help="Skip velodyne_points."),
) -> None:
    """KITTI Raw drive: image_00..03 PNG passthrough, rectified calibration, rig, OXTS pose and GPS, Velodyne.

    Example: fleetmine ingest kitti raw/2011_09_26/2011_09_26_drive_0001_sync -o drive0001.mcap
    """
    _run(drive_dir, "kitti", output,
         IngestOptions(vehicle=vehicle, sequence=sequence, strict=strict, lidar=not no_lidar), overwrite)


@ingest_app.command("kitti-tracking")
def kitti_tracking(
    root: Path = typer.Argument(..., exists=True, file_okay=False,
                                help="The KITTI Tracking folder above training/ (or training/, testing/ itself)."),
    sequence: str | None = typer.Option(None, "--sequence", help="The sequence to convert, e.g. 0001 (needed when ROOT holds several)."),
    output: Path | None = OutputOpt, vehicle: str = VehicleOpt, strict: bool = StrictOpt, overwrite: bool = OverwriteOpt,
    no_lidar: bool = typer.Option(False, "--no-lidar", help="Skip velodyne/<seq>/."),
) -> None:
    """KITTI Tracking sequence: image_02/03 PNG passthrough, calibration and rig, OXTS pose and GPS, label_02 as ground truth.

    The labels are stored as the attachment ground_truth/label_02.txt (frame k = the k-th frame written):
    fleetmine eval tracking 0001.tracks.mcap 0001.mcap reads them.

    Example: fleetmine ingest kitti-tracking kitti_tracking/ --sequence 0001 -o 0001.mcap
    """
    _run(root, "kitti-tracking", output or _default_output(Path(sequence or root.resolve().name)),
         IngestOptions(vehicle=vehicle, sequence=sequence, strict=strict, lidar=not no_lidar), overwrite)


@ingest_app.command("kitti-odometry")
def kitti_odometry(
    root: Path = typer.Argument(..., exists=True, file_okay=False,
                                help="The KITTI Odometry folder holding sequences/ (and poses/), or sequences/NN itself."),
    sequence: str | None = typer.Option(None, "--sequence", help="The sequence to convert, e.g. 02 (needed when ROOT holds several)."),
    output: Path | None = OutputOpt, vehicle: str = VehicleOpt, strict: bool = StrictOpt, overwrite: bool = OverwriteOpt,
    no_lidar: bool = typer.Option(False, "--no-lidar", help="Skip velodyne/."),
) -> None:
    """KITTI Odometry sequence: image_0..3 PNG passthrough, calib.txt, times.txt, poses/NN.txt as /tf.

    Example: fleetmine ingest kitti-odometry dataset/ --sequence 02 -o seq02.mcap
    """
    _run(root, "kitti-odometry", output or _default_output(Path(sequence or root.resolve().name)),
         IngestOptions(vehicle=vehicle, sequence=sequence, strict=strict, lidar=not no_lidar), overwrite)


@ingest_app.command("kitti-object")
def kitti_object(
    root: Path = typer.Argument(..., exists=True, file_okay=False,
                                help="The KITTI Object folder above training/ (or training/, testing/ itself)."),
    frames: str | None = typer.Option(None, "--sequence", "--frames", help="Frames to convert: 'A-B' or 'A' (default all)."),
    output: Path | None = OutputOpt, vehicle: str = VehicleOpt, strict: bool = StrictOpt, overwrite: bool = OverwriteOpt,
    no_lidar: bool = typer.Option(False, "--no-lidar", help="Skip velodyne/."),
) -> None:
    """KITTI Object frames: image_2/3 PNG passthrough, per-frame calibration, label_2 as ground truth (one track per object).

    Example: fleetmine ingest kitti-object object/ --frames 0-99 -o object100.mcap
    """
    _run(root, "kitti-object", output,
         IngestOptions(vehicle=vehicle, sequence=frames, strict=strict, lidar=not no_lidar), overwrite)


@ingest_app.command("robotcar")
def robotcar(
    session_dir: Path = typer.Argument(..., exists=True, file_okay=False,
                                       help="A session folder with stereo.timestamps and stereo/{left,centre,right}/."),
    output: Path | None = OutputOpt, vehicle: str = VehicleOpt, sequence: str | None = SequenceOpt,
    strict: bool = StrictOpt, overwrite: bool = OverwriteOpt,
    debayer: bool = typer.Option(False, "--debayer", help="Demosaic (OpenCV COLOR_BayerGBRG2RGB) to rgb8 instead of bayer_gbrg8."),
    models: Path | None = typer.Option(None, "--models", exists=True, file_okay=False,
                                       help="RobotCar SDK folder with models/ and extrinsics/ (camera models, rig)."),
) -> None:
    """Oxford RobotCar Bumblebee XB3 stereo: Bayer GBRG images as RawImage, SDK models and extrinsics.

    Example: fleetmine ingest robotcar 2014-12-09-13-21-02 --models robotcar-dataset-sdk --debayer
    """
    _run(session_dir, "robotcar", output,
         IngestOptions(vehicle=vehicle, sequence=sequence, strict=strict, debayer=debayer, models=models), overwrite)


@ingest_app.command("rosbag")
def rosbag(
    bag: Path = typer.Argument(..., exists=True, help="A ROS1 .bag, a folder of split .bag files, a rosbag2 folder or .mcap."),
    output: Path | None = OutputOpt, vehicle: str = VehicleOpt, sequence: str | None = SequenceOpt,
    strict: bool = StrictOpt, overwrite: bool = OverwriteOpt,
    topic_map: Path | None = typer.Option(None, "--topic-map", exists=True, dir_okay=False,
                                          help="TOML or JSON file mapping bag topics to contract streams."),
) -> None:
    """ROS1/ROS2 bags (rosbags AnyReader): RGB-D profile for SPENCER-like topics, or a topic map.

    Example: fleetmine ingest rosbag spencer_bags/ --vehicle spencer-robot
    """
    _run(bag, "rosbag", output,
         IngestOptions(vehicle=vehicle, sequence=sequence, strict=strict, topic_map=topic_map), overwrite)


@ingest_app.command("euroc")
def euroc(
    mav0_dir: Path = typer.Argument(..., exists=True, file_okay=False, help="The mav0/ folder (cam0/, cam1/, imu0/)."),
    output: Path | None = OutputOpt, vehicle: str = VehicleOpt, sequence: str | None = SequenceOpt,
    strict: bool = StrictOpt, overwrite: bool = OverwriteOpt,
) -> None:
    """EuRoC / ASL folder: cam0/cam1 PNG passthrough with intrinsics, distortion and stereo rectification.

    Example: fleetmine ingest euroc MH_01_easy/mav0 -o mh01.mcap
    """
    _run(mav0_dir, "euroc", output, IngestOptions(vehicle=vehicle, sequence=sequence, strict=strict), overwrite)


def register(app: typer.Typer) -> None:
    """Add the ``ingest`` command group to the root ``fleetmine`` app."""
    app.add_typer(ingest_app, name="ingest")
