"""Least privilege on zenoh, with real sessions in separate processes: the router's access-control
rules (generated from the [access] table) let a vehicle announce only under its own prefix, keep
vehicles away from worker keys, and keep workers from announcing logs."""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
import threading
import time
from pathlib import Path

import fleet_helpers as fh
import pytest

from fleetmine.core.errors import FleetError
from fleetmine.fleet.acl import AccessPlan, access_control, load_access, zenohd_config
from fleetmine.fleet.transport import (
    Transport,
    ZenohSettings,
    load_settings,
    open_router,
)

pytestmark = pytest.mark.timeout(120)
VEHICLES = ("car7", "car8")


def _vehicle_files(folder: Path, endpoint: str) -> dict[str, Path]:
    """Per-vehicle users added to the router's dictionary, and their settings files."""
    files = {}
    with open(folder / "zenoh.users", "a") as users:
        for vehicle in VEHICLES:
            password = secrets.token_hex(6)
            users.write(f"{vehicle}:{password}\n")
            (folder / f"{vehicle}.password").write_text(password + "\n")
            files[vehicle] = folder / f"{vehicle}.toml"
            files[vehicle].write_text(f'[zenoh]\nprefix = "fleet"\nlease_ms = 1000\nshared_memory = false\n'
                                      f'connect = ["{endpoint}"]\nuser = "{vehicle}"\n'
                                      f'password_file = "{folder / (vehicle + ".password")}"\n')
    return files


class _Seen:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.keys: list[str] = []
        self.tokens: list[str] = []

    def on(self, key: str, _payload: bytes) -> None:
        with self.lock:
            self.keys.append(key)

    def token(self, key: str, alive: bool) -> None:
        with self.lock:
            if alive:
                self.tokens.append(key)


def _client(settings: Path, *args: str) -> None:
    out = subprocess.run([sys.executable, str(fh.HERE / "fleet_acl_client.py"), str(settings), *args],
                         capture_output=True, env=fh.subprocess_env({}), timeout=60)
    assert out.returncode == 0, out.stderr.decode()[-2000:]


def test_roles_are_enforced_by_the_router(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{fh.free_port()}"
    files = fh.zenoh_files(tmp_path, endpoint)
    files.update(_vehicle_files(tmp_path, endpoint))
    plan = AccessPlan(vehicles=VEHICLES, workers=("worker",), monitors=("monitor",))
    router = open_router(load_settings(files["router"]), access_control(plan))
    seen = _Seen()
    # observers in this process: a worker-role subscriber (announcements, tokens), a monitor (jobs)
    worker = Transport(load_settings(files["worker"]), token="fleet/workers/w1",
                       subscriptions=(("fleet/*/logs/*", seen.on),), on_liveliness=seen.token)
    monitor = Transport(load_settings(files["monitor"]), subscriptions=(("fleet/jobs/**", seen.on),))
    try:
        assert worker.ensure() and monitor.ensure()
        fh.wait_until(lambda: monitor.get_live("fleet/workers/*", 0.5) == ["fleet/workers/w1"], 10, "the token")
        _client(files["car7"], "--token", "fleet/workers/car7-fake",
                "--put", "fleet/car8/logs/forged",        # another vehicle's prefix
                "--put", "fleet/jobs/forged/done",         # a completion event
                "--put", "fleet/jobs/forged/progress",     # fake progress
                "--put", "fleet/car7/logs/own")            # its own prefix: the one allowed
        _client(files["worker"], "--token", "fleet/workers/w2",
                "--put", "fleet/car7/logs/from-a-worker",  # workers may not announce
                "--put", "fleet/jobs/j1/progress")         # but report progress
        _client(files["uploader"], "--put", "fleet/car7/logs/unlisted-user")  # a user without a role
        fh.wait_until(lambda: "fleet/jobs/j1/progress" in seen.keys, 10, "the worker's progress")
        time.sleep(0.5)
        with seen.lock:
            assert sorted(seen.keys) == ["fleet/car7/logs/own", "fleet/jobs/j1/progress"]
            assert "fleet/workers/w2" in seen.tokens and "fleet/workers/car7-fake" not in seen.tokens
    finally:
        worker.close()
        monitor.close()
        router.close()


def test_pool_runs_its_router_with_the_access_table(tmp_path: Path) -> None:
    """`fleetmine pool` with an [access] table: car7's announcement reaches the workers and its job
    is done; an announcement car7 forges for car8 is dropped by the router."""
    endpoint = f"tcp/127.0.0.1:{fh.free_port()}"
    files = fh.zenoh_files(tmp_path, endpoint)
    files.update(_vehicle_files(tmp_path, endpoint))
    worker_lines = [line for line in files["worker"].read_text().splitlines() if line.startswith(("user", "password_file"))]
    pool_cfg = tmp_path / "pool.toml"
    pool_cfg.write_text(files["router"].read_text() + "\n".join(worker_lines) + "\n\n[access]\n"
                        'vehicles = ["car7", "car8"]\nworkers = ["worker"]\nmonitors = ["monitor"]\n')
    ledger, store = f"sqlite://{tmp_path / 'ledger.db'}", str(tmp_path / "store")
    env = fh.subprocess_env({})
    log = open(tmp_path / "pool.log", "wb")  # noqa: SIM115 - closed below
    pool = subprocess.Popen(fh.fleet_cmd("pool", "--ledger", ledger, "--store", store, "--workers", "1",
                                         "--zenoh", str(pool_cfg), "--processor", "checksum", "--poll", "30"),
                            stdout=log, stderr=subprocess.STDOUT, env=env)
    seen = _Seen()
    spy = None
    try:
        monitor = Transport(load_settings(files["monitor"]), retry_s=0.2)
        fh.wait_until(monitor.ensure, 60, "the pool's router")
        fh.wait_until(lambda: len(monitor.get_live("fleet/workers/*", 0.5)) == 1, 60, "the pool's worker")
        spy = Transport(load_settings(files["worker"]), subscriptions=(("fleet/*/logs/*", seen.on),))
        assert spy.ensure()
        time.sleep(0.5)
        for vehicle, path in (("car7", fh.write_mcap(tmp_path / "a.mcap", 1)), ("car8", fh.write_mcap(tmp_path / "b.mcap", 2))):
            out = subprocess.run(fh.fleet_cmd("upload", str(path), "--vehicle", vehicle, "--ledger", ledger, "--store",
                                              store, "--zenoh", str(files["car7"]), "--processor", "checksum"),
                                 capture_output=True, env=env, timeout=60, check=True)
            assert b"announced" in out.stdout
        from fleetmine.fleet.ledger import open_ledger
        from fleetmine.fleet.model import JobState

        led = open_ledger(ledger)
        fh.wait_until(lambda: led.counts()[JobState.DONE] == 1, 30, "car7's job, dispatched by its announcement")
        time.sleep(1.0)
        assert led.counts()[JobState.PENDING] == 1  # car8's forged announcement never reached the worker
        assert [k.split("/")[1] for k in seen.keys] == ["car7"]
        led.close()
        monitor.close()
    finally:
        if spy is not None:
            spy.close()
        pool.terminate()
        rc = pool.wait(30)
        log.close()
    text = (tmp_path / "pool.log").read_text()
    assert rc == 0 and "access control on" in text, text[-3000:]


def test_zenohd_config_and_the_table(tmp_path: Path) -> None:
    import zenoh

    cfg = tmp_path / "router.toml"
    cfg.write_text('[zenoh]\nprefix = "fleet"\nmode = "router"\nlisten = ["tcp/127.0.0.1:7447"]\n'
                   'dictionary_file = "/etc/fleetmine/zenoh.users"\n\n'
                   '[access]\nvehicles = ["car7"]\nworkers = ["worker"]\n')
    plan = load_access(cfg)
    assert plan == AccessPlan(vehicles=("car7",), workers=("worker",))
    from typer.testing import CliRunner

    from fleetmine.fleet.cli import standalone

    result = CliRunner().invoke(standalone(), ["zenohd-config", "--zenoh", str(cfg), "-o", str(tmp_path / "z.json5")])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "z.json5").read_text()
    zenoh.Config.from_json5(text)  # the installed zenoh accepts the file as it is
    data = json.loads(text.split("\n", 1)[1])
    assert data["mode"] == "router" and data["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert data["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/etc/fleetmine/zenoh.users"
    assert data["access_control"] == access_control(plan)
    assert zenohd_config(load_settings(cfg), None).count("access_control") == 0
    with pytest.raises(FleetError, match="both vehicles and workers"):
        AccessPlan(vehicles=("x",), workers=("x",))
    with pytest.raises(FleetError, match="needs authentication"):
        open_router(ZenohSettings(mode="router", listen=("tcp/127.0.0.1:0",)), access_control(plan))
