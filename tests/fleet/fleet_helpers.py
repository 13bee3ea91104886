"""Helpers of the fleet tests (registered as module ``fleet_helpers`` by conftest.py): a throwaway
PostgreSQL cluster, small MCAP logs built in code, zenoh settings files, worker subprocesses."""

from __future__ import annotations

import os
import pwd
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
PG_BIN = next((p for p in sorted(Path("/usr/lib/postgresql").glob("*/bin"), reverse=True)
               if (p / "initdb").exists()), None) if Path("/usr/lib/postgresql").is_dir() else None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str, interval_s: float = 0.1) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def write_mcap(path: Path, seed: int, messages: int = 3) -> Path:
    """A tiny valid MCAP whose bytes depend on ``seed``."""
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="fleet-tests")
        sid = w.register_schema("test.Blob", "jsonschema", b"{}")
        cid = w.register_channel("/blob", "json", sid)
        for i in range(messages):
            w.add_message(cid, log_time=i + 1, publish_time=i + 1, data=f'{{"seed": {seed}, "i": {i}}}'.encode())
        w.finish()
    return path


def write_truncated(path: Path, seed: int) -> Path:
    """A tiny MCAP cut in the middle of its only chunk: truncated, with nothing to recover."""
    from mcap.reader import make_reader

    write_mcap(path, seed)
    with open(path, "rb") as fh:
        [chunk] = make_reader(fh).get_summary().chunk_indexes
    data = path.read_bytes()
    path.write_bytes(data[: chunk.chunk_start_offset + chunk.chunk_length // 2])
    return path


def slot_pids(parent: int) -> list[int]:
    """The worker-slot processes of a ``worker -j N`` or ``pool`` process (multiprocessing's spawn
    children, not its resource tracker); zombies (no command line) are left out."""
    path = Path(f"/proc/{parent}/task/{parent}/children")
    found = []
    for child in (int(x) for x in (path.read_text().split() if path.exists() else [])):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if "spawn_main" in cmdline:
            found.append(child)
    return found


class PostgresCluster:
    """``initdb`` + ``pg_ctl`` in a temp dir on 127.0.0.1:<free port>, password auth. As root the
    server runs as the ``postgres`` user (postgres refuses root)."""

    def __init__(self) -> None:
        if PG_BIN is None:
            raise RuntimeError("PostgreSQL server binaries are not installed")
        self.root = Path(tempfile.mkdtemp(prefix="fleet-pg-"))
        os.chmod(self.root, 0o755)
        self.data = self.root / "data"
        self.port = free_port()
        self.password = secrets.token_hex(8)
        self.user = "fleet"
        self._as = None
        if os.geteuid() == 0:
            pw = pwd.getpwnam("postgres")
            os.chown(self.root, pw.pw_uid, pw.pw_gid)
            self._as = "postgres"
        pwfile = self.root / "pwfile"
        pwfile.write_text(self.password + "\n")
        self._chown(pwfile)
        self._run("initdb", "-D", str(self.data), "-U", self.user, "-A", "scram-sha-256", "--pwfile", str(pwfile),
                  "--no-sync", "-E", "UTF8")
        self.start()

    def _chown(self, path: Path) -> None:
        if self._as:
            pw = pwd.getpwnam(self._as)
            os.chown(path, pw.pw_uid, pw.pw_gid)

    def _run(self, tool: str, *args: str) -> None:
        cmd = [str(PG_BIN / tool), *args]
        if self._as:
            cmd = ["runuser", "-u", self._as, "--", *cmd]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=60)

    def start(self) -> None:
        opts = (f"-c listen_addresses=127.0.0.1 -p {self.port} -c unix_socket_directories={self.root} "
                "-c fsync=off -c synchronous_commit=off -c max_connections=300")
        self._run("pg_ctl", "-D", str(self.data), "-o", opts, "-l", str(self.root / "log"), "-w", "start")

    def stop(self) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-m", "immediate", "-w", "stop")

    def env(self) -> dict[str, str]:
        return {"PGPASSWORD": self.password}

    def url(self, db: str = "postgres") -> str:
        return f"postgresql://{self.user}@127.0.0.1:{self.port}/{db}"

    def create_db(self) -> str:
        import psycopg

        name = f"t_{secrets.token_hex(6)}"
        with psycopg.connect(self.url(), password=self.password, autocommit=True) as conn:
            conn.execute(f"CREATE DATABASE {name}")
        return self.url(name)

    def destroy(self) -> None:
        try:
            self.stop()
        except subprocess.SubprocessError:
            pass
        shutil.rmtree(self.root, ignore_errors=True)


class LedgerBackend:
    """What a parametrised test needs of a ledger: its URL, the env for subprocesses, an outage."""

    def __init__(self, kind: str, url: str, env: dict[str, str], pg: PostgresCluster | None) -> None:
        self.kind, self.url, self.env, self.pg = kind, url, env, pg

    def outage(self, seconds: float) -> threading.Thread:
        """Make the ledger unavailable for ``seconds`` (in a background thread); returns the thread."""
        def run() -> None:
            if self.pg is not None:
                self.pg.stop()
                time.sleep(seconds)
                self.pg.start()
            else:
                import sqlite3

                conn = sqlite3.connect(self.url.split("://", 1)[1], isolation_level=None)
                conn.execute("BEGIN EXCLUSIVE")
                time.sleep(seconds)
                conn.execute("ROLLBACK")
                conn.close()
        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        return thread


def zenoh_files(folder: Path, endpoint: str, *, lease_ms: int = 1000, prefix: str = "fleet") -> dict[str, Path]:
    """Settings TOMLs: ``router`` (dictionary + listen), ``worker`` / ``uploader`` / ``monitor``
    (client, with their own credentials), and ``intruder`` (no credentials)."""
    users = {"worker": secrets.token_hex(6), "uploader": secrets.token_hex(6), "monitor": secrets.token_hex(6)}
    dictionary = folder / "zenoh.users"
    dictionary.write_text("".join(f"{u}:{p}\n" for u, p in users.items()))
    files = {}
    common = f'prefix = "{prefix}"\nlease_ms = {lease_ms}\nshared_memory = false\n'
    files["router"] = folder / "router.toml"
    files["router"].write_text(f'[zenoh]\n{common}mode = "router"\nlisten = ["{endpoint}"]\n'
                               f'dictionary_file = "{dictionary}"\n')
    for user, password in users.items():
        (folder / f"{user}.password").write_text(password + "\n")
        files[user] = folder / f"{user}.toml"
        files[user].write_text(f'[zenoh]\n{common}connect = ["{endpoint}"]\nuser = "{user}"\n'
                               f'password_file = "{folder / (user + ".password")}"\n')
    files["intruder"] = folder / "intruder.toml"
    files["intruder"].write_text(f'[zenoh]\n{common}connect = ["{endpoint}"]\n')
    return files


def fleet_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleetmine.fleet", "-v", *args]


def subprocess_env(extra: dict[str, str]) -> dict[str, str]:
    env = dict(os.environ)
    env.update(extra)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


class Procs:
    """Worker subprocesses started by a test, ended by pid at teardown."""

    def __init__(self, folder: Path, env: dict[str, str]) -> None:
        self.folder, self.env = folder, env
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, *args: str, name: str = "proc") -> subprocess.Popen[bytes]:
        log = open(self.folder / f"{name}-{len(self.procs)}.log", "wb")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(fleet_cmd(*args), stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                cwd=REPO, start_new_session=True)
        self.procs.append(proc)
        return proc

    def logs(self) -> str:
        return "\n".join(p.read_text(errors="replace")[-4000:] for p in sorted(self.folder.glob("*.log")))

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    os.kill(proc.pid, signal.SIGCONT)
                    proc.terminate()
                except ProcessLookupError:
                    pass
        for proc in self.procs:
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


class Monitor:
    """An authenticated zenoh client collecting every message under ``fleet/jobs/**``."""

    def __init__(self, settings_file: Path, key: str = "fleet/jobs/**") -> None:
        from fleetmine.fleet.transport import Transport, load_settings

        self.lock = threading.Lock()
        self.messages: list[tuple[str, bytes]] = []
        self.transport = Transport(load_settings(settings_file), subscriptions=((key, self._on),))
        if not self.transport.ensure():
            raise AssertionError("the monitor could not connect to the router")

    def _on(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.messages.append((key, payload))

    def of(self, suffix: str) -> list[tuple[str, bytes]]:
        with self.lock:
            return [m for m in self.messages if m[0].endswith("/" + suffix)]

    def close(self) -> None:
        self.transport.close()


class Pool:
    """A test pool: ledger backend + store folder + router + worker subprocesses + a monitor."""

    def __init__(self, tmp: Path, backend: LedgerBackend, net: dict[str, object], *,
                 processor: str = "fleet_plugins:recorder", seconds: float = 0.3, hang_vehicle: str = "") -> None:
        from fleetmine.fleet.ledger import open_ledger
        from fleetmine.fleet.store import open_store

        self.tmp, self.backend, self.net = tmp, backend, net
        self.files: dict[str, Path] = net["files"]  # type: ignore[assignment]
        self.store_dir = tmp / "store"
        self.store = open_store(str(self.store_dir))
        self.ledger = open_ledger(backend.url)
        self.record = tmp / "attempts.txt"
        self.record.touch()
        self.processor = processor
        self.options = [f"record={self.record}", f"seconds={seconds}", f"hang_vehicle={hang_vehicle}"]
        logs = tmp / "logs"
        logs.mkdir(exist_ok=True)
        self.procs = Procs(logs, subprocess_env(backend.env))
        self.monitor = Monitor(self.files["monitor"])

    def worker(self, *extra: str, lease: float = 1.5, name: str = "worker") -> subprocess.Popen[bytes]:
        opts = [a for o in self.options for a in ("--option", o)] if self.processor.startswith("fleet_plugins") else []
        return self.procs.start("worker", "--ledger", self.backend.url, "--store", str(self.store_dir),
                                "--zenoh", str(self.files["worker"]), "--processor", self.processor, *opts,
                                "--lease", str(lease), "--grace", "0.3", "--poll", "0.5", "--backoff", "0.2",
                                *extra, name=name)

    def live(self) -> list[str]:
        return self.monitor.transport.get_live("fleet/workers/*", timeout_s=0.5)

    def wait_workers(self, n: int, timeout_s: float = 30.0) -> None:
        wait_until(lambda: len(self.live()) >= n, timeout_s, f"{n} live workers", interval_s=0.2)

    def upload(self, path: Path, vehicle: str = "veh1", transport: object = "uploader") -> str:
        from fleetmine.fleet.transport import Transport, load_settings
        from fleetmine.fleet.upload import upload

        tr = Transport(load_settings(self.files[transport])) if isinstance(transport, str) else None
        try:
            res = upload(path, vehicle=vehicle, store=self.store, ledger=self.ledger, transport=tr,
                         processor=self.processor)
        finally:
            if tr is not None:
                tr.close()
        return res.announcement.log_id

    def results(self, log_id: str, timeout_s: float = 10.0) -> list[str]:
        """The job's stored result files, once promoted: the ledger marks a job done before its
        attempt is renamed to ``results/`` (attempt.py), so a reader that saw DONE waits briefly."""
        found: list[str] = []

        def promoted() -> bool:
            found[:] = self.store.list(f"results/{log_id}")
            return bool(found)

        wait_until(promoted, timeout_s, f"the result of {log_id[:12]} in the store", interval_s=0.1)
        return found

    def settled(self, n: int) -> bool:
        from fleetmine.fleet.ledger import LedgerUnavailable
        from fleetmine.fleet.model import JobState

        try:
            counts = self.ledger.counts()
        except LedgerUnavailable:
            return False
        return counts[JobState.DONE] + counts[JobState.FAILED] >= n

    def attempts(self) -> list[tuple[str, int, int]]:
        rows = [line.split() for line in self.record.read_text().splitlines() if line.strip()]
        return [(a, int(b), int(c)) for a, b, c in rows]

    def close(self) -> None:
        self.procs.close()
        self.monitor.close()
        self.ledger.close()



def cut_mid_chunk(src: Path, dst: Path, *, chunk_size: int = 4096, keep_chunks: int | None = None) -> Path:
    """``src`` rewritten in chunks of about ``chunk_size`` bytes (log-time order, metadata kept),
    then cut in the middle of a chunk (the last one, or chunk ``keep_chunks``): what a vehicle that
    lost power uploads. Everything before the cut chunk is recoverable."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    whole = dst.with_name(dst.name + ".whole")
    with open(src, "rb") as fin, open(whole, "wb") as fout:
        reader = make_reader(fin)
        header = reader.get_header()
        w = Writer(fout, chunk_size=chunk_size)
        w.start(profile=header.profile, library=header.library)
        for meta in reader.iter_metadata():
            w.add_metadata(meta.name, dict(meta.metadata))
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0), dict(channel.metadata))
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    with open(whole, "rb") as fh:
        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 2, f"{src} makes only {len(chunks)} chunk(s) of {chunk_size} bytes"
    victim = chunks[-1 if keep_chunks is None else keep_chunks]
    data = whole.read_bytes()
    dst.write_bytes(data[: victim.chunk_start_offset + victim.chunk_length // 2])
    whole.unlink()
    return dst
