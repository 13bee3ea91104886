"""Processes: N worker slots on one host (``--concurrency``) and the one-machine pool (router + N).

Each slot is its own process (spawned, so no state leaks from the parent), with its own zenoh
session and liveliness token: a stuck slot cannot stall the others, and CPU-bound mining uses
every core. SIGTERM/SIGINT stops the slots gracefully (each finishes or releases its job). A slot that dies
(SIGKILL, out of memory, a crash) is restarted with backoff; each restart is logged and noted in
the ledger, where ``fleetmine status`` shows it.
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import socket
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import Any

from fleetmine.core.errors import FleetError, FleetmineError
from fleetmine.fleet.acl import AccessPlan, access_control
from fleetmine.fleet.ledger import Ledger, LedgerUnavailable, open_ledger
from fleetmine.fleet.transport import ZenohSettings, open_router, router_locators
from fleetmine.fleet.worker import Worker, WorkerConfig, default_worker_id

__all__ = ["CONFIG_ERROR", "RestartPolicy", "run_pool", "run_slots", "slot_configs", "stop_on_signals"]

log = logging.getLogger(__name__)


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """Set ``stop`` on SIGTERM / SIGINT while the block runs (main thread only); restore after."""
    def handler(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


CONFIG_ERROR = 3  # a slot's exit code when its configuration is wrong: restarting cannot help


def _slot_main(config: WorkerConfig, log_level: int) -> None:
    logging.basicConfig(level=log_level, format="%(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    with stop_on_signals(stop):
        try:
            worker = Worker(config)
        except LedgerUnavailable:
            raise  # may pass: the supervisor restarts the slot with backoff
        except FleetmineError as err:
            log.error("worker %s cannot start: %s", config.worker_id, err)
            raise SystemExit(CONFIG_ERROR) from err
        worker.run(stop)


def slot_configs(config: WorkerConfig, concurrency: int) -> list[WorkerConfig]:
    """``concurrency`` copies of ``config`` with distinct worker ids."""
    if concurrency < 1:
        raise FleetError(f"The concurrency must be at least 1, not {concurrency}.")
    base = config.worker_id or default_worker_id()
    base = base.removesuffix("-0")
    return [replace(config, worker_id=f"{base}-{i}") for i in range(concurrency)]


@dataclass(frozen=True, kw_only=True)
class RestartPolicy:
    """How dead slots come back: after ``backoff_s``, doubled for each death that came less than
    ``stable_s`` after its start (up to ``backoff_max_s``); ``give_up_after`` such quick deaths in
    a row end the slot for good."""

    backoff_s: float = 1.0
    backoff_max_s: float = 60.0
    stable_s: float = 30.0
    give_up_after: int = 8


@dataclass(kw_only=True)
class _Slot:
    config: WorkerConfig
    proc: BaseProcess | None = None
    started: float = 0.0
    restarts: int = 0
    quick_deaths: int = 0
    restart_at: float | None = None
    ended: int | None = None  # the exit code of a slot that is not coming back


def _spawn(slot: _Slot) -> None:
    ctx = multiprocessing.get_context("spawn")
    proc = ctx.Process(target=_slot_main, args=(slot.config, logging.getLogger().getEffectiveLevel()),
                       name=f"fleetmine-worker-{slot.config.worker_id}")
    proc.start()
    slot.proc, slot.started, slot.restart_at = proc, time.monotonic(), None


def _stop(procs: Sequence[BaseProcess], timeout_s: float) -> None:
    for proc in procs:
        if proc.is_alive() and proc.pid is not None:
            proc.terminate()  # SIGTERM: graceful
    for proc in procs:
        proc.join(timeout_s)
        if proc.is_alive():
            log.warning("worker process %s did not stop in %.0f s; killing it", proc.pid, timeout_s)
            proc.kill()
            proc.join(5)


def _death_reason(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class _Supervisor:
    """Watches the slots, restarts the dead ones with backoff and notes each restart in the ledger."""

    def __init__(self, configs: Sequence[WorkerConfig], policy: RestartPolicy) -> None:
        self.slots = [_Slot(config=c) for c in configs]
        self.policy = policy
        self.host = socket.gethostname()
        self._ledger: Ledger | None = None

    def check(self, now: float) -> None:
        for slot in self.slots:
            if slot.ended is not None:
                continue
            if slot.restart_at is not None:
                if now >= slot.restart_at:
                    slot.restarts += 1
                    _spawn(slot)
                continue
            assert slot.proc is not None
            if not slot.proc.is_alive():
                self._died(slot, now)

    def _died(self, slot: _Slot, now: float) -> None:
        assert slot.proc is not None
        code, wid = slot.proc.exitcode, slot.config.worker_id
        if code == 0 or code == CONFIG_ERROR:
            slot.ended = code  # done (max_jobs) or misconfigured: restarting cannot help
            return
        slot.quick_deaths = slot.quick_deaths + 1 if now - slot.started < self.policy.stable_s else 1
        if slot.quick_deaths > self.policy.give_up_after:
            log.error("worker %s died %d times in a row soon after starting (%s); giving up on it",
                      wid, slot.quick_deaths, _death_reason(code))
            slot.ended = code
            return
        delay = min(self.policy.backoff_s * 2 ** (slot.quick_deaths - 1), self.policy.backoff_max_s)
        reason = f"{_death_reason(code)}; restarted after {delay:.1f} s"
        log.warning("worker %s (pid %s) died (%s); restart %d in %.1f s", wid, slot.proc.pid,
                    _death_reason(code), slot.restarts + 1, delay)
        slot.restart_at = now + delay
        self._note(wid or "", reason)

    def _note(self, worker: str, reason: str) -> None:
        try:
            if self._ledger is None:
                self._ledger = open_ledger(self.slots[0].config.ledger_url)
            self._ledger.record_restart(worker, self.host, reason)
        except (FleetmineError, OSError) as err:  # the restart matters more than its record
            log.warning("could not record the restart of %s in the ledger: %s", worker, err)

    def all_ended(self) -> bool:
        return all(s.ended is not None for s in self.slots)

    def close(self, timeout_s: float) -> None:
        _stop([s.proc for s in self.slots if s.proc is not None], timeout_s)
        if self._ledger is not None:
            self._ledger.close()


def run_slots(configs: Sequence[WorkerConfig], stop: threading.Event,
              policy: RestartPolicy | None = None) -> None:
    """Run one process per config until ``stop`` or until every slot has ended; a slot that dies
    (signal, crash, lost ledger at start) is restarted with backoff, one that exits 0 (its
    ``max_jobs`` reached) or with a configuration error stays ended."""
    sup = _Supervisor(configs, policy or RestartPolicy())
    for slot in sup.slots:
        _spawn(slot)
    try:
        while not stop.wait(0.5):
            sup.check(time.monotonic())
            if sup.all_ended():
                break
    finally:
        sup.close(max(c.stop_timeout_s for c in configs) + 5.0)
    failed = [s.ended for s in sup.slots if s.ended not in (None, 0)]
    if failed and not stop.is_set():
        raise FleetError(f"Worker processes ended with exit codes {failed}; see their log above.")


def run_pool(router: ZenohSettings, config: WorkerConfig, *, workers: int, stop: threading.Event,
             on_ready: Any = None, access: AccessPlan | None = None) -> None:
    """Start a Python zenoh router on ``router.listen`` (enforcing ``access``, the fleet's roles,
    when given) and ``workers`` slots connected to it."""
    if router.dictionary_file is not None and router.user is None and config.zenoh is None:
        raise FleetError("The pool's router requires authentication (dictionary_file), so its settings file "
                         "must also give the user and password its own workers connect with.")
    worker_user = (config.zenoh or router).user
    if access is not None and worker_user not in access.workers:
        raise FleetError(f"The pool's workers connect as {worker_user!r}, which the [access] table does not list "
                         f"among the workers {list(access.workers)}.")
    session = open_router(router, access_control(access) if access is not None else None)
    try:
        locators = router_locators(session) or list(router.listen)
        client = (config.zenoh or router).with_endpoints(connect=tuple(locators), listen=(), mode="client")
        client = replace(client, dictionary_file=None)
        log.info("pool router listens on %s; starting %d workers", locators, workers)
        if on_ready is not None:
            on_ready(locators)
        run_slots(slot_configs(replace(config, zenoh=client), workers), stop)
    finally:
        session.close()
