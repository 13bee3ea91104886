"""What ``fleetmine status`` shows: jobs by state, workers alive, throughput, failures."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from fleetmine.fleet.ledger import Ledger
from fleetmine.fleet.model import JobRecord, JobState, WorkerRecord
from fleetmine.fleet.transport import Transport

__all__ = ["PoolStatus", "collect_status"]


@dataclass(frozen=True, kw_only=True)
class PoolStatus:
    """A snapshot of the pool. ``done_last_minute`` / ``done_last_10_minutes`` are throughput;
    ``live_tokens`` is None when zenoh was not asked."""

    counts: dict[str, int]
    workers: list[WorkerRecord]
    live_tokens: list[str] | None
    done_last_minute: int
    done_last_10_minutes: int
    running: list[JobRecord]
    failures: list[JobRecord]
    retrying: list[JobRecord]
    ledger_now: float

    def to_json(self) -> dict[str, object]:
        data = asdict(self)
        for key in ("running", "failures", "retrying"):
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
    )
