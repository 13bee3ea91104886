"""Store housekeeping driven by the ledger: finish interrupted promotions, drop stale attempts.

The ledger row is the single pointer to a job's result. If a worker died between its ledger
commit and renaming its attempt to the final key, the attempt is renamed here; attempts of done
jobs that lost (fenced, killed, or frozen workers) are deleted, and so are the attempts of failed
jobs up to the epoch they failed in (a worker killed on a bad log leaves its hidden temp files; a
requeued job's new attempts have a higher epoch and are kept).
"""

from __future__ import annotations

import logging

from fleetmine.fleet.attempt import attempt_key, attempts_prefix, result_key
from fleetmine.fleet.ledger import Ledger
from fleetmine.fleet.model import JobState
from fleetmine.fleet.processors import Processor
from fleetmine.fleet.store import BlobStore

__all__ = ["repair_results"]

log = logging.getLogger(__name__)


def repair_results(ledger: Ledger, store: BlobStore, *, processor: Processor, name: str | None = None,
                   limit: int = 100) -> int:
    """Check the ``limit`` most recently done jobs of ``processor`` (uploaded under ``name``, by
    default the processor's own name); the number of repairs made."""
    repairs = 0
    for job in ledger.jobs(JobState.DONE, limit=limit):
        if job.processor != (name or processor.name) or job.owner is None:
            continue
        final = result_key(job.log_id, processor)
        winner = attempt_key(job.log_id, processor, job.epoch, job.owner)
        try:
            if not store.exists(final) and store.exists(winner):
                store.move_tree(winner, final)
                repairs += 1
                log.info("promoted the committed attempt %s to %s", winner, final)
            parent = attempts_prefix(job.log_id, processor)
            if store.exists(parent):  # also a tree of only a killed worker's hidden temp files
                store.delete_tree(parent)
                repairs += 1
        except OSError as err:
            log.warning("store housekeeping for %s failed: %s", job.log_id[:12], err)
            break
    for job in ledger.jobs(JobState.FAILED, limit=limit):
        if job.processor != (name or processor.name):
            continue
        parent = attempts_prefix(job.log_id, processor)
        try:
            for folder in store.folders(parent):
                epoch, _, _ = folder.partition("-")
                if epoch.isdigit() and int(epoch) <= job.epoch:
                    store.delete_tree(f"{parent}/{folder}")
                    repairs += 1
        except OSError as err:
            log.warning("store housekeeping for %s failed: %s", job.log_id[:12], err)
            break
    return repairs
