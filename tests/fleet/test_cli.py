"""The commands as a user runs them: ``pool`` (router + workers), ``upload``, ``status``, help."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import fleet_helpers as fh
import pytest
from typer.testing import CliRunner

pytestmark = pytest.mark.timeout(120)


def _pool_settings(tmp: Path) -> tuple[Path, Path, str]:
    endpoint = f"tcp/127.0.0.1:{fh.free_port()}"
    files = fh.zenoh_files(tmp, endpoint)
    worker = files["worker"].read_text().split("\n", 1)[1]
    pool = tmp / "pool.toml"  # the router's dictionary plus the credentials its workers use
    pool.write_text(files["router"].read_text() + "".join(line + "\n" for line in worker.splitlines()
                                                            if line.startswith(("user", "password_file"))))
    return pool, files["uploader"], endpoint


def test_pool_upload_status_and_graceful_stop(tmp_path: Path) -> None:
    pool_cfg, uploader_cfg, endpoint = _pool_settings(tmp_path)
    ledger, store = f"sqlite://{tmp_path / 'ledger.db'}", str(tmp_path / "store")
    env = fh.subprocess_env({})
    log = open(tmp_path / "pool.log", "wb")  # noqa: SIM115
    pool = subprocess.Popen(fh.fleet_cmd("pool", "--ledger", ledger, "--store", store, "--workers", "2",
                                         "--zenoh", str(pool_cfg), "--processor", "checksum", "--lease", "2",
                                         "--poll", "0.5"), stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        from fleetmine.fleet.transport import Transport, load_settings

        monitor = Transport(load_settings(tmp_path / "monitor.toml"), retry_s=0.2)
        fh.wait_until(monitor.ensure, 60, "the pool's router")
        fh.wait_until(lambda: len(monitor.get_live("fleet/workers/*", 0.5)) == 2, 60, "the pool's workers")
        good = fh.write_mcap(tmp_path / "a.mcap", 1)
        bad = fh.write_truncated(tmp_path / "b.mcap", 2)
        for path in (good, good, bad):
            out = subprocess.run(fh.fleet_cmd("upload", str(path), "--vehicle", "car7", "--ledger", ledger,
                                              "--store", store, "--zenoh", str(uploader_cfg), "--processor", "checksum"),
                                 capture_output=True, env=env, timeout=60, check=True).stdout.decode()
            assert "announced" in out
        def status() -> dict:  # type: ignore[type-arg]
            out = subprocess.run(fh.fleet_cmd("status", "--ledger", ledger, "--json"), capture_output=True,
                                 env=env, timeout=60, check=True)
            return json.loads(out.stdout)
        fh.wait_until(lambda: status()["counts"]["done"] == 1 and status()["counts"]["failed"] == 1, 60, "results")
        assert "truncated" in status()["failures"][0]["error"]
        victim = fh.slot_pids(pool.pid)[0]  # the pool heals itself: a SIGKILLed worker comes back
        os.kill(victim, signal.SIGKILL)
        fh.wait_until(lambda: status()["restart_count"] == 1, 30, "the restart in the ledger")
        fh.wait_until(lambda: len(monitor.get_live("fleet/workers/*", 0.5)) == 2
                      and victim not in fh.slot_pids(pool.pid), 60, "the restarted worker's token")
        assert "killed by SIGKILL" in status()["restarts"][0]["reason"]
        monitor.close()
    finally:
        pool.send_signal(signal.SIGTERM)
        rc = pool.wait(30)
        log.close()
    assert rc == 0, (tmp_path / "pool.log").read_text()[-3000:]


def test_help_of_every_command() -> None:
    from fleetmine.fleet.cli import standalone

    runner = CliRunner()
    for command in ("upload", "worker", "status", "pool"):
        result = runner.invoke(standalone(), [command, "--help"])
        assert result.exit_code == 0 and "--ledger" in result.output, result.output


def test_upload_of_a_missing_ledger_folder_is_a_clear_error(tmp_path: Path) -> None:
    from fleetmine.fleet.cli import standalone

    log = fh.write_mcap(tmp_path / "a.mcap", 1)
    result = CliRunner().invoke(standalone(), ["upload", str(log), "--vehicle", "v", "--no-zenoh",
                                               "--ledger", f"sqlite://{tmp_path}/no/ledger.db", "--store", str(tmp_path / "s")])
    assert result.exit_code == 1 and "does not exist" in result.stderr


def test_worker_concurrency_runs_one_process_per_slot(tmp_path: Path) -> None:
    from fleetmine.fleet.ledger import open_ledger
    from fleetmine.fleet.model import JobState
    from fleetmine.fleet.store import open_store
    from fleetmine.fleet.transport import Transport, load_settings, open_router
    from fleetmine.fleet.upload import upload

    endpoint = f"tcp/127.0.0.1:{fh.free_port()}"
    files = fh.zenoh_files(tmp_path, endpoint)
    router = open_router(load_settings(files["router"]))
    ledger_url, store_dir = f"sqlite://{tmp_path / 'ledger.db'}", tmp_path / "store"
    log = open(tmp_path / "worker.log", "wb")  # noqa: SIM115
    proc = subprocess.Popen(fh.fleet_cmd("worker", "--concurrency", "2", "--ledger", ledger_url, "--store",
                                         str(store_dir), "--zenoh", str(files["worker"]), "--processor", "sleep",
                                         "--option", "seconds=1", "--lease", "2", "--poll", "0.5", "--grace", "0.2"),
                            stdout=log, stderr=subprocess.STDOUT, env=fh.subprocess_env({}))
    monitor = Transport(load_settings(files["monitor"]))
    try:
        fh.wait_until(lambda: len(monitor.get_live("fleet/workers/*", 0.5)) == 2, 60, "two slots")
        ledger, store = open_ledger(ledger_url), open_store(str(store_dir))
        ids = [upload(fh.write_mcap(tmp_path / f"{i}.mcap", i), vehicle="v", store=store, ledger=ledger,
                      transport=None, processor="sleep").announcement.log_id for i in range(4)]
        fh.wait_until(lambda: len({j.owner for j in ledger.running()}) == 2, 20, "both slots busy at once")
        fh.wait_until(lambda: ledger.counts()[JobState.DONE] == 4, 30, "four jobs")
        assert {ledger.get(i).state for i in ids} == {JobState.DONE}
        ledger.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(30)
        monitor.close()
        router.close()
        log.close()
    assert rc == 0, (tmp_path / "worker.log").read_text()[-3000:]
