"""One attempt at one claimed job: fetch, verify, process with lease-renewing beats, commit.

The commit is fenced twice: outputs go to an attempt-specific key
``attempts/<sha256>/<processor>-<version>/<epoch>-<worker>/``, the ledger marks the job done only
if ``(owner, epoch)`` still hold, and only then is the attempt renamed to the final
``results/<sha256>/<processor>-<version>/``. A fenced or stale attempt deletes its own output; a
crash between the ledger commit and the rename is repaired by ``janitor.repair_results``.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from fleetmine.core.errors import FleetError
from fleetmine.fleet.ledger import Ledger, LedgerUnavailable
from fleetmine.fleet.model import Claim, JobEvent, JobState, LogKind, Progress
from fleetmine.fleet.packing import sha256_file
from fleetmine.fleet.processors import Fenced, JobInput, PermanentJobError, Processor, is_permanent
from fleetmine.fleet.store import BlobStore
from fleetmine.fleet.transport import Transport

__all__ = ["AttemptOutcome", "AttemptSettings", "attempt_key", "attempts_prefix", "describe", "result_key", "run_attempt"]

log = logging.getLogger(__name__)


class _Stopping(Exception):
    """The worker is stopping and the job did not finish in time: release it."""


@dataclass(frozen=True, kw_only=True)
class AttemptSettings:
    worker: str
    lease_s: float
    max_attempts: int
    backoff_s: float
    backoff_max_s: float
    stop_timeout_s: float
    progress_interval_s: float
    work_dir: Path | None


@dataclass(frozen=True, kw_only=True)
class AttemptOutcome:
    """``committed``: this attempt's result became the job's; ``infra_error``: the store or the
    ledger failed (the worker backs off)."""

    committed: bool
    state: str
    infra_error: BaseException | None = None


def result_key(log_id: str, processor: Processor) -> str:
    return f"results/{log_id}/{processor.name.replace(':', '.')}-{processor.version}"


def attempts_prefix(log_id: str, processor: Processor) -> str:
    """The folder of every attempt of one job: one ``<epoch>-<worker>`` folder each (``attempt_key``)."""
    return f"attempts/{log_id}/{processor.name.replace(':', '.')}-{processor.version}"


def attempt_key(log_id: str, processor: Processor, epoch: int, worker: str) -> str:
    return f"{attempts_prefix(log_id, processor)}/{epoch}-{worker}"


class _Beats:
    """The ``beat`` given to processors: renews the lease when due, publishes progress, fences."""

    def __init__(self, claim: Claim, ledger: Ledger, transport: Transport | None, settings: AttemptSettings,
                 stop: threading.Event) -> None:
        self.claim, self.ledger, self.transport, self.s, self.stop = claim, ledger, transport, settings, stop
        now = time.monotonic()
        self.renewed_at = now
        self.deadline = now + settings.lease_s
        self.published_at = 0.0
        self.stop_deadline: float | None = None

    def __call__(self, fraction: float, stage: str) -> None:
        now = time.monotonic()
        self._check_stop(now)
        if now - self.renewed_at >= self.s.lease_s / 3:
            self._renew(now, fraction)
        if self.transport is not None and now - self.published_at >= self.s.progress_interval_s:
            self.published_at = now
            self.publish(fraction, stage)

    def _check_stop(self, now: float) -> None:
        if not self.stop.is_set():
            return
        if self.stop_deadline is None:
            self.stop_deadline = now + self.s.stop_timeout_s
        if now > self.stop_deadline:
            raise _Stopping(f"The worker {self.s.worker} is stopping; job {self.claim.job.log_id} is released.")

    def _renew(self, now: float, fraction: float) -> None:
        try:
            lease = self.ledger.renew(self.claim, self.s.lease_s, fraction)
        except LedgerUnavailable as err:
            if now > self.deadline:
                raise Fenced(f"The lease of job {self.claim.job.log_id} ran out while the ledger was "
                             f"unavailable ({err}); the attempt stops.") from err
            return
        if lease is None:
            raise Fenced(f"Job {self.claim.job.log_id} epoch {self.claim.epoch} was taken over; "
                         f"worker {self.s.worker} stops its attempt.")
        self.renewed_at = now
        self.deadline = now + self.s.lease_s

    def publish(self, fraction: float, stage: str) -> None:
        if self.transport is None:
            return
        msg = Progress(log_id=self.claim.job.log_id, worker=self.s.worker, epoch=self.claim.epoch,
                       fraction=round(fraction, 4), stage=stage)
        self.transport.put(self.transport.keys.job(self.claim.job.log_id, "progress"), msg.encode(), block=False)


def _fetch(claim: Claim, store: BlobStore, tmp: Path) -> JobInput:
    job = claim.job
    kind = LogKind(job.kind)
    local = tmp / ("log.mcap" if kind is LogKind.MCAP else "log.tar")
    try:
        key = store.key_of(job.uri)
    except FleetError as err:
        raise PermanentJobError(str(err)) from err
    if not store.exists(key):
        raise PermanentJobError(f"The uploaded log {job.uri!r} is missing from the store {store.url!r}.")
    store.fetch(key, local)
    digest = sha256_file(local)
    if digest != job.log_id:
        raise PermanentJobError(f"The stored log {job.uri!r} has SHA-256 {digest}, not the uploaded {job.log_id}; "
                                "it was altered or truncated in the store.")
    return JobInput(log_id=job.log_id, vehicle=job.vehicle, kind=kind, path=local, epoch=claim.epoch)


def _event(transport: Transport | None, claim: Claim, worker: str, kind: str, **fields: object) -> None:
    if transport is not None:
        ev = JobEvent(kind=kind, log_id=claim.job.log_id, worker=worker, epoch=claim.epoch, **fields)  # type: ignore[arg-type]
        transport.put(transport.keys.job(claim.job.log_id, kind), ev.encode(), block=True)


def _retry_ledger(call, deadline_s: float):  # type: ignore[no-untyped-def]
    """Retry a guarded ledger update through a brief outage (safe: the guard makes it idempotent)."""
    delay, end = 0.1, time.monotonic() + deadline_s
    while True:
        try:
            return call()
        except LedgerUnavailable:
            if time.monotonic() + delay > end:
                raise
            time.sleep(delay)
            delay = min(delay * 2, 2.0)


def _commit(claim: Claim, processor: Processor, store: BlobStore, ledger: Ledger, out: Path,
            s: AttemptSettings, note: str | None) -> bool:
    attempt = attempt_key(claim.job.log_id, processor, claim.epoch, s.worker)
    final = result_key(claim.job.log_id, processor)
    store.put_tree(attempt, out)
    won = _retry_ledger(lambda: ledger.commit(claim, store.uri(final), note), deadline_s=max(s.lease_s * 3, 10.0))
    if not won:  # a retried commit whose first try went through reads as lost: look
        job = _retry_ledger(lambda: ledger.get(claim.job.log_id), deadline_s=s.lease_s)
        won = job is not None and job.state is JobState.DONE and job.epoch == claim.epoch and job.owner == s.worker
    if not won:
        store.delete_tree(attempt)
        return False
    if not store.move_tree(attempt, final):
        store.delete_tree(attempt)  # the final result exists already (a re-queued job)
    return True


def _release(claim: Claim, ledger: Ledger, s: AttemptSettings, message: str, *, charge: bool) -> str:
    backoff = min(s.backoff_s * 2 ** claim.job.attempts, s.backoff_max_s) if charge else min(s.backoff_s, 1.0)
    state = _retry_ledger(lambda: ledger.release(claim, error=message, charge=charge, backoff_s=backoff,
                                                 max_attempts=s.max_attempts), deadline_s=s.lease_s)
    return state.value if state is not None else "fenced"


def describe(err: BaseException, work: Path, log_file: Path, uri: str) -> str:
    """``Type: message`` of an attempt's error, naming the log by its store URI rather than by the
    worker's temporary copy (which is gone once the attempt ends)."""
    text = f"{type(err).__name__}: {err}"
    for local in (log_file, log_file.resolve()):
        text = text.replace(str(local), uri)
    for local in (work, work.resolve()):
        text = text.replace(str(local) + "/", f"<work of {uri}>/")
    return text


def _settle(claim: Claim, ledger: Ledger, transport: Transport | None, s: AttemptSettings,
            err: BaseException, message: str) -> AttemptOutcome:
    """Turn an attempt's exception (``message``: its description) into a ledger state and an event."""
    if isinstance(err, Fenced):
        log.warning("%s", err)
        return AttemptOutcome(committed=False, state="fenced")
    if is_permanent(err):
        failed = _retry_ledger(lambda: ledger.fail(claim, message), deadline_s=s.lease_s)
        if failed:
            _event(transport, claim, s.worker, "failed", error=message, permanent=True)
        return AttemptOutcome(committed=False, state="failed" if failed else "fenced")
    infra = isinstance(err, OSError | LedgerUnavailable | _Stopping)
    state = _release(claim, ledger, s, message, charge=not infra)
    if state != "fenced":
        _event(transport, claim, s.worker, "failed", error=message, permanent=state == "failed")
    log.warning("job %s epoch %d %s after: %s", claim.job.log_id[:12], claim.epoch, state, message)
    return AttemptOutcome(committed=False, state=state,
                          infra_error=err if isinstance(err, OSError | LedgerUnavailable) else None)


def run_attempt(claim: Claim, *, processor: Processor, ledger: Ledger, store: BlobStore,
                transport: Transport | None, settings: AttemptSettings, stop: threading.Event) -> AttemptOutcome:
    """Run one claimed job to done, failed, released or fenced; never raises for job trouble."""
    beats = _Beats(claim, ledger, transport, settings, stop)
    tmp = Path(tempfile.mkdtemp(prefix=f"fleetmine-{claim.job.log_id[:12]}-{claim.epoch}-",
                                dir=settings.work_dir))
    try:
        beats.publish(0.0, "claimed")
        job = _fetch(claim, store, tmp)
        beats(0.0, "fetched")  # renews the lease if the fetch took a third of it
        out = tmp / "out"
        out.mkdir()
        note = processor.process(job, out, beats)
        beats(1.0, "commit")
        if not _commit(claim, processor, store, ledger, out, settings, note if isinstance(note, str) else None):
            raise Fenced(f"Job {claim.job.log_id} epoch {claim.epoch} was taken over before its commit; "
                         "this attempt's output is discarded.")
        _event(transport, claim, settings.worker, "done", result_uri=store.uri(result_key(claim.job.log_id, processor)))
        log.info("job %s epoch %d done by %s", claim.job.log_id[:12], claim.epoch, settings.worker)
        return AttemptOutcome(committed=True, state="done")
    except Exception as err:  # noqa: BLE001 - every failure becomes a ledger state
        message = describe(err, tmp, tmp / ("log.mcap" if claim.job.kind == LogKind.MCAP.value else "log.tar"),
                           claim.job.uri)
        try:
            return _settle(claim, ledger, transport, settings, err, message)
        except LedgerUnavailable as ledger_err:
            log.warning("job %s left to its lease: %s", claim.job.log_id[:12], ledger_err)
            return AttemptOutcome(committed=False, state="abandoned", infra_error=ledger_err)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
