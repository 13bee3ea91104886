"""What ``fleetmine status`` shows: jobs by state, workers alive, throughput, failures."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from fleetmine.fleet.ledger import Ledger
from fleetmine.fleet.model import JobRecord, JobState, WorkerRecord
from fleetmine.fleet.transport import Transport

__all__ = ["PoolStatus", "Restart", "collect_status"]


@dataclass(frozen=True, kw_only=True)
class Restart:
    """A worker slot that died and was restarted by its supervisor (``at``: ledger time)."""

    worker: str
    host: str
    at: float
    reason: str


@dataclass(frozen=True, kw_only=True)
class PoolStatus:
    """A snapshot of the pool. ``done_last_minute`` / ``done_last_10_minutes`` are throughput;
    ``live_tokens`` is None when zenoh was not asked; ``restarts`` are the latest worker restarts
    (newest first) and ``restart_count`` all of them; ``lossy`` are done jobs with a warning (an
    upload recovered from truncation, with what it lost)."""

    counts: dict[str, int]
    workers: list[WorkerRecord]
    live_tokens: list[str] | None
    done_last_minute: int
    done_last_10_minutes: int
    running: list[JobRecord]
    failures: list[JobRecord]
    retrying: list[JobRecord]
    ledger_now: float
    restarts: list[Restart] = field(default_factory=list)
    restart_count: int = 0
    lossy: list[JobRecord] = field(default_factory=list)

    def to_json(self) -> dict[str, object]:
        data = asdict(self)
        for key in ("running", "failures", "retrying", "lossy"):
            for row in data[key]:
                row["state"] = row["state"].value if isinstance(row["state"], JobState) else row["state"]
        return data


def collect_status(ledger: Ledger, *, transport: Transport | None = None, alive_within_s: float = 30.0,
                   failures: int = 20) -> PoolStatus:
    """Read the ledger (and the liveliness tokens when a transport is given)."""
    live = None
    if transport is not None:
        prefix = transport.keys.prefix + "/workers/"
        live = [k[len(prefix):] for k in transport.get_live(transport.keys.workers)]
    pending = ledger.jobs(JobState.PENDING, limit=200)
    restarts = [Restart(worker=w, host=h, at=t, reason=r) for w, h, t, r in ledger.restarts(limit=10_000)]
    return PoolStatus(
        counts={state.value: n for state, n in ledger.counts().items()},
        workers=ledger.workers(alive_within_s),
        live_tokens=live,
        done_last_minute=ledger.finished_since(60.0),
        done_last_10_minutes=ledger.finished_since(600.0),
        running=ledger.running(),
        failures=ledger.jobs(JobState.FAILED, limit=failures),
        retrying=[j for j in pending if j.error],
        ledger_now=ledger.now(),
        restarts=restarts[:failures],
        restart_count=len(restarts),
        lossy=[j for j in ledger.jobs(JobState.DONE, limit=1000) if j.error][:failures],
    )
