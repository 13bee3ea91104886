"""Fleet worker-pool benchmark: dispatch rate, upload-to-result latency, scaling, takeover times.

    .venv/bin/python benchmarks/fleet.py [--jobs 300] [--cpu-jobs 12] [--spin-rounds 40]
                                         [--lease 2.0] [--zenoh-lease-ms 1000] [--workdir DIR]

Everything runs on 127.0.0.1: a Python zenoh router (this process), worker subprocesses
(``python -m fleetmine.fleet worker``), a SQLite ledger and a folder store in a temp dir.

Every rate is jobs / (time from the work being available to the last job done): for the pool,
the first job's ``created_at`` to the last ``finished_at`` on the ledger's clock (the logs are put
in the store first, then the ledger rows are added in one quick loop, while the workers idle);
for the baselines, the same jobs in the same run timed in-process. Each measurement runs
``--repeat`` times (REPEAT = 3) and the medians are printed, with every run listed.

1. Dispatch: ``--jobs`` no-op jobs are put into the ledger while one worker idles. Baseline, same
   run: the bare ledger claim + commit round trip in this process (no store, no zenoh, no
   processes).
2. Latency: a small raw KITTI drive (4 synthetic frames) uploaded to a warm ``mine`` worker,
   timed from the upload call to the ``done`` event on zenoh (median of 3); skipped with a
   message when fleetmine.mining cannot be imported.
3. Scaling: ``--cpu-jobs`` CPU-bound ``spin`` jobs with 1 worker, then with 2; the throughput
   ratio (target >= 1.7x on 2 cores). Baseline, same run: the same work in 1 vs 2 bare processes,
   which shows what the cores give at that moment on a shared machine.
4. Takeover: a 20 s ``sleep`` job's worker is SIGKILLed (then, separately, SIGSTOPped); the time
   until a second worker holds the job (epoch 2), with the configured job and zenoh leases.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from fleetmine.fleet.ledger import Ledger, open_ledger
from fleetmine.fleet.model import Announcement, JobEvent, JobState
from fleetmine.fleet.store import open_store
from fleetmine.fleet.transport import Transport, ZenohSettings, open_router, router_locators
from fleetmine.fleet.upload import upload

REPO = Path(__file__).resolve().parents[1]
REPEAT = 3  # runs of dispatch and of scaling; medians are reported


class Bench:
    """One benchmark environment: router, ledger, store, worker subprocesses."""

    def __init__(self, root: Path, args: argparse.Namespace) -> None:
        self.root, self.args = root, args
        router = ZenohSettings(mode="router", listen=("tcp/127.0.0.1:0",), lease_ms=args.zenoh_lease_ms)
        self.router = open_router(router)
        self.endpoint = router_locators(self.router)[0]
        self.client = ZenohSettings(connect=(self.endpoint,), lease_ms=args.zenoh_lease_ms)
        self.cfg = root / "zenoh.toml"
        self.cfg.write_text(f'[zenoh]\nconnect = ["{self.endpoint}"]\nlease_ms = {args.zenoh_lease_ms}\n')
        self.procs: list[subprocess.Popen[bytes]] = []
        self.events: list[tuple[float, JobEvent]] = []
        self.monitor = Transport(self.client, subscriptions=(("fleet/jobs/*/done", self._on_done),))
        self.monitor.ensure()
        self.n = 0
        self.started = 0

    def _on_done(self, _key: str, payload: bytes) -> None:
        self.events.append((time.monotonic(), JobEvent.decode(payload)))

    def fresh(self) -> tuple[Ledger, str, Path]:
        self.n += 1
        url = f"sqlite://{self.root / f'ledger{self.n}.db'}"
        return open_ledger(url), url, self.root / f"store{self.n}"

    def worker(self, url: str, store: Path, processor: str, *opts: str) -> subprocess.Popen[bytes]:
        self.started += 1
        log = open(self.root / f"worker{self.started}.log", "wb")  # noqa: SIM115 - lives with the process
        cmd = [sys.executable, "-m", "fleetmine.fleet", "-v", "worker", "--ledger", url, "--store", str(store),
               "--zenoh", str(self.cfg), "--processor", processor, "--lease", str(self.args.lease),
               "--grace", "0.2", "--poll", "0.5", *opts]
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO)
        self.procs.append(proc)
        return proc

    def wait_live(self, n: int, timeout_s: float = 60) -> None:
        end = time.monotonic() + timeout_s
        while len(self.monitor.get_live("fleet/workers/*", 0.5)) < n:
            if time.monotonic() > end:
                raise SystemExit(f"workers did not come up; see {self.root}/worker*.log")
            time.sleep(0.1)

    def stop_workers(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGCONT)
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
        self.procs.clear()
        time.sleep(1.5)  # let the router forget their tokens

    def close(self) -> None:
        self.stop_workers()
        self.monitor.close()
        self.router.close()


def _tiny_mcap(path: Path, text: str) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        cid = w.register_channel("/bench", "json", w.register_schema("bench", "jsonschema", b"{}"))
        w.add_message(cid, log_time=1, publish_time=1, data=f'"{text}"'.encode())
        w.finish()
    return path


def _fake_jobs(ledger: Ledger, store_dir: Path, n: int, processor: str, tag: str) -> list[str]:
    """``n`` tiny logs put in the store, then their ledger rows added in one quick loop (so the
    time from the first row to the last result is the pool's, not the store's)."""
    store = open_store(str(store_dir))
    staged = []
    for i in range(n):
        src = _tiny_mcap(store_dir.parent / f"blob-{tag}-{i}.mcap", f"{tag}{i}")
        sha = __import__("hashlib").sha256(src.read_bytes()).hexdigest()
        staged.append((sha, store.put_file(f"logs/{sha}.mcap", src)))
    for sha, uri in staged:
        ledger.add_job(Announcement(log_id=sha, uri=uri, sha256=sha, vehicle="bench", processor=processor))
    return [sha for sha, _ in staged]


def _wait_settled(ledger: Ledger, n: int, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while True:
        counts = ledger.counts()
        if counts[JobState.DONE] + counts[JobState.FAILED] >= n:
            return
        if time.monotonic() > end:
            raise SystemExit(f"only {counts} after {timeout_s} s")
        time.sleep(0.05)


def _elapsed(ledger: Ledger) -> float:
    """First job's creation to the last job's finish, on the ledger's clock."""
    jobs = ledger.jobs(JobState.DONE, limit=100_000)
    return max(j.finished_at or 0.0 for j in jobs) - min(j.created_at for j in jobs)


def bench_baseline(root: Path, n: int, name: str = "baseline.db") -> float:
    """The same definition as the pool's rate: jobs / (jobs available -> last commit), in-process."""
    ledger = open_ledger(f"sqlite://{root / name}")
    for i in range(n):
        ledger.add_job(Announcement(log_id=f"{i:064x}", uri="u", sha256="s", vehicle="b", processor="noop"))
    t0 = time.perf_counter()
    for i in range(n):
        claim = ledger.claim(f"{i:064x}", "w", 30.0)
        ledger.commit(claim, "r")  # type: ignore[arg-type]
    return n / (time.perf_counter() - t0)


def bench_dispatch(b: Bench, n: int) -> float:
    ledger, url, store = b.fresh()
    b.worker(url, store, "noop")
    b.wait_live(1)
    _fake_jobs(ledger, store, n, "noop", "d")
    _wait_settled(ledger, n, 300)
    rate = n / _elapsed(ledger)
    b.stop_workers()
    return rate


def bench_latency(b: Bench) -> list[float] | str:
    try:
        import fleetmine.mining  # noqa: F401
        from fleetmine.samples import generate, write_kitti_raw
    except ImportError as err:
        return f"skipped: fleetmine.mining is not importable ({err})"
    ledger, url, store_dir = b.fresh()
    store = open_store(str(store_dir))
    b.worker(url, store_dir, "mine")
    b.wait_live(1)
    uploader = Transport(b.client)
    times = []
    for seed in range(4):  # the first one warms the worker up (imports, model load)
        drive = generate(kind="kitti", frames=4, seed=seed, size="small")
        folder = write_kitti_raw(drive, b.root / f"raw{seed}").parent
        t0 = time.monotonic()
        res = upload(folder, vehicle="car1", store=store, ledger=ledger, transport=uploader)
        log_id = res.announcement.log_id
        end = t0 + 300
        while not any(e.log_id == log_id for _, e in b.events) and time.monotonic() < end:
            time.sleep(0.01)
        done_at = next((t for t, e in b.events if e.log_id == log_id), None)
        if done_at is None:
            return f"failed: {ledger.get(log_id)}"
        if seed > 0:
            times.append(done_at - t0)
    uploader.close()
    b.stop_workers()
    return times


def _spin(rounds: int) -> None:
    acc = 0
    for _ in range(rounds):
        for i in range(100_000):
            acc = (acc * 31 + i) & 0xFFFFFFFF


def machine_scaling(jobs: int, rounds: int) -> float:
    """Baseline, same run: the same spin work in 1 vs 2 bare processes (what the cores allow now)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    rates = []
    for procs in (1, 2):
        with ctx.Pool(procs) as pool:
            pool.map(_spin, [1] * procs, chunksize=1)  # started and warm before the clock runs
            t0 = time.monotonic()
            pool.map(_spin, [rounds] * jobs, chunksize=1)
            rates.append(jobs / (time.monotonic() - t0))
    return rates[1] / rates[0]


def bench_scaling(b: Bench, jobs: int, rounds: int) -> tuple[float, float]:
    """Throughput, jobs / (first job created -> last job finished), with 1 then 2 idle, live workers."""
    rates = []
    for workers in (1, 2):
        ledger, url, store = b.fresh()
        for _ in range(workers):
            b.worker(url, store, "spin", "--option", f"rounds={rounds}")
        b.wait_live(workers)
        _fake_jobs(ledger, store, jobs, "spin", f"s{workers}")
        _wait_settled(ledger, jobs, 600)
        rates.append(jobs / _elapsed(ledger))
        print(f"  spin with {workers} worker(s): {rates[-1]:.2f} jobs/s (load average {os.getloadavg()[0]:.1f})")
        b.stop_workers()
    return rates[0], rates[1]


def bench_takeover(b: Bench, fault: signal.Signals) -> float:
    ledger, url, store = b.fresh()
    pids = [b.worker(url, store, "sleep", "--option", "seconds=20", "--option", "steps=200") for _ in range(2)]
    b.wait_live(2)
    [log_id] = _fake_jobs(ledger, store, 1, "sleep", f"t{fault.name}")
    while (job := ledger.get(log_id)) is None or job.state is not JobState.RUNNING:
        time.sleep(0.01)
    time.sleep(0.5)
    owner = ledger.get(log_id).owner or ""
    victim = next(p for p in pids if owner.split("-")[-2] == str(p.pid))
    t0 = time.monotonic()
    victim.send_signal(fault)
    while ledger.get(log_id).epoch < 2:
        if time.monotonic() - t0 > 60:
            raise SystemExit("no takeover within 60 s")
        time.sleep(0.01)
    took = time.monotonic() - t0
    b.stop_workers()
    return took


def _runs(values: list[float], fmt: str = ".2f") -> str:
    return " / ".join(format(v, fmt) for v in values)


def _print_dispatch(b: Bench, root: Path, args: argparse.Namespace) -> None:
    """``--repeat`` runs, each the in-process baseline then the pool; medians of both."""
    runs = []
    for k in range(max(1, args.repeat)):
        base = bench_baseline(root, 500, f"baseline{k}.db")
        rate = bench_dispatch(b, args.jobs)
        runs.append((base, rate))
        print(f"  run: bare ledger {base:.0f}/s, pool {rate:.1f} jobs/s (load average {os.getloadavg()[0]:.1f})")
    base = statistics.median(r[0] for r in runs)
    rate = statistics.median(r[1] for r in runs)
    print(f"dispatch (no-op jobs, 1 worker, SQLite), medians of {len(runs)} runs: {rate:.1f} jobs/s "
          f"[{_runs([r[1] for r in runs], '.1f')}]; bare ledger claim+commit {base:.0f}/s in-process "
          f"[{_runs([r[0] for r in runs], '.0f')}]; ratio {statistics.median(r[1] / r[0] for r in runs):.3f}")


def _print_latency(b: Bench) -> None:
    lat = bench_latency(b)
    if isinstance(lat, str):
        print(f"upload-to-result latency (mine, 4-frame raw KITTI): {lat}")
    else:
        print(f"upload-to-result latency (mine, 4-frame raw KITTI, warm worker): median "
              f"{statistics.median(lat):.2f} s over {len(lat)} ({', '.join(f'{x:.2f}' for x in lat)})")


def _print_scaling(b: Bench, args: argparse.Namespace) -> None:
    """``--repeat`` runs, each the bare baseline then the pool (1 then 2 workers); medians of each
    figure over the runs, every run listed."""
    runs = []
    for _ in range(max(1, args.repeat)):
        bare = machine_scaling(args.cpu_jobs, args.spin_rounds)
        one, two = bench_scaling(b, args.cpu_jobs, args.spin_rounds)
        runs.append((bare, one, two))
        print(f"  run: bare processes {bare:.2f}x, pool {two / one:.2f}x")
    bare = statistics.median(r[0] for r in runs)
    one = statistics.median(r[1] for r in runs)
    two = statistics.median(r[2] for r in runs)
    ratio = statistics.median(r[2] / r[1] for r in runs)
    kept = statistics.median(r[2] / r[1] / r[0] for r in runs)
    print(f"CPU-bound spin jobs, medians of {len(runs)} runs: 1 worker {one:.2f} jobs/s, 2 workers {two:.2f} jobs/s; "
          f"ratio {ratio:.2f}x [{_runs([r[2] / r[1] for r in runs])}] (target >= 1.7x on {os.cpu_count()} cores); "
          f"bare processes in the same runs {bare:.2f}x [{_runs([r[0] for r in runs])}] (the pool keeps {kept:.0%} "
          f"of it)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=300)
    parser.add_argument("--cpu-jobs", type=int, default=24)
    parser.add_argument("--spin-rounds", type=int, default=60)
    parser.add_argument("--lease", type=float, default=2.0, help="job lease, s")
    parser.add_argument("--zenoh-lease-ms", type=int, default=1000)
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--repeat", type=int, default=REPEAT, help="runs of dispatch and of scaling (medians)")
    parser.add_argument("--only", choices=["dispatch", "latency", "scaling", "takeover"], default=None)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="fleet-bench-", dir=args.workdir))
    b = Bench(root, args)
    try:
        if args.only in (None, "dispatch"):
            _print_dispatch(b, root, args)
        if args.only in (None, "latency"):
            _print_latency(b)
        if args.only in (None, "scaling"):
            _print_scaling(b, args)
        if args.only in (None, "takeover"):
            for fault in (signal.SIGKILL, signal.SIGSTOP):
                took = bench_takeover(b, fault)
                print(f"takeover after {fault.name}: {took:.2f} s (job lease {args.lease} s, "
                      f"zenoh lease {args.zenoh_lease_ms} ms)")
    finally:
        b.close()


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
