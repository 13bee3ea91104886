"""``fleetmine recover IN -o OUT``: rewrite what a truncated or damaged MCAP still holds."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from fleetmine.core.errors import FleetmineError
from fleetmine.core.recover import recover_mcap

__all__ = ["register"]


def recover_cmd(
    src: Path = typer.Argument(..., exists=True, dir_okay=False, help="A truncated or damaged MCAP file."),
    out: Path = typer.Option(..., "--output", "-o", dir_okay=False, help="The recovered MCAP (written atomically)."),
    as_json: bool = typer.Option(False, "--json", help="Print the recovery report as JSON."),
) -> None:
    """Keep every complete chunk and message of a damaged MCAP (like `mcap recover`).

    The output is a complete MCAP with a `fleetmine.recovery` metadata record stating what was
    lost: bytes, dropped chunks, the last complete log time. Exits 1, writing nothing, when not
    one message can be recovered.
    """
    from rich.console import Console

    console = Console(stderr=True)
    if out.resolve() == src.resolve():
        typer.echo("error: the output must not be the input", err=True)
        raise typer.Exit(1)
    try:
        with console.status(f"recovering {src}"):
            report = recover_mcap(src, out)
    except (FleetmineError, OSError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(1) from err
    if as_json:
        typer.echo(json.dumps(report.to_metadata(), indent=1))
    else:
        typer.echo(f"{out}: {report.summary()}")


def register(app: typer.Typer) -> None:
    app.command("recover")(recover_cmd)
