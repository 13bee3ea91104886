"""The pool end to end, over a real router with authentication and worker subprocesses."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import fleet_helpers as fh
import pytest

from fleetmine.fleet.model import JobEvent, JobState, Progress

pytestmark = pytest.mark.timeout(120)


def _logs(folder: Path, n: int, start: int = 0) -> list[Path]:
    folder.mkdir(exist_ok=True)
    return [fh.write_mcap(folder / f"log{i}.mcap", seed=i) for i in range(start, start + n)]


def test_upload_mine_commit_progress_and_events(pool: fh.Pool, tmp_path: Path) -> None:
    pool.worker()
    pool.worker()
    pool.wait_workers(2)
    ids = [pool.upload(p) for p in _logs(tmp_path / "in", 6)]
    assert pool.upload(tmp_path / "in" / "log0.mcap") == ids[0]  # same bytes: one job
    bad = pool.upload(fh.write_truncated(tmp_path / "bad.mcap", 99))
    fh.wait_until(lambda: pool.settled(7), 60, "7 settled jobs")
    for log_id in ids:
        job = pool.ledger.get(log_id)
        assert job.state is JobState.DONE, pool.procs.logs()
        checksum = json.loads((Path(job.result_uri) / "checksum.json").read_text())
        assert checksum["sha256"] == log_id
    failed = pool.ledger.get(bad)
    assert failed.state is JobState.FAILED and "truncated" in failed.error and failed.attempts == 1
    assert failed.uri in failed.error and "fleetmine-" not in failed.error  # the store URI, not a temp copy
    fh.wait_until(lambda: len(pool.monitor.of("done")) >= 6 and pool.monitor.of("failed"), 5, "events")
    done = [JobEvent.decode(p) for _, p in pool.monitor.of("done")]
    assert sorted(e.log_id for e in done) == sorted(ids)
    [fail] = [JobEvent.decode(p) for _, p in pool.monitor.of("failed")]
    assert fail.log_id == bad and fail.permanent and "truncated" in fail.error
    progress = [Progress.decode(p) for _, p in pool.monitor.of("progress")]
    assert {p.log_id for p in progress} >= set(ids) and all(0 <= p.fraction <= 1 for p in progress)
    out = subprocess.run(fh.fleet_cmd("status", "--ledger", pool.backend.url, "--json", "--zenoh",
                                      str(pool.files["monitor"])),
                         capture_output=True, env=pool.procs.env, timeout=30, check=True)
    status = json.loads(out.stdout)
    assert status["counts"] == {"pending": 0, "running": 0, "done": 6, "failed": 1}
    assert len(status["live_tokens"]) == 2 and len(status["workers"]) == 2
    assert status["done_last_minute"] == 6
    assert "truncated" in status["failures"][0]["error"]
    text = subprocess.run(fh.fleet_cmd("status", "--ledger", pool.backend.url), capture_output=True,
                          env=pool.procs.env, timeout=30, check=True).stdout.decode()
    assert "done: 6" in text and "truncated" in text


def test_lost_announcement_is_found_by_the_sweep(pool: fh.Pool, tmp_path: Path) -> None:
    pool.worker()
    [log] = _logs(tmp_path / "in", 1)
    log_id = pool.upload(log, transport=None)  # recorded, never announced
    fh.wait_until(lambda: pool.settled(1), 30, "the unannounced job")
    assert pool.ledger.get(log_id).state is JobState.DONE


def _running(pool: fh.Pool, log_id: str, epoch: int) -> bool:
    job = pool.ledger.get(log_id)
    return job.state is JobState.RUNNING and job.epoch == epoch


def _owner_proc(pool: fh.Pool, log_id: str) -> subprocess.Popen[bytes]:
    pid = next(pid for lid, _, pid in pool.attempts() if lid == log_id)
    return next(p for p in pool.procs.procs if p.pid == pid)


@pytest.mark.parametrize("fault", ["sigkill", "sigstop", "hang"])
def test_takeover(tmp_path: Path, backend: fh.LedgerBackend, zenoh_net: dict[str, object], fault: str) -> None:
    pool = fh.Pool(tmp_path, backend, zenoh_net, seconds=3.0, hang_vehicle="stuck")
    try:
        pool.worker()
        pool.worker()
        pool.wait_workers(2)
        [log] = _logs(tmp_path / "in", 1)
        log_id = pool.upload(log, vehicle="stuck" if fault == "hang" else "veh1")
        fh.wait_until(lambda: len(pool.attempts()) == 1, 20, "the first attempt")
        victim = _owner_proc(pool, log_id)
        t0 = time.monotonic()
        if fault != "hang":
            victim.send_signal(signal.SIGKILL if fault == "sigkill" else signal.SIGSTOP)
        fh.wait_until(lambda: _running(pool, log_id, 2), 15, "the takeover")
        takeover = time.monotonic() - t0
        # SIGKILL and SIGSTOP: the token goes (ms / the 1 s zenoh lease); a hang: the 1.5 s job lease.
        # Loose bounds for loaded CI machines; benchmarks/fleet.py prints the precise times.
        assert takeover < {"sigkill": 5.0, "sigstop": 6.0, "hang": 6.0}[fault], takeover
        if fault != "hang":
            fh.wait_until(lambda: "from gone" in pool.procs.logs(), 5, "a takeover through the lost token")
        if fault == "sigstop":
            time.sleep(0.5)
            victim.send_signal(signal.SIGCONT)  # wakes up fenced: its attempt must not commit
        fh.wait_until(lambda: pool.settled(1), 30, "the result")
        job = pool.ledger.get(log_id)
        assert job.state is JobState.DONE and job.epoch == 2, pool.procs.logs()
        assert [e for e in pool.attempts() if e[0] == log_id][1][1] == 2
        results = pool.results(log_id)
        assert results == [f"results/{log_id}/fleet_plugins.recorder-1/checksum.json"]
        if fault == "sigstop":
            fh.wait_until(lambda: "was taken over" in pool.procs.logs(), 10, "the fenced worker's log")
            assert pool.ledger.get(log_id).epoch == 2
    finally:
        pool.close()
