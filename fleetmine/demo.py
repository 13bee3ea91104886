"""``fleetmine demo``: one seeded synthetic drive pushed through every stage, outputs printed.

samples (KITTI Raw tree + ground truth) -> ingest (unified MCAP) -> check -> mine (sidecar MCAP,
Parquet collection, Table-1 statistics) -> evaluate against the ground truth -> the HTML report
(``fleetmine report``) of the whole output folder, whose path ends the run.
"""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from fleetmine.core.check import validate
from fleetmine.core.terminal import no_cut


_DEMO_OUTPUTS = ("kitti_raw", "ground_truth", "drive.mcap", "mined", "report.html", "layout.json")


def _clear_previous_run(out: Path) -> None:
    """Remove what an earlier demo wrote into ``out`` (only those names), so the demo re-runs."""
    import shutil

    out.mkdir(parents=True, exist_ok=True)
    for name in _DEMO_OUTPUTS:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def _step(console: Console, title: str) -> float:
    console.rule(f"[bold]{title}")
    return time.perf_counter()


def demo(
    out: Path = typer.Option(Path("fleetmine-demo"), "-o", "--out", help="Directory for every output (created)."),
    frames: int = typer.Option(30, help="Frames in the synthetic drive."),
    seed: int = typer.Option(0, help="Seed of the synthetic world."),
    size: str = typer.Option("full", help="Image size: full (KITTI 1242x375, what mining is made for) or small "
                                          "(414x125: fast, for tests; mining finds far fewer objects there)."),
) -> None:
    """Generate a seeded synthetic KITTI-like drive, run ingest, check, mining and evaluation on it, and end
    with the HTML report of every output (and a Foxglove layout)."""
    from fleetmine.ingest import ingest_path
    from fleetmine.samples import GroundTruthSink, KittiRawSink, feed, generate

    console = Console()
    _clear_previous_run(out)
    outputs: list[tuple[str, Path]] = []

    t0 = _step(console, f"1. synthetic world: {frames} {size} frames, seed {seed}")
    drive = generate(kind="kitti", frames=frames, seed=seed, size=size)
    drive_dir, gt_dir = feed(drive, [KittiRawSink(drive, out / "kitti_raw"), GroundTruthSink(drive, out / "ground_truth")])
    outputs += [("KITTI Raw drive", drive_dir), ("ground truth", gt_dir)]
    console.print(f"rendered and written in {time.perf_counter() - t0:.1f} s")

    t0 = _step(console, "2. ingest KITTI Raw -> unified MCAP")
    mcap_path = out / "drive.mcap"
    summary = ingest_path(drive_dir, mcap_path, vehicle="demo-car")
    outputs.append(("unified MCAP", mcap_path))
    console.print(f"{sum(summary.frames.values())} messages in {time.perf_counter() - t0:.1f} s")

    _step(console, "3. fleetmine check")
    problems = [p for p in validate(mcap_path) if p.severity == "error"]
    console.print("[green]contract holds[/green]" if not problems else "\n".join(map(str, problems)))

    mining_s = _run_mining(console, mcap_path, out, gt_dir, outputs)
    report = _write_report(console, out, mcap_path, outputs)

    table = Table("output", "path")
    for name, path in outputs:
        table.add_row(name, str(path))
    console.rule("[bold]outputs")
    console.print(no_cut(table))
    console.print("Open the MCAP and its .tracks.mcap sidecar together in Foxglove to see the tracks "
                  "(layout.json arranges the panels: Layouts -> Import from file).")
    if report is not None:
        from fleetmine.report.cli import print_report_path

        console.rule("[bold]report")
        print_report_path(console, report, reference_s=mining_s)


def _write_report(console: Console, out: Path, mcap_path: Path, outputs: list[tuple[str, Path]]):
    try:
        from fleetmine.report import build_report, write_layout
    except ImportError:
        return None
    _step(console, "6. report and Foxglove layout")
    layout = write_layout(mcap_path, out / "layout.json")
    report = build_report(out, out / "report.html")
    outputs += [("Foxglove layout", layout.path), ("HTML report", report.path)]
    console.print(f"sections: {', '.join(report.sections)}", soft_wrap=True)
    return report


def _run_mining(console: Console, mcap_path: Path, out: Path, gt_dir: Path,
                outputs: list[tuple[str, Path]]) -> float | None:
    """Mine and evaluate; the mining seconds (None when the mining stage is not installed)."""
    try:
        from fleetmine.mining import mine_recording
    except ImportError:
        console.print("[yellow]mining stage not installed; stopping after ingest[/yellow]")
        return None
    t0 = _step(console, "4. mine category-agnostic tracks")
    from fleetmine.mining.cli import resolution_warning

    warning = resolution_warning(mcap_path)
    if warning:
        console.print(f"[yellow]warning:[/yellow] {warning}", soft_wrap=True)
    result = mine_recording(mcap_path, out / "mined")
    seconds = time.perf_counter() - t0
    console.print(f"mined in {seconds:.1f} s: {result.statistics}")
    outputs += [("tracks sidecar MCAP", Path(result.sidecar)), ("track collection", Path(result.collection))]
    try:
        from fleetmine.mining import evaluate_tracking
    except ImportError:
        return seconds
    _step(console, "5. evaluate against the synthetic ground truth")
    console.print(str(evaluate_tracking(Path(result.sidecar), gt_dir)), markup=False)
    return seconds


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
