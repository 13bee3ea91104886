"""The pool heals itself: dead slots restarted with backoff (noted in the ledger, shown by status),
failed jobs re-queued by hand, failure accounting, and no empty folders left by commits."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import fleet_helpers as fh
import pytest
from typer.testing import CliRunner

from fleetmine.fleet.ledger import open_ledger
from fleetmine.fleet.model import Announcement, JobState
from fleetmine.fleet.store import open_store

pytestmark = pytest.mark.timeout(120)


def _ann(n: int) -> Announcement:
    sha = f"{n:064x}"
    return Announcement(log_id=sha, uri=f"/store/logs/{sha}.mcap", sha256=sha, vehicle="veh1", size=10,
                        processor="noop")


def test_fail_counts_the_attempt_requeue_and_restarts(pg_env: fh.LedgerBackend) -> None:
    led = open_ledger(pg_env.url)
    try:
        led.add_job(_ann(1))
        claim = led.claim(_ann(1).log_id, "w1", 30.0)
        assert claim is not None and led.fail(claim, "IngestError: bad") is True
        job = led.get(_ann(1).log_id)
        assert job.state is JobState.FAILED and job.attempts == 1
        assert led.requeue(_ann(1).log_id) is True
        assert led.requeue(_ann(1).log_id) is False  # pending now, not failed
        job = led.get(_ann(1).log_id)
        assert job.state is JobState.PENDING and job.attempts == 0 and job.owner is None
        again = led.claim(job.log_id, "w2", 30.0)
        assert again is not None and again.epoch == 2  # fencing epochs keep growing
        assert led.commit(again, "/store/results/x", "lost 10 bytes") is True
        assert led.get(job.log_id).error == "lost 10 bytes"
        led.record_restart("w1", "h", "killed by SIGKILL")
        time.sleep(0.01)  # SQLite's clock counts milliseconds
        led.record_restart("w2", "h", "exit code 1")
        assert [r[0] for r in led.restarts()] == ["w2", "w1"]
    finally:
        led.close()


def test_store_commits_leave_no_empty_folders(tmp_path: Path) -> None:
    store = open_store(str(tmp_path / "s"))
    tree = tmp_path / "tree"
    tree.mkdir()
    (tree / "a.txt").write_text("x")
    store.put_tree("attempts/id1/noop-1/1-w1", tree)
    assert store.move_tree("attempts/id1/noop-1/1-w1", "results/id1/noop-1")
    assert not (tmp_path / "s" / "attempts").exists()
    store.put_tree("attempts/id2/noop-1/1-w1", tree)
    store.put_tree("attempts/id2/noop-1/2-w2", tree)
    store.delete_tree("attempts/id2/noop-1/1-w1")
    assert (tmp_path / "s" / "attempts" / "id2" / "noop-1" / "2-w2").is_dir()  # a sibling keeps its parents
    store.delete_tree("attempts/id2/noop-1/2-w2")
    assert not (tmp_path / "s" / "attempts").exists() and (tmp_path / "s").is_dir()


def test_a_killed_slot_is_restarted_and_status_shows_it(tmp_path: Path) -> None:
    ledger_url, store_dir = f"sqlite://{tmp_path / 'ledger.db'}", tmp_path / "store"
    env = fh.subprocess_env({})
    log = open(tmp_path / "worker.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(fh.fleet_cmd("worker", "-j", "2", "--no-zenoh", "--ledger", ledger_url, "--store",
                                         str(store_dir), "--processor", "noop", "--poll", "0.3"),
                            stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        fh.wait_until(lambda: len(fh.slot_pids(proc.pid)) == 2, 60, "two slots")
        first = fh.slot_pids(proc.pid)
        led = open_ledger(ledger_url)
        fh.wait_until(lambda: len(led.workers(30.0)) == 2, 60, "two heartbeating slots")
        os.kill(first[0], signal.SIGKILL)
        fh.wait_until(lambda: len(fh.slot_pids(proc.pid)) == 2 and first[0] not in fh.slot_pids(proc.pid), 30,
                      "the restarted slot")
        [(worker, _host, _at, reason)] = led.restarts()
        assert reason.startswith("killed by SIGKILL; restarted after")
        out = subprocess.run(fh.fleet_cmd("status", "--ledger", ledger_url, "--json"), capture_output=True,
                             env=env, timeout=60, check=True)
        status = json.loads(out.stdout)
        assert status["restart_count"] == 1 and status["restarts"][0]["worker"] == worker
        text = subprocess.run(fh.fleet_cmd("status", "--ledger", ledger_url), capture_output=True, env=env,
                              timeout=60, check=True).stdout.decode()
        assert "1 worker restarts" in text and "SIGKILL" in text
        # the restarted slot works: a job uploaded now is done
        from fleetmine.fleet.upload import upload

        res = upload(fh.write_mcap(tmp_path / "a.mcap", 1), vehicle="v", store=open_store(str(store_dir)),
                     ledger=led, transport=None, processor="noop")
        fh.wait_until(lambda: led.get(res.announcement.log_id).state is JobState.DONE, 30, "the job")
        led.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(30)
        log.close()
    assert rc == 0, (tmp_path / "worker.log").read_text()[-3000:]
    assert "died (killed by SIGKILL); restart 1 in" in (tmp_path / "worker.log").read_text()


def test_a_misconfigured_slot_is_not_restarted(tmp_path: Path) -> None:
    out = subprocess.run(fh.fleet_cmd("worker", "-j", "2", "--no-zenoh", "--ledger", f"sqlite://{tmp_path / 'l.db'}",
                                      "--store", str(tmp_path / "s"), "--processor", "nosuch"),
                         capture_output=True, env=fh.subprocess_env({}), timeout=90)
    assert out.returncode == 1
    err = out.stderr.decode()
    assert "exit codes [3, 3]" in err and "nosuch" in err and "restart" not in err


def test_retry_requeues_a_failed_job_by_prefix(tmp_path: Path) -> None:
    from fleetmine.fleet.cli import standalone

    url = f"sqlite://{tmp_path / 'ledger.db'}"
    led = open_ledger(url)
    for n in (1, 2):
        led.add_job(_ann(n))
    claim = led.claim(_ann(1).log_id, "w1", 30.0)
    led.fail(claim, "IngestError: bad bytes")
    runner = CliRunner()
    result = runner.invoke(standalone(), ["retry", _ann(1).log_id[-64:][:60], "--ledger", url])
    assert result.exit_code == 0, result.output
    assert "re-queued (was failed after 1 attempts: IngestError: bad bytes)" in result.output
    assert led.get(_ann(1).log_id).state is JobState.PENDING
    result = runner.invoke(standalone(), ["retry", _ann(2).log_id, "--ledger", url])
    assert result.exit_code == 1 and "is pending, not failed" in result.stderr
    result = runner.invoke(standalone(), ["retry", "abcdef", "--ledger", url])
    assert result.exit_code == 1 and "No failed job has a log id starting with 'abcdef'" in result.stderr
    led.close()
