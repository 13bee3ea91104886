"""The public entry points of the ingest stage: ``detect_format`` and ``ingest_path``."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from fleetmine.core.errors import IngestError
from fleetmine.core.mcapio import RecordingInfo, RecordingWriter
from fleetmine.ingest.base import (
    IngestOptions,
    IngestSummary,
    ProgressCallback,
    Sink,
    Source,
)
from fleetmine.ingest.registry import SOURCES

__all__ = ["INGEST_METADATA", "detect_format", "ingest_path"]

log = logging.getLogger(__name__)

INGEST_METADATA = "fleetmine.ingest"


def detect_format(path: str | os.PathLike[str]) -> str:
    """The format name of ``path`` (a key of ``SOURCES``); IngestError if no source recognises it."""
    p = Path(path)
    if not p.exists():
        raise IngestError(f"{str(p)!r} does not exist.")
    for name, source in SOURCES.items():
        if source.detect(p):
            log.info("%r detected as %s", str(p), name)
            return name
    raise IngestError(
        f"{str(p)!r} is not a recording fleetmine recognises: expected one of "
        + "; ".join(f"{s.name}: {s.description}" for s in SOURCES.values()) + ".")


def _source(name: str | None, path: Path) -> Source:
    name = name or detect_format(path)
    if name not in SOURCES:
        raise IngestError(f"unknown source format {name!r}; fleetmine reads {', '.join(SOURCES)}.")
    return SOURCES[name]


def ingest_path(path: str | os.PathLike[str], out_mcap: str | os.PathLike[str], *, format: str | None = None,  # noqa: A002 - the public API's name
                vehicle: str = "unknown", sequence: str | None = None, strict: bool = False, lidar: bool = True,
                progress: ProgressCallback | None = None, options: IngestOptions | None = None,
                overwrite: bool = False) -> IngestSummary:
    """Convert the recording at ``path`` into the unified MCAP ``out_mcap``.

    Args:
        path: a drive / session / bag (file or folder) of one of the ``SOURCES`` formats.
        out_mcap: the output file; written under a temporary name and renamed when complete, so an
            error or Ctrl-C never leaves a partial file. Refused if it exists unless ``overwrite``.
        format: the source format; detected from ``path`` when None.
        vehicle, sequence: recorded in the ``fleetmine.recording`` metadata (sequence defaults to
            the drive / session / bag name).
        strict: skips (missing frames, blank timestamps, corrupt images) become IngestErrors.
        lidar: convert lidar scans when present.
        progress: called with a ``Progress`` after every frame.
        options: further source options (``debayer``, ``models``, ``topic_map``); the keyword
            arguments above override its fields.

    Returns the ``IngestSummary``; raises IngestError on bad input.
    """
    src_path = Path(path)
    if not src_path.exists():
        raise IngestError(f"{str(src_path)!r} does not exist.")
    source = _source(format, src_path)
    base = options or IngestOptions()
    opts = IngestOptions(vehicle=vehicle, sequence=sequence, strict=strict, lidar=lidar, debayer=base.debayer,
                         models=base.models, topic_map=base.topic_map, static_period_ns=base.static_period_ns)
    info = RecordingInfo(source_format=source.name, source_path=str(src_path.resolve()), vehicle=vehicle,
                         sequence=sequence or source.default_sequence(src_path))
    started = time.perf_counter()
    out = Path(out_mcap)
    with RecordingWriter(out, recording=info, overwrite=overwrite) as writer:
        sink = Sink(writer, opts, progress)
        source.ingest(src_path, sink)
        frames = sink.frames()
        if not frames:
            raise IngestError(f"nothing in {str(src_path)!r} could be converted; no output was written.")
        writer.add_metadata(INGEST_METADATA, _ingest_metadata(sink))
    seconds = time.perf_counter() - started
    duration = 0 if sink.first_ns is None or sink.last_ns is None else sink.last_ns - sink.first_ns
    summary = IngestSummary(format=source.name, output=out, frames=frames, skipped=dict(sink.skipped),
                            duration_ns=duration, bytes=out.stat().st_size, seconds=seconds,
                            ignored=dict(sink.ignored))
    log.info("%s -> %s: %d messages, %d skipped, %.1f MB/s", src_path, out, sum(frames.values()),
             summary.total_skipped, summary.mb_per_s)
    return summary


def _ingest_metadata(sink: Sink) -> dict[str, str]:
    meta = {f"skipped: {k}": str(v) for k, v in sorted(sink.skipped.items())}
    meta.update({f"ignored: {k}": v for k, v in sorted(sink.ignored.items())})
    meta.update(sink.notes)
    meta["strict"] = str(sink.options.strict).lower()
    return meta
