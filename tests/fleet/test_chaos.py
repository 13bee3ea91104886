"""Chaos: 100 logs from 4 uploader processes, 3 workers SIGKILLed and SIGSTOPped at random, plus
a 2-slot ``worker -j 2`` whose slot is SIGKILLed and must come back by itself.

Every result must be committed exactly once, nothing lost; uploads cut mid-chunk (power lost on the
vehicle) are recovered and processed with their loss recorded; uploads with nothing recoverable
fail with their message.
Bounded: the chaos loop ends at a deadline, every wait has a timeout, processes end by pid.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import fleet_helpers as fh
import pytest

from fleetmine.fleet.janitor import repair_results
from fleetmine.fleet.model import JobEvent, JobState
from fleetmine.fleet.processors import make_processor

N_LOGS, N_BAD, N_CUT, N_WORKERS, N_UPLOADERS = 100, 8, 6, 3, 4


def _cut(folder: Path, i: int) -> Path:
    whole = fh.write_mcap(folder / f"whole{i}.mcap", i, messages=40)
    return fh.cut_mid_chunk(whole, folder / f"cut{i}.mcap", chunk_size=256)


def _inputs(folder: Path) -> tuple[list[Path], set[int], set[int]]:
    folder.mkdir()
    bad = set(list(range(5, N_LOGS, 12))[:N_BAD])
    cut = set(list(range(9, N_LOGS, 15))[:N_CUT]) - bad
    paths = [fh.write_truncated(folder / f"bad{i}.mcap", i) if i in bad else
             _cut(folder, i) if i in cut else fh.write_mcap(folder / f"log{i}.mcap", i) for i in range(N_LOGS)]
    return paths, bad, cut


def _uploaders(pool: fh.Pool, paths: list[Path]) -> list[subprocess.Popen[bytes]]:
    script = str(fh.HERE / "fleet_uploader.py")
    procs = []
    for k in range(N_UPLOADERS):
        files = [str(p) for p in paths[k::N_UPLOADERS]]
        procs.append(subprocess.Popen([sys.executable, script, pool.backend.url, str(pool.store_dir),
                                       str(pool.files["uploader"]), f"veh{k}", pool.processor, *files],
                                      env=pool.procs.env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
    return procs


class _Chaos:
    """Kills (and replaces) or freezes (then thaws) a random worker every ~1 s, one freeze at a time."""

    def __init__(self, pool: fh.Pool, seed: int) -> None:
        self.pool, self.rng = pool, random.Random(seed)
        self.workers = [pool.worker() for _ in range(N_WORKERS)]
        self.frozen: tuple[subprocess.Popen[bytes], float] | None = None
        self.kills = self.stops = 0

    def step(self) -> None:
        now = time.monotonic()
        if self.frozen is not None and now >= self.frozen[1]:
            self.frozen[0].send_signal(signal.SIGCONT)
            self.frozen = None
        victims = [w for w in self.workers if w.poll() is None and (self.frozen is None or w is not self.frozen[0])]
        victim = self.rng.choice(victims)
        if self.frozen is None and self.rng.random() < 0.5:
            victim.send_signal(signal.SIGSTOP)
            self.frozen = (victim, now + self.rng.uniform(1.5, 2.5))
            self.stops += 1
        else:
            victim.send_signal(signal.SIGKILL)
            victim.wait(10)
            self.workers.remove(victim)
            self.workers.append(self.pool.worker())
            self.kills += 1

    def thaw(self) -> None:
        if self.frozen is not None:
            self.frozen[0].send_signal(signal.SIGCONT)
            self.frozen = None


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_chaos_exactly_once(pool: fh.Pool, tmp_path: Path) -> None:
    paths, bad, cut = _inputs(tmp_path / "in")
    chaos = _Chaos(pool, seed=7)
    slots = pool.worker("--concurrency", "2", name="slots")  # a supervisor: never a victim itself
    pool.wait_workers(N_WORKERS + 2)
    uploaders = _uploaders(pool, paths)
    deadline = time.monotonic() + 100
    slot_victim = None
    while not pool.settled(N_LOGS) and time.monotonic() < deadline:
        time.sleep(chaos.rng.uniform(0.6, 1.2))
        if chaos.kills + chaos.stops < 16:
            chaos.step()
        if slot_victim is None and chaos.kills + chaos.stops >= 4:
            slot_victim = fh.slot_pids(slots.pid)[0]
            os.kill(slot_victim, signal.SIGKILL)
    chaos.thaw()
    assert slot_victim is not None
    fh.wait_until(lambda: len(fh.slot_pids(slots.pid)) == 2 and slot_victim not in fh.slot_pids(slots.pid), 30,
                  "the killed slot restarted by its supervisor")
    restarts = pool.ledger.restarts()
    assert [r[3].split(";")[0] for r in restarts] == ["killed by SIGKILL"], restarts
    for up in uploaders:
        assert up.wait(30) == 0, up.stderr.read() if up.stderr else ""
    fh.wait_until(lambda: pool.settled(N_LOGS), 60, "every job settled", interval_s=0.3)

    counts = pool.ledger.counts()
    assert counts[JobState.DONE] == N_LOGS - N_BAD and counts[JobState.FAILED] == N_BAD, pool.procs.logs()
    ids = {p: __import__("fleetmine.fleet.packing", fromlist=["x"]).sha256_file(p) for p in paths}
    for i, path in enumerate(paths):
        job = pool.ledger.get(ids[path])
        result = f"results/{job.log_id}/fleet_plugins.recorder-1"
        if i in bad:
            assert job.state is JobState.FAILED and "truncated" in job.error, job
            assert "Nothing could be recovered" in job.error and job.uri in job.error and job.attempts == 1
        elif i in cut:
            assert job.state is JobState.DONE and job.error.startswith("recovered a truncated upload: lost "), job
            assert pool.results(job.log_id) == [f"{result}/checksum.json", f"{result}/recovery.json"]
        else:
            assert job.state is JobState.DONE and job.error is None
            assert pool.results(job.log_id) == [f"{result}/checksum.json"]
    repair_results(pool.ledger, pool.store, processor=make_processor(pool.processor, dict(
        o.split("=", 1) for o in pool.options)), limit=N_LOGS)
    assert pool.store.list("attempts") == []  # stale attempts of killed/frozen workers are gone
    assert not (pool.store_dir / "attempts").exists() or list((pool.store_dir / "attempts").iterdir()) == []
    done_events = [JobEvent.decode(p).log_id for _, p in pool.monitor.of("done")]
    assert len(done_events) == len(set(done_events))  # never a second completion
    attempts = pool.attempts()
    takeovers = sum(1 for job in pool.ledger.jobs() if job.epoch >= 2)
    print(f"\n{pool.backend.kind}: {len(attempts)} attempts for {N_LOGS} logs, {takeovers} takeovers, "
          f"{chaos.kills} SIGKILLs, {chaos.stops} SIGSTOPs, {len(done_events)} done events, "
          f"{len(cut)} cut uploads recovered, {len(restarts)} slot restart(s)")
    assert chaos.kills >= 3 and chaos.stops >= 3 and takeovers >= 1
