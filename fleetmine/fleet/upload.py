"""The vehicle side: put a log into the store, record its pending job, announce it.

Order matters: bytes first (content-addressed, written atomically), then the ledger row (the
durable truth), then the zenoh announcement (a hint; if it is lost the workers' sweep finds the
row). Uploading the same bytes twice finds the same key and the same row: one job.
"""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from fleetmine.core.errors import FleetError
from fleetmine.fleet.ledger import Ledger, LedgerUnavailable
from fleetmine.fleet.model import Announcement, LogKind, check_chunk
from fleetmine.fleet.packing import kind_of, pack_folder, sha256_file
from fleetmine.fleet.store import BlobStore
from fleetmine.fleet.transport import Transport

__all__ = ["UploadResult", "upload", "with_retries"]

log = logging.getLogger(__name__)

_SUFFIX = {LogKind.MCAP: "mcap", LogKind.RAW: "tar"}


@dataclass(frozen=True, kw_only=True)
class UploadResult:
    """What an upload did: ``new`` is False when the same bytes were uploaded before."""

    announcement: Announcement
    new: bool
    announced: bool


def with_retries(call, *, attempts: int = 5, first_delay_s: float = 0.5):  # type: ignore[no-untyped-def]
    """Run ``call()`` again after LedgerUnavailable, with doubling delays; re-raise the last one."""
    delay = first_delay_s
    for attempt in range(attempts):
        try:
            return call()
        except LedgerUnavailable as err:
            if attempt == attempts - 1:
                raise
            log.warning("%s Retrying in %.1f s.", err, delay)
            time.sleep(delay)
            delay *= 2
    raise FleetError("unreachable")  # pragma: no cover


def _store_log(path: Path, kind: LogKind, store: BlobStore) -> tuple[str, str, int]:
    """(sha256, uri, size) of the stored bytes; folders are packed into a temporary tar first."""
    with tempfile.TemporaryDirectory(prefix="fleetmine-upload-") as tmp:
        data = path
        if kind is LogKind.RAW:
            data = Path(tmp) / "log.tar"
            pack_folder(path, data)
        sha = sha256_file(data)
        uri = store.put_file(f"logs/{sha}.{_SUFFIX[kind]}", data)
        return sha, uri, data.stat().st_size


def upload(path: Path, *, vehicle: str, store: BlobStore, ledger: Ledger, transport: Transport | None,
           processor: str = "mine") -> UploadResult:
    """Upload one log (an MCAP file or a raw source folder) for ``vehicle``; see the module doc."""
    check_chunk(vehicle, "vehicle name")
    if vehicle in {"workers", "jobs"}:
        raise FleetError(f"The vehicle name {vehicle!r} is reserved for the pool's own keys.")
    kind = kind_of(Path(path))
    sha, uri, size = _store_log(Path(path), kind, store)
    ann = Announcement(log_id=sha, uri=uri, sha256=sha, vehicle=vehicle, kind=kind.value, size=size,
                       processor=processor)
    new = with_retries(lambda: ledger.add_job(ann))
    announced = False
    if transport is not None:
        announced = transport.put(transport.keys.announce(vehicle, sha), ann.encode(), block=True)
    log.info("uploaded %s as %s (%s, %d bytes, %s)", path, sha[:12], kind.value, size,
             "new job" if new else "already known")
    return UploadResult(announcement=ann, new=new, announced=announced)
