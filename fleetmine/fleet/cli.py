"""``fleetmine upload | worker | status | pool | retry | zenohd-config``: thin commands over fleetmine.fleet."""

from __future__ import annotations

import json
import logging
import os
import threading
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import typer

from fleetmine.core.atomic import replaced_when_done
from fleetmine.core.errors import FleetError, FleetmineError
from fleetmine.core.terminal import no_cut
from fleetmine.fleet.acl import load_access, zenohd_config
from fleetmine.fleet.ledger import Ledger, open_ledger
from fleetmine.fleet.model import JobState
from fleetmine.fleet.pool import run_pool, run_slots, slot_configs, stop_on_signals
from fleetmine.fleet.status import PoolStatus, collect_status
from fleetmine.fleet.store import open_store
from fleetmine.fleet.transport import Transport, ZenohSettings, load_settings
from fleetmine.fleet.upload import upload
from fleetmine.fleet.worker import WorkerConfig, run_worker

__all__ = ["register"]

log = logging.getLogger(__name__)

LEDGER = typer.Option(..., "--ledger", envvar="FLEETMINE_LEDGER",
                      help="Job ledger URL: sqlite:///path/ledger.db (one machine) or postgresql://user@host/db "
                           "(password from PGPASSWORD / PGPASSFILE / ~/.pgpass, never in the URL).")
STORE = typer.Option(..., "--store", envvar="FLEETMINE_STORE",
                     help="Blob store: a folder (shared filesystem) or any fsspec URL (s3://bucket/fleet, ...).")
ZENOH = typer.Option(None, "--zenoh", envvar="FLEETMINE_ZENOH", exists=True, dir_okay=False,
                     help="Zenoh settings TOML (a \\[zenoh] table: prefix, connect, user, password_file, TLS...).")
CONNECT = typer.Option(None, "--connect", help="Router endpoint, e.g. tcp/10.0.0.5:7447 (repeatable; overrides the file).")
NO_ZENOH = typer.Option(False, "--no-zenoh", help="Run without zenoh: the ledger sweep alone finds jobs.")


def _settings(path: Path | None, connect: list[str] | None, **overrides: object) -> ZenohSettings:
    settings = load_settings(path, **overrides)
    return settings.with_endpoints(connect=tuple(connect)) if connect else settings


def _fail(err: Exception) -> typer.Exit:
    typer.echo(f"error: {err}", err=True)
    return typer.Exit(1)


@contextmanager
def _connected(ledger: str, zenoh_file: Path | None, connect: list[str] | None, *,
               use_zenoh: bool) -> Iterator[tuple[Ledger, Transport | None]]:
    """The ledger and, if ``use_zenoh``, a zenoh transport for one command; both closed on exit,
    and a FleetmineError or OSError raised inside becomes a one-line error and exit code 1."""
    with ExitStack() as stack:
        try:
            transport = Transport(_settings(zenoh_file, connect)) if use_zenoh else None
            if transport is not None:
                stack.callback(transport.close)
            led = open_ledger(ledger)
            stack.callback(led.close)
            yield led, transport
        except (FleetmineError, OSError) as err:
            raise _fail(err) from err


def _options(pairs: list[str] | None) -> tuple[tuple[str, str], ...]:
    out = []
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep:
            raise typer.BadParameter(f"processor options are key=value, not {pair!r}")
        out.append((key, value))
    return tuple(out)


def upload_cmd(
    log_path: Path = typer.Argument(..., exists=True, help="An MCAP file or a raw source folder (KITTI drive, ...)."),
    vehicle: str = typer.Option(..., "--vehicle", help="Vehicle or rig id (letters, digits, '-', '_', '.')."),
    ledger: str = LEDGER,
    store: str = STORE,
    zenoh_file: Path | None = ZENOH,
    connect: list[str] | None = CONNECT,
    no_zenoh: bool = NO_ZENOH,
    processor: str = typer.Option("mine", "--processor", help="What the workers should do with it."),
) -> None:
    """Put a log into the store, record its job, and announce it to the workers.

    Uploading the same bytes twice is one job. Without a reachable router the job is still
    recorded; the workers' periodic sweep finds it.
    """
    with _connected(ledger, zenoh_file, connect, use_zenoh=not no_zenoh) as (led, transport):
        result = upload(log_path, vehicle=vehicle, store=open_store(store), ledger=led, transport=transport,
                        processor=processor)
    ann = result.announcement
    typer.echo(f"{ann.log_id}  {'new job' if result.new else 'already uploaded'}  {ann.kind}  {ann.size} bytes  "
               f"{'announced' if result.announced else 'not announced (the sweep will find it)'}")


def _worker_config(ledger: str, store: str, settings: ZenohSettings | None, **fields: object) -> WorkerConfig:
    return WorkerConfig(ledger_url=ledger, store_url=store, zenoh=settings, **fields)  # type: ignore[arg-type]


def worker_cmd(
    ledger: str = LEDGER,
    store: str = STORE,
    zenoh_file: Path | None = ZENOH,
    connect: list[str] | None = CONNECT,
    no_zenoh: bool = NO_ZENOH,
    processor: str = typer.Option("mine", "--processor", help="mine (default), noop, checksum, sleep, spin, or module:attr."),
    option: list[str] | None = typer.Option(None, "--option", "-o", help="Processor option key=value (repeatable)."),
    concurrency: int = typer.Option(1, "--concurrency", "-j", min=1, help="Worker processes on this host."),
    lease: float = typer.Option(30.0, "--lease", help="Job lease in seconds (renewed every third)."),
    grace: float = typer.Option(2.0, "--grace", help="Seconds a job waits for its preferred worker."),
    poll: float = typer.Option(5.0, "--poll", help="Seconds between ledger sweeps (catches lost announcements)."),
    max_attempts: int = typer.Option(3, "--max-attempts", help="Failed attempts before a job is poison."),
    backoff: float = typer.Option(2.0, "--backoff", help="First retry delay in seconds (doubles per attempt)."),
    worker_id: str | None = typer.Option(None, "--id", help="Worker id (default host-pid-slot)."),
    work_dir: Path | None = typer.Option(None, "--work-dir", help="Scratch folder for fetched logs."),
    max_jobs: int | None = typer.Option(None, "--max-jobs", help="Stop after this many jobs done or failed."),
    stop_timeout: float = typer.Option(10.0, "--stop-timeout", help="On SIGTERM, seconds the current job may "
                                       "still take before it is released to another worker."),
) -> None:
    """Process logs as they are announced: claim, mine, commit; stop gracefully on SIGTERM."""
    settings = None if no_zenoh else _settings(zenoh_file, connect)
    try:
        config = _worker_config(ledger, store, settings, processor=processor, options=_options(option),
                                lease_s=lease, grace_s=grace, poll_s=poll, max_attempts=max_attempts,
                                backoff_s=backoff, worker_id=worker_id, max_jobs=max_jobs, stop_timeout_s=stop_timeout,
                                work_dir=str(work_dir) if work_dir else None)
        stop = threading.Event()
        with stop_on_signals(stop):
            if concurrency == 1:
                run_worker(config, stop)
            else:
                run_slots(slot_configs(config, concurrency), stop)
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err


def pool_cmd(
    ledger: str = LEDGER,
    store: str = STORE,
    workers: int = typer.Option(2, "--workers", "-n", min=1, help="Worker processes to start."),
    listen: list[str] | None = typer.Option(None, "--listen", help="Router endpoint (default tcp/127.0.0.1:7447)."),
    zenoh_file: Path | None = ZENOH,
    processor: str = typer.Option("mine", "--processor", help="What the workers do (see `worker --help`)."),
    option: list[str] | None = typer.Option(None, "--option", "-o", help="Processor option key=value."),
    lease: float = typer.Option(30.0, "--lease", help="Job lease in seconds."),
    poll: float = typer.Option(5.0, "--poll", help="Seconds between ledger sweeps."),
) -> None:
    """A one-machine deployment: a zenoh router (this process) plus N workers connected to it.

    Dead worker processes are restarted with backoff. An [access] table in the settings file
    (vehicles, workers, monitors) turns on the router's access control (README, Fleet security).
    """
    stop = threading.Event()
    try:
        router = load_settings(zenoh_file)
        router = router.with_endpoints(listen=tuple(listen) if listen else (router.listen or ("tcp/127.0.0.1:7447",)))
        access = load_access(zenoh_file, router.prefix)
        config = _worker_config(ledger, store, None, processor=processor, options=_options(option), lease_s=lease,
                                poll_s=poll)
        with stop_on_signals(stop):
            run_pool(router, config, workers=workers, stop=stop, access=access,
                     on_ready=lambda locs: typer.echo(f"router on {', '.join(locs)}; {workers} workers"
                                                      f"{'; access control on' if access else ''}", err=True))
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err


def _render(status: PoolStatus) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    counts = "  ".join(f"{k}: {v}" for k, v in status.counts.items())
    console.print(f"[bold]jobs[/bold]  {counts}")
    tokens = "n/a (no zenoh)" if status.live_tokens is None else str(len(status.live_tokens))
    console.print(f"[bold]workers[/bold]  {len(status.workers)} heartbeating, {tokens} with a live token")
    console.print(f"[bold]restarts[/bold]  {status.restart_count} worker restarts")
    console.print(f"[bold]throughput[/bold]  {status.done_last_minute} done in the last minute, "
                  f"{status.done_last_10_minutes} in the last 10 minutes")
    if status.running:
        table = Table("log", "worker", "epoch", "progress", "lease left (s)", title="running")
        for job in status.running:
            left = (job.lease_until or 0.0) - status.ledger_now
            table.add_row(job.log_id[:16], job.owner or "", str(job.epoch), f"{job.progress:.0%}", f"{left:.1f}")
        console.print(no_cut(table))
    if status.restarts:
        table = Table("worker", "host", "ago (s)", "reason", title="restarts")
        for r in status.restarts:
            table.add_row(r.worker, r.host, f"{status.ledger_now - r.at:.0f}", r.reason)
        console.print(no_cut(table))
    for title, jobs, column in (("failed", status.failures, "error"), ("retrying", status.retrying, "error"),
                                ("done with data lost", status.lossy, "lost")):
        if jobs:
            table = Table("log", "vehicle", "attempts", column, title=title)
            for job in jobs:
                table.add_row(job.log_id[:16], job.vehicle, str(job.attempts), job.error or "")
            console.print(no_cut(table))


def status_cmd(
    ledger: str = LEDGER,
    zenoh_file: Path | None = ZENOH,
    connect: list[str] | None = CONNECT,
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of tables."),
    alive_within: float = typer.Option(30.0, "--alive-within", help="A worker heartbeating this recently is alive."),
) -> None:
    """Jobs by state, workers alive, throughput, and failures with their errors."""
    with _connected(ledger, zenoh_file, connect, use_zenoh=bool(zenoh_file or connect)) as (led, transport):
        status = collect_status(led, transport=transport, alive_within_s=alive_within)
    if as_json:
        typer.echo(json.dumps(status.to_json(), indent=1, default=str))
    else:
        _render(status)


def zenohd_config_cmd(
    zenoh_file: Path = typer.Option(..., "--zenoh", exists=True, dir_okay=False,
                                    help="The router's settings TOML with its [zenoh] and [access] tables."),
    out: Path = typer.Option(..., "--output", "-o", dir_okay=False, help="The zenohd configuration (JSON5)."),
) -> None:
    """Write a zenohd configuration with the same listen endpoints, authentication, TLS and
    access-control rules as the pool's Python router (one fleet config for both)."""
    try:
        settings = load_settings(zenoh_file)
        access = load_access(zenoh_file, settings.prefix)
        text = zenohd_config(settings, access)
        with replaced_when_done(out) as tmp:
            tmp.write_text(text)
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    typer.echo(f"{out}: zenohd configuration{' with access control' if access else ' (no [access] table)'}")


def ledger_roles_cmd(
    ledger: str | None = typer.Option(None, "--ledger", envvar="FLEETMINE_LEDGER",
                                      help="With --apply: the PostgreSQL ledger, connected as its owner."),
    apply: bool = typer.Option(False, "--apply", help="Run the statements on the ledger instead of printing them."),
    uploader: list[str] | None = typer.Option(None, "--uploader", help="Also create this vehicle's login role "
                                              "(repeatable; set its password with \\password afterwards)."),
    worker: list[str] | None = typer.Option(None, "--worker", help="Also create this worker host's login role."),
) -> None:
    """The PostgreSQL grants of the uploader and worker roles (README, Fleet security): printed, or
    run with --apply by the ledger's owner once the tables exist."""
    from fleetmine.fleet.roles import (
        UPLOADER,
        WORKER,
        grant_statements,
        login_statement,
    )

    try:
        statements = grant_statements() + [login_statement(n, UPLOADER) for n in uploader or []] + \
            [login_statement(n, WORKER) for n in worker or []]
        if not apply:
            typer.echo("".join(f"{s};\n" for s in statements), nl=False)
            return
        if ledger is None or not ledger.startswith(("postgresql://", "postgres://")):
            raise FleetError("--apply needs --ledger postgresql://owner@host/db (SQLite has no roles).")
        import psycopg

        open_ledger(ledger).close()  # the owner creates the tables first
        with psycopg.connect(ledger, autocommit=True) as conn, conn.transaction():
            for statement in statements:
                conn.execute(statement)
    except (FleetmineError, OSError) as err:
        raise _fail(err) from err
    except Exception as err:  # psycopg's errors: a one-line message, not a traceback
        raise _fail(FleetError(f"Applying the ledger roles failed: {err}")) from err
    typer.echo(f"applied {len(statements)} statements: roles {UPLOADER} and {WORKER}")


def _find_job(led: Ledger, log_id: str) -> str:
    """The full id of the failed job ``log_id`` names (the full SHA-256 or a unique prefix of it)."""
    if len(log_id) == 64:
        return log_id
    if len(log_id) < 6:
        raise typer.BadParameter(f"give at least 6 characters of the log id, not {log_id!r}")
    found = [j.log_id for j in led.jobs(JobState.FAILED, limit=100_000) if j.log_id.startswith(log_id.lower())]
    if len(found) > 1:
        raise FleetError(f"The log id prefix {log_id!r} names {len(found)} failed jobs; give more characters.")
    if not found:
        raise FleetError(f"No failed job has a log id starting with {log_id!r} (see `fleetmine status`).")
    return found[0]


def retry_cmd(
    log_ids: list[str] = typer.Argument(..., help="Failed jobs to re-queue: full log ids or unique prefixes "
                                        "(as `fleetmine status` prints them)."),
    ledger: str = LEDGER,
) -> None:
    """Re-queue failed jobs: pending again with a fresh attempt count; the workers' sweep takes them."""
    with _connected(ledger, None, None, use_zenoh=False) as (led, _):
        for given in log_ids:
            full = _find_job(led, given)
            job = led.get(full)
            if job is None:
                raise FleetError(f"There is no job {full!r} in the ledger {led.url!r}.")
            if not led.requeue(full):
                raise FleetError(f"The job {full[:16]} is {job.state.value}, not failed; only failed jobs are re-queued.")
            typer.echo(f"{full}  re-queued (was failed after {job.attempts} attempts: {job.error})")


def register(app: typer.Typer) -> None:
    """Add the fleet commands to the ``fleetmine`` app."""
    app.command("upload")(upload_cmd)
    app.command("worker")(worker_cmd)
    app.command("status")(status_cmd)
    app.command("pool")(pool_cmd)
    app.command("retry")(retry_cmd)
    app.command("zenohd-config")(zenohd_config_cmd)
    app.command("ledger-roles")(ledger_roles_cmd)


def standalone() -> typer.Typer:
    """An app with only the fleet commands (``python -m fleetmine.fleet``)."""
    app = typer.Typer(name="fleetmine-fleet", no_args_is_help=True, add_completion=False,
                      pretty_exceptions_enable=False, help="The fleetmine worker pool.")

    @app.callback()
    def _root(verbose: bool = typer.Option(False, "--verbose", "-v", help="Log at INFO level.")) -> None:
        logging.basicConfig(level=(logging.DEBUG if os.environ.get("FLEETMINE_DEBUG") else logging.INFO) if verbose else logging.WARNING,
                            format=f"%(asctime)s {os.getpid()} %(levelname)s %(name)s: %(message)s")

    register(app)
    return app

