"""The ``fleetmine`` command: thin; every verb calls a stage's public API.

Each stage contributes its commands through ``fleetmine/<stage>/cli.py`` exposing
``register(app: typer.Typer) -> None``; this module only assembles them.
"""

from __future__ import annotations

import importlib
import logging

import typer

from fleetmine import __version__

app = typer.Typer(
    name="fleetmine",
    help="Fleet recordings -> unified MCAP -> mined object tracks -> object collection.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Modules that add commands, in the order of the pipeline.
COMMAND_MODULES = (
    "fleetmine.core.cli",      # check, info
    "fleetmine.core.recover_cli",  # recover
    "fleetmine.samples.cli",   # samples make
    "fleetmine.ingest.cli",    # ingest ...
    "fleetmine.mining.cli",    # mine, merge, eval
    "fleetmine.discovery.cli", # embed, discover, gallery, eval discovery
    "fleetmine.adaptation.cli",  # adapt, detect, eval detection
    "fleetmine.fleet.cli",     # upload, worker, status, pool
    "fleetmine.report.cli",    # report, layout
    "fleetmine.demo",          # demo
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"fleetmine {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log at INFO level to stderr."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")


def _register_all() -> None:
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name is not None and err.name.startswith("fleetmine"):
                continue  # stage not built yet
            raise
        module.register(app)


_register_all()


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
