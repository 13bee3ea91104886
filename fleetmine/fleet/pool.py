"""Processes: N worker slots on one host (``--concurrency``) and the one-machine pool (router + N).

Each slot is its own process (spawned, so no state leaks from the parent), with its own zenoh
session and liveliness token: a stuck slot cannot stall the others, and CPU-bound mining uses
every core. SIGTERM/SIGINT stops the slots gracefully (each finishes or releases its job).
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import Any

from fleetmine.core.errors import FleetError
from fleetmine.fleet.transport import ZenohSettings, open_router, router_locators
from fleetmine.fleet.worker import WorkerConfig, default_worker_id, run_worker

__all__ = ["run_pool", "run_slots", "slot_configs", "stop_on_signals"]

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


def _slot_main(config: WorkerConfig, log_level: int) -> None:
    logging.basicConfig(level=log_level, format="%(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    with stop_on_signals(stop):
        run_worker(config, stop)


def slot_configs(config: WorkerConfig, concurrency: int) -> list[WorkerConfig]:
    """``concurrency`` copies of ``config`` with distinct worker ids."""
    if concurrency < 1:
        raise FleetError(f"The concurrency must be at least 1, not {concurrency}.")
    base = config.worker_id or default_worker_id()
    base = base.removesuffix("-0")
    return [replace(config, worker_id=f"{base}-{i}") for i in range(concurrency)]


def _start(configs: Sequence[WorkerConfig]) -> list[BaseProcess]:
    ctx = multiprocessing.get_context("spawn")
    procs: list[BaseProcess] = []
    for cfg in configs:
        proc = ctx.Process(target=_slot_main, args=(cfg, logging.getLogger().getEffectiveLevel()),
                           name=f"fleetmine-worker-{cfg.worker_id}")
        proc.start()
        procs.append(proc)
    return procs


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


def run_slots(configs: Sequence[WorkerConfig], stop: threading.Event) -> None:
    """Run one process per config until ``stop`` or until every process has ended."""
    procs = _start(configs)
    try:
        while not stop.wait(0.5):
            if not any(p.is_alive() for p in procs):
                break
    finally:
        stop_timeout = max(c.stop_timeout_s for c in configs) + 5.0
        _stop(procs, stop_timeout)
    failed = [p.exitcode for p in procs if p.exitcode not in (0, -signal.SIGTERM)]
    if failed and not stop.is_set():
        raise FleetError(f"Worker processes ended with exit codes {failed}; see their log above.")


def run_pool(router: ZenohSettings, config: WorkerConfig, *, workers: int, stop: threading.Event,
             on_ready: Any = None) -> None:
    """Start a Python zenoh router on ``router.listen`` and ``workers`` slots connected to it."""
    if router.dictionary_file is not None and router.user is None and config.zenoh is None:
        raise FleetError("The pool's router requires authentication (dictionary_file), so its settings file "
                         "must also give the user and password its own workers connect with.")
    session = open_router(router)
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
