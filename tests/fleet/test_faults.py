"""Faults and bad input: authentication, ledger / router / store outages, poison, graceful stop."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import fleet_helpers as fh
import pytest

from fleetmine.fleet.model import Announcement, JobState
from fleetmine.fleet.transport import Transport, ZenohSettings, load_settings, open_router

pytestmark = pytest.mark.timeout(120)


def _logs(folder: Path, n: int, start: int = 0) -> list[Path]:
    folder.mkdir(exist_ok=True)
    return [fh.write_mcap(folder / f"log{i}.mcap", seed=i) for i in range(start, start + n)]


def _all_done_once(pool: fh.Pool, ids: list[str]) -> None:
    for log_id in ids:
        job = pool.ledger.get(log_id)
        assert job.state is JobState.DONE, (job, pool.procs.logs())
        assert pool.results(log_id) == [f"results/{log_id}/fleet_plugins.recorder-1/checksum.json"]


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_unauthenticated_sessions_are_refused(pool: fh.Pool, tmp_path: Path) -> None:
    import zenoh

    from fleetmine.fleet.transport import zenoh_config

    intruder = load_settings(pool.files["intruder"])
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(zenoh_config(intruder))
    wrong = load_settings(pool.files["worker"], password="not-the-password")
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(zenoh_config(wrong))
    assert Transport(intruder).ensure() is False
    # A peer without credentials opens (peers retry in the background) but is never linked:
    # it neither sees progress nor reaches the workers with an announcement.
    heard: list[str] = []
    peer = Transport(intruder.with_endpoints(mode="peer"), subscriptions=(("fleet/**", lambda k, p: heard.append(k)),))
    assert peer.ensure() and not peer.linked()
    pool.worker()
    pool.wait_workers(1)
    [good, foreign] = _logs(tmp_path / "in", 2)
    stored = pool.store.put_file("logs/foreign.mcap", foreign)
    sha = __import__("fleetmine.fleet.packing", fromlist=["sha256_file"]).sha256_file(foreign)
    fake = Announcement(log_id=sha, uri=stored, sha256=sha, vehicle="evil", processor=pool.processor)
    peer.put("fleet/evil/logs/" + sha, fake.encode())
    log_id = pool.upload(good)
    fh.wait_until(lambda: pool.settled(1), 30, "the authenticated upload")
    time.sleep(1.0)
    assert pool.ledger.get(sha) is None  # the intruder's announcement never reached a worker
    assert pool.ledger.get(log_id).state is JobState.DONE
    assert [k for k in heard if "/jobs/" in k] == [] and pool.monitor.of("progress")  # (it hears only itself)
    peer.close()


def test_ledger_outage_is_waited_out(pool: fh.Pool, tmp_path: Path) -> None:
    pool.worker()
    pool.worker()
    pool.wait_workers(2)
    ids = [pool.upload(p) for p in _logs(tmp_path / "in", 12)]
    fh.wait_until(lambda: len(pool.attempts()) >= 2, 20, "work to start")
    pool.backend.outage(3.0).join()
    fh.wait_until(lambda: pool.settled(12), 60, "all jobs after the outage")
    _all_done_once(pool, ids)


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_router_restart(pool: fh.Pool, tmp_path: Path) -> None:
    pool.worker()
    pool.worker()
    pool.wait_workers(2)
    logs = _logs(tmp_path / "in", 8)
    ids = [pool.upload(p) for p in logs[:4]]
    pool.net["router"].close()  # type: ignore[attr-defined]
    pool.net["router"] = None
    ids += [pool.upload(p) for p in logs[4:6]]  # announcements are lost: the sweep finds them
    time.sleep(2.0)
    pool.net["router"] = open_router(pool.net["router_settings"])  # type: ignore[arg-type]
    pool.wait_workers(2)
    ids += [pool.upload(p) for p in logs[6:]]
    fh.wait_until(lambda: pool.settled(8), 60, "all jobs after the restart")
    _all_done_once(pool, ids)


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_store_refusing_writes_is_retried_without_charging_the_job(pool: fh.Pool, tmp_path: Path) -> None:
    (pool.store_dir / "attempts").write_text("not a folder")  # every result write fails (ENOTDIR)
    pool.worker()
    ids = [pool.upload(p) for p in _logs(tmp_path / "in", 3)]
    fh.wait_until(lambda: len(pool.attempts()) >= 4, 30, "failed attempts")
    job = pool.ledger.get(ids[0])
    assert job.state in (JobState.PENDING, JobState.RUNNING) and job.attempts == 0
    (pool.store_dir / "attempts").unlink()
    fh.wait_until(lambda: pool.settled(3), 60, "all jobs once the store is back")
    _all_done_once(pool, ids)
    assert all(pool.ledger.get(i).attempts == 0 for i in ids)


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_transient_errors_become_poison(pool: fh.Pool, tmp_path: Path) -> None:
    pool.worker("--max-attempts", "2")
    [log] = _logs(tmp_path / "in", 1)
    log_id = pool.upload(log, vehicle="flaky")
    fh.wait_until(lambda: pool.settled(1), 30, "the poison job")
    job = pool.ledger.get(log_id)
    assert job.state is JobState.FAILED and job.attempts == 2
    assert job.error.startswith("Gave up after 2 attempts; the last error was: TransientJobError: The flaky")
    out = fh.subprocess.run(fh.fleet_cmd("status", "--ledger", pool.backend.url, "--json"), capture_output=True,
                            env=pool.procs.env, timeout=30, check=True)
    assert json.loads(out.stdout)["failures"][0]["error"] == job.error


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_sigterm_finishes_a_short_job_and_releases_a_long_one(tmp_path: Path, backend: fh.LedgerBackend,
                                                              zenoh_net: dict[str, object]) -> None:
    pool = fh.Pool(tmp_path, backend, zenoh_net, seconds=1.5)
    try:
        proc = pool.worker("--stop-timeout", "5")
        [short, long_] = _logs(tmp_path / "in", 2)
        short_id = pool.upload(short)
        fh.wait_until(lambda: len(pool.attempts()) == 1, 20, "the short job to start")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
        assert pool.ledger.get(short_id).state is JobState.DONE
        pool.options[1] = "seconds=30"
        proc = pool.worker("--stop-timeout", "0.3")
        long_id = pool.upload(long_)
        fh.wait_until(lambda: len(pool.attempts()) == 2, 20, "the long job to start")
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0 and time.monotonic() - t0 < 10
        job = pool.ledger.get(long_id)
        assert job.state is JobState.PENDING and job.attempts == 0 and job.owner is None
    finally:
        pool.close()


def test_settings_for_router_need_a_listen_endpoint() -> None:
    with pytest.raises(Exception, match="needs at least one listen endpoint"):
        open_router(ZenohSettings(mode="router"))
