"""Validation of MCAP files against the unified contract, and an ``mcap info``-like summary.

``validate(path)`` returns a list of ``Problem`` (empty when the file holds to the contract):
readable summary and footer, exact schema names per topic, that the first message of each topic
decodes, per-channel log time order, calibration for every camera with matching image size, the
``fleetmine.recording`` metadata on recordings, statistics that match the messages, and the byte-level
checks of ``fleetmine.core.integrity``: chunk and data-section CRCs where the writer computed them
(CRC 0 = not computed: the zero-copy image chunks of ingest carry 0), the PNG chunk CRC32s of every
PNG image (which cover those image bytes instead), and chunk time ranges (every message inside its
chunk's [start, end], each chunk record agreeing with its chunk index). JPEG and raw image bytes
in chunks without a CRC are not verified by anything.
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fleetmine.core import contract as c
from fleetmine.core.errors import ContractError
from fleetmine.core.integrity import RecordScan, image_error, scan_records
from fleetmine.core.mcapindex import indexed_log_times
from fleetmine.core.mcapio import McapMessage, RecordingReader, decode_image

__all__ = ["ChannelInfo", "McapInfo", "Problem", "info", "validate"]


@dataclass(frozen=True, slots=True, kw_only=True)
class Problem:
    """One way a file departs from the contract."""

    severity: str  # "error" or "warning"
    topic: str     # "" for file-level problems
    message: str

    def __str__(self) -> str:
        where = f" [{self.topic}]" if self.topic else ""
        return f"{self.severity}{where}: {self.message}"


def _scan(path: Path, scan: RecordScan) -> Iterator[McapMessage]:
    """All messages in file order with CRC validation (raises on a corrupt or truncated file);
    chunk time ranges go into ``scan``."""
    with open(path, "rb") as fh:
        for topic, schema, log_time, publish_time, data in scan_records(fh, scan):
            yield McapMessage(topic=topic, schema_name=schema, log_time_ns=log_time, publish_time_ns=publish_time,
                              data=data)


@dataclass
class _ChannelState:
    schema: str
    count: int = 0
    last_time: int | None = None
    unordered: int = 0
    first: McapMessage | None = None
    decode_error: str | None = None
    image_errors: list[str] = field(default_factory=list)  # the first _MAX_LISTED, then only counted
    image_error_count: int = 0


_MAX_LISTED = 5


def _scan_problems(path: Path, scan: RecordScan) -> tuple[list[Problem], dict[str, _ChannelState]]:
    problems: list[Problem] = []
    channels: dict[str, _ChannelState] = {}
    try:
        for message in _scan(path, scan):
            state = channels.setdefault(message.topic, _ChannelState(schema=message.schema_name))
            if (error := image_error(message.schema_name, message.data)) is not None:
                state.image_error_count += 1
                if len(state.image_errors) < _MAX_LISTED:
                    state.image_errors.append(f"message {state.count} (log time {message.log_time_ns}): {error}")
            state.count += 1
            if state.last_time is not None and message.log_time_ns < state.last_time:
                state.unordered += 1
            state.last_time = message.log_time_ns
            if state.first is None:
                state.first = message
    except Exception as err:  # the mcap reader raises many kinds on corrupt data
        problems.append(Problem(severity="error", topic="",
                                message=f"the file is truncated or corrupt: {type(err).__name__}: {err}"))
    return problems, channels


def _chunk_problems(scan: RecordScan, summary: Any) -> list[Problem]:
    """Messages outside their chunk's [start, end]; chunk records whose range differs from their index."""
    problems: list[Problem] = []
    for number, chunk in enumerate(scan.chunks):
        if chunk.first_outside is not None:
            topic, index, log_time = chunk.first_outside
            problems.append(Problem(severity="error", topic=topic, message=(
                f"chunk {number} says its messages lie in [{chunk.start_ns}, {chunk.end_ns}] ns but {chunk.outside} "
                f"do not (first: message {index}, log time {log_time}); windowed reads skip them")))
    indexes = sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset)
    if len(indexes) != len(scan.chunks):
        problems.append(Problem(severity="error", topic="", message=(
            f"the summary indexes {len(indexes)} chunk(s), the file holds {len(scan.chunks)}")))
        return problems
    for number, (index, chunk) in enumerate(zip(indexes, scan.chunks)):
        if (index.message_start_time, index.message_end_time) != (chunk.start_ns, chunk.end_ns):
            problems.append(Problem(severity="error", topic="", message=(
                f"chunk {number} at byte {index.chunk_start_offset}: its index says [{index.message_start_time}, "
                f"{index.message_end_time}] ns, the chunk record says [{chunk.start_ns}, {chunk.end_ns}]")))
    return problems


def _channel_problems(topic: str, state: _ChannelState) -> list[Problem]:
    problems: list[Problem] = []
    allowed = c.allowed_schemas(topic)
    if allowed is None:
        problems.append(Problem(severity="warning", topic=topic, message="topic is not part of the contract"))
    elif state.schema not in allowed:
        problems.append(Problem(severity="error", topic=topic, message=(
            f"schema {state.schema!r} is not allowed here; expected one of {sorted(allowed)}")))
    if state.unordered:
        problems.append(Problem(severity="error", topic=topic,
                                message=f"{state.unordered} message(s) have a log time earlier than the one before"))
    for error in state.image_errors:
        problems.append(Problem(severity="error", topic=topic, message=error))
    if state.image_error_count > len(state.image_errors):
        problems.append(Problem(severity="error", topic=topic, message=(
            f"... and {state.image_error_count - len(state.image_errors)} more image(s) failing their PNG CRCs")))
    if state.first is not None and (allowed is None or state.schema in allowed):
        try:
            state.first.decode()
        except ContractError as err:
            problems.append(Problem(severity="error", topic=topic, message=str(err)))
    return problems


def _camera_problems(reader: RecordingReader, channels: dict[str, _ChannelState]) -> list[Problem]:
    problems: list[Problem] = []
    for camera in reader.cameras():
        calib_topic = c.calibration_topic(camera)
        if calib_topic not in channels:
            problems.append(Problem(severity="error", topic=c.image_topic(camera),
                                    message=f"camera {camera!r} has no {calib_topic!r} messages"))
            continue
        try:
            calib = reader.calibration(camera)
            first = channels[c.image_topic(camera)].first
            if first is not None:
                image = decode_image(first)
                height, width = image.to_array().shape[:2]
                if (width, height) != (calib.width, calib.height):
                    problems.append(Problem(severity="error", topic=c.image_topic(camera), message=(
                        f"image is {width}x{height} but {calib_topic!r} says {calib.width}x{calib.height}")))
        except ContractError as err:
            problems.append(Problem(severity="error", topic=c.image_topic(camera), message=str(err)))
    return problems


def validate(path: str | os.PathLike[str]) -> list[Problem]:
    """Check ``path`` against the unified MCAP contract; an empty list means it holds."""
    path = Path(path)
    scan = RecordScan()
    problems, channels = _scan_problems(path, scan)
    try:
        reader = RecordingReader(path)
    except ContractError as err:
        return [*problems, Problem(severity="error", topic="", message=str(err))]
    with reader:
        if reader.summary is None:
            problems.append(Problem(severity="error", topic="", message="the file has no summary section"))
            return problems
        if not problems:  # a scan cut short by corrupt data has no complete chunk list to compare
            problems.extend(_chunk_problems(scan, reader.summary))
        for topic, state in sorted(channels.items()):
            problems.extend(_channel_problems(topic, state))
        problems.extend(_camera_problems(reader, channels))
        if reader.cameras() and c.RECORDING_METADATA not in reader.metadata():
            problems.append(Problem(severity="error", topic="",
                                    message=f"the recording has no {c.RECORDING_METADATA!r} metadata record"))
        counts = reader.message_counts()
        for topic, state in channels.items():
            if counts.get(topic, state.count) != state.count:
                problems.append(Problem(severity="error", topic=topic, message=(
                    f"statistics say {counts[topic]} messages, the file holds {state.count}")))
    return problems


@dataclass(frozen=True, slots=True, kw_only=True)
class ChannelInfo:
    """One channel of ``fleetmine info``: ``span_ns`` is last - first log time of its messages
    (from the message indexes; None when the file has none)."""

    topic: str
    schema: str
    message_encoding: str
    count: int
    span_ns: int | None = None

    def rate_hz(self, file_duration_ns: int) -> float:
        """Messages per second: intervals over the channel's own span (a 10 Hz stream of 4 messages
        is 10 Hz, not 4 / 0.3 s); the file's duration when the channel's span is unknown; 0 for
        fewer than two messages or no span."""
        span = file_duration_ns if self.span_ns is None else self.span_ns
        if self.count < 2 or span <= 0:
            return 0.0
        return (self.count - 1) / (span / 1e9)


@dataclass(frozen=True, kw_only=True)
class McapInfo:
    """What ``fleetmine info`` prints."""

    path: Path
    size_bytes: int
    library: str
    profile: str
    start_ns: int
    end_ns: int
    message_count: int
    channels: list[ChannelInfo]
    chunks: dict[str, tuple[int, int, int]] = field(default_factory=dict)  # compression -> (n, compressed, raw)
    attachments: list[str] = field(default_factory=list)
    metadata: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


def _span(reader: RecordingReader, topic: str) -> int | None:
    times = indexed_log_times(reader._fh, reader.summary, topic)
    return None if not times else max(times) - min(times)


def info(path: str | os.PathLike[str]) -> McapInfo:
    """Summary of an MCAP file from its summary section (no message scan)."""
    path = Path(path)
    with RecordingReader(path) as reader:
        summary = reader.summary
        if summary is None or summary.statistics is None:
            raise ContractError(f"{str(path)!r} has no summary/statistics; run `fleetmine check` on it")
        header = reader._reader.get_header()
        stats = summary.statistics
        chunks: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0])
        for index in summary.chunk_indexes:
            entry = chunks[index.compression or "none"]
            entry[0] += 1
            entry[1] += index.compressed_size
            entry[2] += index.uncompressed_size
        channels = [ChannelInfo(topic=ch.topic, schema=summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else "",
                                message_encoding=ch.message_encoding, count=stats.channel_message_counts.get(cid, 0),
                                span_ns=_span(reader, ch.topic))
                    for cid, ch in sorted(summary.channels.items())]
        return McapInfo(path=path, size_bytes=path.stat().st_size, library=header.library, profile=header.profile,
                        start_ns=stats.message_start_time, end_ns=stats.message_end_time,
                        message_count=stats.message_count, channels=channels,
                        chunks={k: (v[0], v[1], v[2]) for k, v in chunks.items()},
                        attachments=[a.name for a in summary.attachment_indexes],
                        metadata=[m.name for m in summary.metadata_indexes])
