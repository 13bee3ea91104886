"""fleetmine.fleet: a zenoh-signalled worker pool that mines logs as vehicles upload them.

Zenoh carries the signals (announcements, presence, progress, events), a transactional ledger
(SQLite or PostgreSQL) holds job state, and a blob store (a folder or any fsspec URL) holds the
bytes. Protocol: announce -> claim (lease + fencing epoch) -> renew from the work loop ->
epoch-guarded commit -> periodic reconcile. zenoh and psycopg are imported only when used.
"""

from __future__ import annotations

from fleetmine.fleet.ledger import LEDGERS, Ledger, LedgerUnavailable, open_ledger
from fleetmine.fleet.model import Announcement, Claim, JobEvent, JobRecord, JobState, LogKind, Progress
from fleetmine.fleet.processors import (
    PROCESSORS,
    Fenced,
    JobInput,
    PermanentJobError,
    Processor,
    TransientJobError,
    make_processor,
)
from fleetmine.fleet.status import PoolStatus, collect_status
from fleetmine.fleet.store import STORES, BlobStore, open_store
from fleetmine.fleet.transport import Keys, Transport, ZenohSettings, load_settings, open_router
from fleetmine.fleet.upload import UploadResult, upload
from fleetmine.fleet.worker import Worker, WorkerConfig, run_worker

__all__ = [
    "LEDGERS",
    "PROCESSORS",
    "STORES",
    "Announcement",
    "BlobStore",
    "Claim",
    "Fenced",
    "JobEvent",
    "JobInput",
    "JobRecord",
    "JobState",
    "Keys",
    "Ledger",
    "LedgerUnavailable",
    "LogKind",
    "PermanentJobError",
    "PoolStatus",
    "Processor",
    "Progress",
    "TransientJobError",
    "Transport",
    "UploadResult",
    "Worker",
    "WorkerConfig",
    "ZenohSettings",
    "collect_status",
    "load_settings",
    "make_processor",
    "open_ledger",
    "open_router",
    "open_store",
    "run_worker",
    "upload",
]
