"""``fleetmine report`` and ``fleetmine layout`` (thin: calls ``fleetmine.report``)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from fleetmine.core.errors import FleetmineError

__all__ = ["print_report_path", "register", "write_stage_report"]


def _fail(err: Exception) -> typer.Exit:
    from rich.markup import escape

    Console(stderr=True).print(f"[red]error:[/red] {escape(str(err))}", soft_wrap=True)
    return typer.Exit(code=1)


def print_report_path(console: Console, result, *, reference_s: float | None = None) -> None:
    """One line naming the report, its build time and (when given) its share of ``reference_s``."""
    share = f" = {100.0 * result.seconds / reference_s:.1f} % of mining's {reference_s:.1f} s" if reference_s else ""
    console.print(f"report     {result.path}  (built in {result.seconds:.2f} s{share})", soft_wrap=True)


def write_stage_report(console: Console, folder: Path, out: Path | None = None, *, recording: str | None = None,
                       reference_s: float | None = None) -> None:
    """The last step of ``mine``, ``discover`` and ``adapt``: the report of their output folder,
    and one line naming it. Raises ``FleetmineError`` / ``OSError`` for the caller to render."""
    from fleetmine.report import build_report

    print_report_path(console, build_report(folder, out, recording=recording), reference_s=reference_s)


def report(folder: Path = typer.Argument(..., help="An output folder: mining, discovery, adaptation, a fleet store."),
           out: Path | None = typer.Option(None, "-o", "--out", help="The HTML file (default: FOLDER/report.html)."),
           gt: Path | None = typer.Option(None, "--gt", help="Ground truth (synthetic GT folder or label_02 file); "
                                          "default: one found in FOLDER."),
           ledger: str | None = typer.Option(None, "--ledger", help="Fleet ledger URL (default: an SQLite ledger "
                                             "found in FOLDER)."),
           frames: int = typer.Option(6, "--frames", min=0, help="Frames drawn with their tracks."),
           ) -> None:
    """Write one self-contained HTML report of whatever FOLDER holds (no server, no network)."""
    from fleetmine.report import build_report

    console = Console()
    try:
        result = build_report(folder, out, ground_truth=gt, ledger=ledger, frames=frames)
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    console.print(f"sections   {', '.join(result.sections)}", soft_wrap=True)
    for item in result.missing:
        console.print(f"missing    {item}", soft_wrap=True)
    print_report_path(console, result)


def layout(recording: Path = typer.Argument(..., help="Unified MCAP recording."),
           out: Path = typer.Option(Path("layout.json"), "-o", "--out", help="The layout JSON file."),
           sidecar: Path | None = typer.Option(None, "--sidecar", help="Tracks sidecar (default: <rec>.tracks.mcap "
                                               "beside it or in mined/)."),
           clusters: Path | None = typer.Option(None, "--clusters", help="Discovery's <rec>.clusters.mcap "
                                                "(discover -o OUT writes OUT/foxglove/): each track's cluster on "
                                                "the Image panels."),
           ) -> None:
    """Write a Foxglove layout: an Image panel per camera with its tracks, a 3D scene, tracks per frame."""
    from fleetmine.report import write_layout

    try:
        result = write_layout(recording, out, sidecar=sidecar, clusters=clusters)
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    console = Console()
    console.print(f"panels     {', '.join(result.panels)}", soft_wrap=True)
    console.print(f"sidecar    {result.sidecar or 'none found: images only'}", soft_wrap=True)
    console.print(f"wrote      {result.path}  (Foxglove: Layouts -> Import from file; then open "
                  f"{result.recording.name}{' and ' + result.sidecar.name if result.sidecar else ''})", soft_wrap=True)


def register(app: typer.Typer) -> None:
    """Add ``report`` and ``layout`` to the root command."""
    app.command("report")(report)
    app.command("layout")(layout)
