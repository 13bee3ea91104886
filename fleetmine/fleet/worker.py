"""A worker: presence on zenoh, claims in the ledger, one job at a time (one process = one slot).

The loop: drain hints (announcements, liveliness changes) -> sweep the ledger for claimable jobs
-> claim the first one this worker is the rendezvous-preferred owner of (or any after
``grace_s``) -> run it through ``attempt.run_attempt`` -> repeat. The sweep runs at least every
``poll_s``, so an announcement zenoh lost only delays a job. Ledger and store outages are waited
out with exponential backoff; the stop event (SIGTERM in the CLI) ends the loop between jobs.
"""

from __future__ import annotations

import hashlib
import logging
import os
import queue
import re
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from fleetmine.core.errors import FleetError
from fleetmine.fleet.attempt import AttemptOutcome, AttemptSettings, run_attempt
from fleetmine.fleet.janitor import repair_results
from fleetmine.fleet.ledger import Ledger, LedgerUnavailable, open_ledger
from fleetmine.fleet.model import Announcement, Claim, JobRecord, JobState
from fleetmine.fleet.processors import Processor, make_processor
from fleetmine.fleet.store import BlobStore, open_store
from fleetmine.fleet.transport import Transport, ZenohSettings

__all__ = ["Worker", "WorkerConfig", "default_worker_id", "preferred_owner", "run_worker"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class WorkerConfig:
    """Everything a worker process needs; picklable, so ``--concurrency`` can spawn copies.

    Times in seconds. ``lease_s``: a claim's lifetime, renewed every third of it from the job's
    progress beats. ``grace_s``: how long a job waits for its preferred worker before any worker
    takes it. ``poll_s``: the reconcile sweep period. ``stop_timeout_s``: on stop, how long the
    current job may still run before it is released.
    """

    ledger_url: str
    store_url: str
    zenoh: ZenohSettings | None = None
    processor: str = "mine"
    options: tuple[tuple[str, str], ...] = ()
    worker_id: str | None = None
    lease_s: float = 30.0
    grace_s: float = 2.0
    poll_s: float = 5.0
    max_attempts: int = 3
    backoff_s: float = 2.0
    backoff_max_s: float = 300.0
    stop_timeout_s: float = 10.0
    work_dir: str | None = None
    max_jobs: int | None = None
    progress_interval_s: float = 0.25
    labels: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.lease_s <= 0 or self.poll_s <= 0 or self.grace_s < 0:
            raise FleetError(f"The worker needs lease_s > 0, poll_s > 0 and grace_s >= 0, not "
                             f"{self.lease_s}, {self.poll_s} and {self.grace_s}.")


def default_worker_id(index: int = 0) -> str:
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname())
    return f"{host}-{os.getpid()}-{index}"


def _score(worker: str, log_id: str) -> int:
    return int.from_bytes(hashlib.blake2b(f"{worker}|{log_id}".encode(), digest_size=8).digest(), "big")


def preferred_owner(log_id: str, workers: set[str]) -> str:
    """Rendezvous (highest-random-weight) hashing: the live worker that should take ``log_id``."""
    return max(sorted(workers), key=lambda w: _score(w, log_id))


_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_SETTLE_S = 1.0  # after this long connected, an owner without a token counts as gone


@dataclass(frozen=True)
class _Gone:
    """Workers that count as gone: seen leaving (``seen``: monotonic time of the DELETE), or,
    once this worker's view has settled (``settled`` is not None), any worker without a token."""

    seen: dict[str, float]
    live: set[str]
    settled: float | None

    def __contains__(self, worker: object) -> bool:
        if not isinstance(worker, str) or worker in self.live:
            return False
        return worker in self.seen or self.settled is not None

    def since(self, worker: str) -> float:
        return self.seen.get(worker, self.settled or 0.0)

    def any(self) -> bool:
        return bool(self.seen) or self.settled is not None


class _Membership:
    """Live workers seen through liveliness tokens (updated on zenoh's threads)."""

    def __init__(self, prefix: str, wake: threading.Event) -> None:
        self._prefix = prefix.rstrip("/") + "/workers/"
        self._wake = wake
        self._lock = threading.Lock()
        self.live: set[str] = set()
        self.gone: dict[str, float] = {}

    def update(self, key: str, alive: bool) -> None:
        worker = key.removeprefix(self._prefix)
        log.debug("worker %s is %s", worker, "alive" if alive else "gone")
        with self._lock:
            if alive:
                self.live.add(worker)
                self.gone.pop(worker, None)
            else:
                self.live.discard(worker)
                self.gone[worker] = time.monotonic()
        self._wake.set()

    def forget_before(self, when: float) -> None:
        """Drop DELETEs seen before ``when`` (our own link was down: they said nothing of others)."""
        with self._lock:
            self.gone = {w: t for w, t in self.gone.items() if t >= when}

    def snapshot(self) -> tuple[set[str], dict[str, float]]:
        with self._lock:
            return set(self.live), dict(self.gone)


class Worker:
    """One worker slot; ``run(stop)`` returns when ``stop`` is set (or after ``max_jobs`` jobs done or failed)."""

    def __init__(self, config: WorkerConfig, *, ledger: Ledger | None = None, store: BlobStore | None = None,
                 processor: Processor | None = None) -> None:
        self.config = config
        self.id = config.worker_id or default_worker_id()
        self.host = socket.gethostname()
        self.processor = processor or make_processor(config.processor, dict(config.options))
        self.kind = config.processor  # jobs name their processor as uploaded
        self.ledger = ledger or open_ledger(config.ledger_url)
        self.store = store or open_store(config.store_url)
        self.wake = threading.Event()
        self.hints: queue.SimpleQueue[Announcement] = queue.SimpleQueue()
        self.members = _Membership(config.zenoh.prefix if config.zenoh else "fleet", self.wake)
        self.transport = self._transport(config.zenoh)
        self.jobs_done = 0
        self.jobs_settled = 0
        self._infra_delay = 0.0
        self._last_janitor = 0.0
        self._linked_since: float | None = None
        self._distrust_until = 0.0
        self._zenoh_lease_s = config.zenoh.lease_ms / 1000 if config.zenoh else 0.0

    def _transport(self, settings: ZenohSettings | None) -> Transport | None:
        if settings is None:
            return None
        probe = Transport(settings)
        subs = ((probe.keys.announcements, self._on_announcement),)
        return Transport(settings, token=probe.keys.worker(self.id), subscriptions=subs,
                         on_liveliness=self.members.update)

    def _on_announcement(self, _key: str, payload: bytes) -> None:
        try:
            self.hints.put(Announcement.decode(payload))
        except FleetError as err:
            log.warning("%s", err)
        self.wake.set()

    # -- the loop -----------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        log.info("worker %s starts (processor %s, lease %.1f s)", self.id, self.processor.name, self.config.lease_s)
        try:
            while not stop.is_set():
                if self.config.max_jobs is not None and self.jobs_settled >= self.config.max_jobs:
                    break
                delay = self._step(stop)
                if delay > 0:
                    self._idle(delay, stop)
        finally:
            self._heartbeat(current=None, quiet=True)
            if self.transport is not None:
                self.transport.close()
            self.ledger.close()
            log.info("worker %s stopped after %d jobs", self.id, self.jobs_done)

    def _idle(self, delay: float, stop: threading.Event) -> None:
        """Wait up to ``delay`` for a hint, in short slices so that a stop is seen at once."""
        start = time.monotonic()
        end = start + delay
        while not stop.is_set() and not self.wake.is_set() and time.monotonic() < end:
            self.wake.wait(min(0.2, max(end - time.monotonic(), 0.0)))
        self.wake.clear()
        if time.monotonic() - start > delay + max(1.0, self._zenoh_lease_s / 2):
            self._distrust_until = time.monotonic() + _SETTLE_S + self._zenoh_lease_s  # we were frozen

    def _step(self, stop: threading.Event) -> float:
        """One round; the seconds to wait before the next (0: go on at once)."""
        if self.transport is not None:
            self.transport.ensure()
        try:
            self._absorb_hints()
            self._housekeeping()
            claim, wait = self._pick()
        except LedgerUnavailable as err:
            return self._infra_backoff(err)
        if claim is None:
            return wait
        outcome = run_attempt(claim, processor=self.processor, ledger=self.ledger, store=self.store,
                              transport=self.transport, settings=self._attempt_settings(), stop=stop)
        return self._after(outcome)

    def _after(self, outcome: AttemptOutcome) -> float:
        if outcome.state == "fenced":
            # We were probably frozen or cut off: the DELETEs our session saw meanwhile say nothing
            # about the others. Steal nothing until the membership view has settled again.
            self._distrust_until = time.monotonic() + _SETTLE_S + self._zenoh_lease_s
        if outcome.committed:
            self.jobs_done += 1
        if outcome.state in ("done", "failed"):
            self.jobs_settled += 1
        if outcome.infra_error is not None:
            return self._infra_backoff(outcome.infra_error)
        self._infra_delay = 0.0
        return 0.0

    def _infra_backoff(self, err: BaseException) -> float:
        self._infra_delay = min(max(0.25, self._infra_delay * 2), 30.0)
        log.warning("worker %s backs off %.2f s after: %s", self.id, self._infra_delay, err)
        return self._infra_delay

    def _attempt_settings(self) -> AttemptSettings:
        c = self.config
        return AttemptSettings(worker=self.id, lease_s=c.lease_s, max_attempts=c.max_attempts,
                               backoff_s=c.backoff_s, backoff_max_s=c.backoff_max_s,
                               stop_timeout_s=c.stop_timeout_s, progress_interval_s=c.progress_interval_s,
                               work_dir=Path(c.work_dir) if c.work_dir else None)

    def _absorb_hints(self) -> None:
        """Record announced jobs the ledger lacks (idempotent); the sweep follows at once."""
        while True:
            try:
                ann = self.hints.get_nowait()
            except queue.Empty:
                return
            if ann.processor != self.kind:
                continue
            if not _SHA256.match(ann.log_id) or ann.sha256 != ann.log_id:
                log.warning("ignoring an announcement whose log_id is not its SHA-256: %r", ann)
                continue
            self.ledger.add_job(ann)

    def _housekeeping(self) -> None:
        now = time.monotonic()
        if now - self._last_janitor >= self.config.poll_s:
            self._last_janitor = now
            self._heartbeat(current=None)
            repair_results(self.ledger, self.store, processor=self.processor, name=self.kind, limit=100)

    def _heartbeat(self, *, current: str | None, quiet: bool = False) -> None:
        try:
            self.ledger.heartbeat(self.id, self.host, current, self.jobs_done)
        except LedgerUnavailable:
            if not quiet:
                raise

    # -- choosing a job -----------------------------------------------------------------------
    def _membership(self) -> tuple[set[str], _Gone]:
        if self.transport is None or not self.transport.linked():
            self._linked_since = None
            return {self.id}, _Gone({}, {self.id}, None)
        if time.monotonic() < self._distrust_until:
            self.members.forget_before(time.monotonic())
            live = self.members.snapshot()[0] | {self.id}
            return live, _Gone({}, live, None)
        if self._linked_since is None:
            self._linked_since = time.monotonic()
            self.members.forget_before(self._linked_since)
        live, seen = self.members.snapshot()
        live.add(self.id)
        settled = self._linked_since + _SETTLE_S
        return live, _Gone(seen, live, settled if time.monotonic() >= settled else None)

    def _pick(self) -> tuple[Claim | None, float]:
        """Claim a job if one is ours to take now; else None and how long to wait."""
        live, gone = self._membership()
        now = self.ledger.now()
        mono = time.monotonic()
        wait = self.config.poll_s
        for job, since in self._candidates(now, gone, mono):
            preferred = preferred_owner(job.log_id, live) == self.id
            waited = now - since
            if preferred or waited >= self.config.grace_s:
                steal = job.owner if job.owner in gone else None
                claim = self.ledger.claim(job.log_id, self.id, self.config.lease_s, steal_from=steal)
                if claim is not None:
                    log.info("worker %s claimed %s epoch %d%s", self.id, job.log_id[:12], claim.epoch,
                             f" from gone {steal}" if steal else "")
                    return claim, 0.0
            else:
                wait = min(wait, self.config.grace_s - waited)
        return None, max(wait, 0.01)

    def _candidates(self, now: float, gone: _Gone, mono: float) -> list[tuple[JobRecord, float]]:
        """Claimable jobs with the ledger time since which they have been claimable."""
        found: list[tuple[JobRecord, float]] = []
        for job in self.ledger.claimable(64, self.kind):
            if job.state is JobState.PENDING:
                found.append((job, max(job.updated_at, job.not_before)))
            else:
                found.append((job, float(job.lease_until or now)))
        if gone.any():
            claimable = {j.log_id for j, _ in found}
            for job in self.ledger.running(self.kind):
                if job.owner in gone and job.log_id not in claimable:
                    found.append((job, now - (mono - gone.since(job.owner or ""))))
        return found


def run_worker(config: WorkerConfig, stop: threading.Event | None = None) -> int:
    """Run one worker until ``stop`` (a fresh event if None); the number of jobs it committed."""
    worker = Worker(config)
    worker.run(stop or threading.Event())
    return worker.jobs_done
