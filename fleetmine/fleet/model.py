"""The fleet's vocabulary: jobs, their states, announcements and events, with their encodings.

Times are float seconds of the ledger's clock (Unix epoch) unless a name says otherwise; the
ledger's clock decides leases so that workers on several machines agree.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass
from enum import Enum
from typing import ClassVar, Self

from fleetmine.core.errors import FleetError

__all__ = [
    "Announcement",
    "Claim",
    "JobEvent",
    "JobRecord",
    "JobState",
    "LogKind",
    "Progress",
    "WorkerRecord",
    "check_chunk",
]

_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_chunk(value: str, what: str) -> str:
    """Return ``value`` if it is safe as one zenoh key chunk and one file name, else raise."""
    if not _CHUNK.match(value) or value in {".", ".."}:
        raise FleetError(f"The {what} {value!r} may only use letters, digits, '_', '-' and '.'.")
    return value


class JobState(str, Enum):
    """Where a job is: ``pending`` -> ``running`` -> ``done`` | ``failed`` (``running`` may go back to
    ``pending`` when its worker releases it or its lease expires and another worker claims it)."""

    PENDING = "pending"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


class LogKind(str, Enum):
    """What the uploaded bytes are: a unified MCAP, or a raw source folder packed as a tar."""

    MCAP = "mcap"
    RAW = "raw"


class _JsonMessage:
    """encode/decode as sorted-key JSON for the small zenoh messages below (no fields of its own)."""

    _what: ClassVar[str] = "message"

    def encode(self) -> bytes:
        return json.dumps(asdict(self), sort_keys=True).encode()  # type: ignore[call-overload]

    @classmethod
    def decode(cls, payload: bytes | str) -> Self:
        try:
            return cls(**json.loads(payload))
        except (ValueError, TypeError) as err:
            raise FleetError(f"A {cls._what} message could not be decoded ({err}): {payload[:200]!r}.") from err


@dataclass(frozen=True, kw_only=True)
class Announcement(_JsonMessage):
    """The small pointer a vehicle publishes on ``PREFIX/<vehicle>/logs/<log_id>``.

    ``log_id`` is the SHA-256 (hex) of the stored bytes; ``uri`` is where the store keeps them.
    """

    _what: ClassVar[str] = "log announcement"

    log_id: str
    uri: str
    sha256: str
    vehicle: str
    kind: str = LogKind.MCAP.value
    size: int = 0
    processor: str = "mine"


@dataclass(frozen=True, kw_only=True)
class Progress(_JsonMessage):
    """One progress report on ``PREFIX/jobs/<log_id>/progress``; ``fraction`` is in [0, 1]."""

    _what: ClassVar[str] = "progress"

    log_id: str
    worker: str
    epoch: int
    fraction: float
    stage: str


@dataclass(frozen=True, kw_only=True)
class JobEvent(_JsonMessage):
    """A completion (``done``) or failure (``failed``) event on ``PREFIX/jobs/<log_id>/<kind>``."""

    _what: ClassVar[str] = "job event"

    kind: str
    log_id: str
    worker: str
    epoch: int
    result_uri: str = ""
    error: str = ""
    permanent: bool = False


@dataclass(frozen=True, kw_only=True)
class JobRecord:
    """One row of the ledger's job table."""

    log_id: str
    uri: str
    vehicle: str
    kind: str
    size: int
    processor: str
    state: JobState
    epoch: int
    owner: str | None
    lease_until: float | None
    attempts: int
    not_before: float
    error: str | None
    result_uri: str | None
    progress: float
    created_at: float
    updated_at: float
    finished_at: float | None

    def announcement(self) -> Announcement:
        return Announcement(log_id=self.log_id, uri=self.uri, sha256=self.log_id, vehicle=self.vehicle,
                            kind=self.kind, size=self.size, processor=self.processor)


@dataclass(frozen=True, kw_only=True)
class Claim:
    """A won claim: the fencing ``epoch`` guards every later renewal and the commit."""

    job: JobRecord
    worker: str
    epoch: int
    lease_until: float


@dataclass(frozen=True, kw_only=True)
class WorkerRecord:
    """A worker's last heartbeat in the ledger (for ``fleetmine status`` without zenoh)."""

    worker: str
    host: str
    last_seen: float
    jobs_done: int
    current: str | None
