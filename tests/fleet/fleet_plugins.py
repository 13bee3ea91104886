"""Processors for the fleet's fault tests, loaded by worker subprocesses as ``fleet_plugins:<name>``
(the tests put this folder on PYTHONPATH)."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

from fleetmine.fleet.processors import (
    Beat,
    ChecksumProcessor,
    JobInput,
    Processor,
    TransientJobError,
    recoverable_mcap,
    write_recovery,
)


@dataclass(frozen=True, kw_only=True)
class _Recorder:
    """Checksum after ``seconds`` of beating work; appends one line per attempt to ``record``. A
    truncated upload is recovered first (``recovery.json`` beside ``checksum.json``), as ``mine`` does."""

    record: str
    seconds: float
    hang_vehicle: str
    name: str
    version: str = "1"

    def process(self, job: JobInput, out_dir: Path, beat: Beat) -> str | None:
        with open(self.record, "a") as fh:
            fh.write(f"{job.log_id} {job.epoch} {os.getpid()}\n")
        if job.vehicle == self.hang_vehicle and job.epoch == 1:
            end = time.monotonic() + 120
            while time.monotonic() < end:  # hung in a loop, never beating (holds the GIL)
                sum(range(1000))
        if job.vehicle == "flaky":
            raise TransientJobError(f"The flaky vehicle's log {job.log_id[:8]} failed on purpose.")
        steps = max(6, int(self.seconds * 10))
        for i in range(steps):
            time.sleep(self.seconds / steps)
            beat((i + 1) / (steps + 1), "work")
        path, report = recoverable_mcap(job, job.path.parent)
        ChecksumProcessor().process(replace(job, path=path), out_dir, beat)
        return write_recovery(report, out_dir)


def recorder(options: Mapping[str, str]) -> Processor:
    return _Recorder(record=options["record"], seconds=float(options.get("seconds", "0.3")),
                     hang_vehicle=options.get("hang_vehicle", ""), name="fleet_plugins:recorder")
