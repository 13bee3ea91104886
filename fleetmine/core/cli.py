"""``fleetmine check`` and ``fleetmine info``: contract validation and file summary."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from fleetmine.core.check import info as mcap_info
from fleetmine.core.check import validate
from fleetmine.core.errors import FleetmineError
from fleetmine.core.terminal import no_cut
from fleetmine.core.time import format_iso_ns


def eval_group(app: typer.Typer) -> typer.Typer:
    """The root command's ``eval`` group, created by the first stage that adds an evaluation
    (``eval tracking``, ``eval discovery``, ``eval detection``)."""
    for group in app.registered_groups:
        if group.name == "eval" and group.typer_instance is not None:
            return group.typer_instance
    sub = typer.Typer(help="Evaluate stage outputs against ground truth.", no_args_is_help=True)
    app.add_typer(sub, name="eval")
    return sub


def check(files: list[Path] = typer.Argument(..., exists=True, dir_okay=False, help="MCAP files to validate.")) -> None:
    """Validate MCAP files against the unified fleetmine contract.

    Checks schema names per topic, that each topic's first message decodes, per-channel time
    order, calibration for every camera (and matching image size), the fleetmine.recording
    metadata, statistics, that the file is complete, chunk and data-section CRCs where the writer
    computed them (ingest's zero-copy image chunks carry CRC 0, "not computed"), the PNG chunk
    CRC32s of every PNG image, and chunk time ranges (every message inside its chunk's
    [start, end], as the chunk index states it). JPEG bytes in chunks without a CRC are not
    verified. Prints every problem; exits 1 if any file has an error.
    """
    console = Console()
    failed = False
    for path in files:
        problems = validate(path)
        errors = [p for p in problems if p.severity == "error"]
        failed |= bool(errors)
        status = "[red]FAIL[/red]" if errors else "[green]OK[/green]"
        console.print(f"{status} {path} ({len(errors)} error(s), {len(problems) - len(errors)} warning(s))")
        for problem in problems:
            console.print(f"  {problem}", markup=False)
    if failed:
        raise typer.Exit(1)


def info(file: Path = typer.Argument(..., exists=True, dir_okay=False, help="An MCAP file.")) -> None:
    """Topics, message counts, duration, size and compression of an MCAP file (like `mcap info`)."""
    console = Console()
    try:
        summary = mcap_info(file)
    except FleetmineError as err:
        console.print(f"[red]error:[/red] {err}")
        raise typer.Exit(1) from err
    console.print(f"[bold]{summary.path}[/bold]  {summary.size_bytes / 1e6:.2f} MB  library: {summary.library}")
    console.print(f"start {format_iso_ns(summary.start_ns)}  end {format_iso_ns(summary.end_ns)}  "
                  f"duration {summary.duration_s:.3f} s  messages {summary.message_count}")
    table = Table("topic", "schema", "encoding", "messages", "Hz")
    for ch in summary.channels:
        table.add_row(ch.topic, ch.schema, ch.message_encoding, str(ch.count),
                      f"{ch.rate_hz(summary.end_ns - summary.start_ns):.2f}")
    console.print(no_cut(table))
    chunks = Table("compression", "chunks", "compressed MB", "uncompressed MB")
    for name, (n, comp, raw) in sorted(summary.chunks.items()):
        chunks.add_row(name, str(n), f"{comp / 1e6:.2f}", f"{raw / 1e6:.2f}")
    console.print(no_cut(chunks))
    console.print(f"attachments: {', '.join(summary.attachments) or '-'}   metadata: {', '.join(summary.metadata) or '-'}")


def register(app: typer.Typer) -> None:
    app.command("check")(check)
    app.command("info")(info)
