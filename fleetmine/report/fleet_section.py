"""The fleet section: jobs by state over time, per-worker throughput, failures with their errors.

Read from the job ledger through ``fleetmine.fleet.ledger`` (SQLite file in the folder, or any
ledger URL). The ledger keeps when a job was created and when it finished, not when each attempt
started, so the timeline shows *finished* (done, failed) against *open* (pending or running).
"""

from __future__ import annotations

import datetime as dt

import numpy as np

from fleetmine.report import plots
from fleetmine.report.model import Section, Table

__all__ = ["fleet_section"]

_COLORS = {"done": "#16a34a", "failed": "#dc2626", "open (pending or running)": "#93c5fd"}


def _clock(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _timeline(jobs) -> tuple[list[float], dict[str, list[float]]]:
    created = np.array([j.created_at for j in jobs])
    t0 = float(created.min())
    ends = [j.finished_at for j in jobs if j.finished_at is not None]
    t1 = max([float(created.max()), *ends, *(j.updated_at for j in jobs)])
    t1 = t1 if t1 > t0 else t0 + 1.0
    grid = np.append(np.linspace(t0, t1, 120), t1 + 0.05 * (t1 - t0))  # a last step shows the final state
    done = np.array([j.finished_at if j.state.value == "done" and j.finished_at else np.inf for j in jobs])
    failed = np.array([j.finished_at if j.state.value == "failed" and j.finished_at else np.inf for j in jobs])
    layers = {"done": [float((done <= t).sum()) for t in grid], "failed": [float((failed <= t).sum()) for t in grid]}
    layers["open (pending or running)"] = [float((created <= t).sum()) - d - f
                                          for t, d, f in zip(grid, layers["done"], layers["failed"], strict=True)]
    return [float(t - t0) for t in grid], layers


def _workers_table(jobs, workers) -> tuple[Table, list[tuple[str, int]]]:
    done_by: dict[str, list] = {}
    for j in jobs:
        if j.state.value == "done" and j.owner:
            done_by.setdefault(j.owner, []).append(j)
    names = sorted({*done_by, *(w.worker for w in workers)})
    seen = {w.worker: w for w in workers}
    rows, bars = [], []
    for name in names:
        mine = done_by.get(name, [])
        span = (max(j.finished_at for j in mine) - min(j.created_at for j in mine)) if mine else 0.0
        rate = f"{60.0 * len(mine) / span:.2f}" if span > 0 else "-"
        w = seen.get(name)
        rows.append((name, w.host if w else "-", str(len(mine)), rate, _clock(w.last_seen) if w else "-",
                     (w.current or "idle")[:12] if w else "-"))
        bars.append((name, len(mine)))
    return Table(caption="per-worker throughput (done jobs in the ledger; jobs/min over their span)",
                 header=("worker", "host", "done", "jobs / min", "last seen", "current"), rows=tuple(rows)), bars


def fleet_section(url: str, *, limit: int = 100_000) -> Section:
    from fleetmine.fleet.ledger import open_ledger

    ledger = open_ledger(url)
    try:
        jobs = ledger.jobs(limit=limit)
        workers = ledger.workers(seen_within_s=1e12)
        counts = {s.value: n for s, n in ledger.counts().items()}
    finally:
        ledger.close()
    facts = [("ledger", url), ("jobs", ", ".join(f"{n} {s}" for s, n in counts.items()))]
    if not jobs:
        return Section(id="fleet", title="Fleet", facts=tuple(facts), notes=("the ledger holds no jobs yet",))
    times, layers = _timeline(jobs)
    figures = [plots.stacked_steps(times, layers, caption="jobs by state over time (from the first upload)",
                                   xlabel="seconds since the first job", ylabel="jobs", colors=_COLORS)]
    workers_table, bars = _workers_table(jobs, workers)
    if bars:
        figures.append(plots.bars([b[0] for b in bars], [b[1] for b in bars], caption="done jobs per worker",
                                  ylabel="jobs"))
    failures = [j for j in jobs if j.state.value == "failed" or j.error]
    fail_table = Table(caption="failures and retried errors", header=("log", "vehicle", "state", "attempts", "error"),
                       rows=tuple((j.log_id[:12], j.vehicle, j.state.value, str(j.attempts), j.error or "")
                                  for j in failures), numeric=False)
    return Section(id="fleet", title="Fleet: the worker pool's jobs", facts=tuple(facts),
                   tables=(workers_table, fail_table) if failures else (workers_table,), figures=tuple(figures),
                   notes=("The ledger records when a job was created and finished, not when each attempt started: "
                          "pending and running jobs show together as open.",))
