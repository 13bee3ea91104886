"""Recover what a damaged MCAP still holds (like ``mcap recover``): every complete record before
the damage, every chunk whose bytes are whole (CRC checked where the writer computed one).

A vehicle that loses power mid-recording leaves an MCAP without its summary, footer and closing
magic, often cut inside a chunk. ``recover_mcap`` walks the records from the start by their own
length fields, never trusting an index, and rewrites what it kept as a complete MCAP: the
schemas, channels, messages, attachments and metadata it could read, plus a metadata record
``fleetmine.recovery`` saying what was lost (bytes, messages of broken chunks, the last complete
log time). The output appears whole or not at all; an input with nothing recoverable is refused.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, BinaryIO

from fleetmine.core.atomic import replaced_when_done
from fleetmine.core.errors import ContractError

__all__ = ["RECOVERY_METADATA", "RecoveryReport", "recover_mcap", "recovery_of"]

RECOVERY_METADATA = "fleetmine.recovery"
MAGIC = b"\x89MCAP0\r\n"
_MAX_RECORD = 1 << 30  # a record claiming more than 1 GiB is damage, not data
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_OP_ATTACHMENT, _OP_METADATA, _OP_DATA_END = 0x09, 0x0C, 0x0F
_KNOWN_OPS = set(range(0x01, 0x10))


@dataclass(frozen=True, kw_only=True)
class RecoveryReport:
    """What ``recover_mcap`` kept and lost. ``kept_bytes``: the input up to the end of the last
    record it could frame; ``lost_bytes``: the rest plus the bytes of chunks it had to drop;
    ``complete``: the input had its data-end record (nothing was cut off); ``last_complete_ns``:
    the latest log time of a kept message (None when none was kept); ``stopped``: why the walk
    ended."""

    source: str
    size: int
    kept_bytes: int
    lost_bytes: int
    messages: int
    chunks: int
    dropped_chunks: int
    dropped_messages: int
    complete: bool
    first_ns: int | None
    last_complete_ns: int | None
    stopped: str

    def to_metadata(self) -> dict[str, str]:
        return {k: "" if v is None else str(v) for k, v in asdict(self).items()}

    def summary(self) -> str:
        if self.complete and self.lost_bytes == 0:
            return f"nothing lost ({self.messages} messages)"
        last = "none" if self.last_complete_ns is None else f"{self.last_complete_ns} ns"
        return (f"lost {self.lost_bytes} of {self.size} bytes ({self.stopped}); kept {self.messages} messages in "
                f"{self.chunks} chunks, dropped {self.dropped_chunks} chunks; last complete log time {last}")


class _Damage(Exception):
    """The walk cannot go on (the reason is the message)."""


@dataclass
class _Walk:
    kept_bytes: int = len(MAGIC)
    dropped_bytes: int = 0
    chunks: int = 0
    dropped_chunks: int = 0
    complete: bool = False
    stopped: str = "end of file"


def _records(fh: BinaryIO, size: int, walk: _Walk) -> Iterator[tuple[int, bytes]]:
    """(opcode, content) of every top-level record after the header that is whole; updates ``walk``."""
    pos = walk.kept_bytes
    while True:
        head = fh.read(9)
        if len(head) == 0:
            walk.stopped = "end of file without a data-end record"
            return
        if len(head) < 9:
            walk.stopped = f"cut inside a record header at byte {pos}"
            return
        op, length = struct.unpack("<BQ", head)
        if op not in _KNOWN_OPS and op < 0x80:
            walk.stopped = f"unknown record opcode 0x{op:02x} at byte {pos}"
            return
        if length > min(_MAX_RECORD, size - pos - 9):
            walk.stopped = f"cut inside a record of {length} bytes (opcode 0x{op:02x}) at byte {pos}"
            return
        content = fh.read(length)
        pos += 9 + length
        walk.kept_bytes = pos
        yield op, content
        if op in (_OP_DATA_END, _OP_FOOTER):
            walk.complete = True
            walk.stopped = "data-end record reached"
            return


class _Rewriter:
    """Feeds kept records into an mcap ``Writer``, renumbering schemas and channels."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.schemas: dict[int, int] = {0: 0}
        self.channels: dict[int, int] = {}
        self.pending_channels: dict[int, Any] = {}
        self.messages = 0
        self.orphans = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None

    def add(self, record: Any) -> None:
        from mcap.records import Attachment, Channel, Message, Metadata, Schema

        if isinstance(record, Schema) and record.id not in self.schemas and record.id != 0:
            self.schemas[record.id] = self.writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in self.channels:
            if record.schema_id not in self.schemas:
                self.pending_channels[record.id] = record  # its schema may come later
                return
            self.channels[record.id] = self.writer.register_channel(
                record.topic, record.message_encoding, self.schemas[record.schema_id], dict(record.metadata))
        elif isinstance(record, Message):
            self._message(record)
        elif isinstance(record, Attachment):
            self.writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
        elif isinstance(record, Metadata) and record.name != RECOVERY_METADATA:
            self.writer.add_metadata(record.name, dict(record.metadata))

    def _message(self, msg: Any) -> None:
        if msg.channel_id not in self.channels and msg.channel_id in self.pending_channels:
            chan = self.pending_channels[msg.channel_id]
            if chan.schema_id in self.schemas:
                self.add(chan)
        if msg.channel_id not in self.channels:
            self.orphans += 1
            return
        self.writer.add_message(self.channels[msg.channel_id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        self.messages += 1
        self.first_ns = msg.log_time if self.first_ns is None else min(self.first_ns, msg.log_time)
        self.last_ns = msg.log_time if self.last_ns is None else max(self.last_ns, msg.log_time)


def _parse(op: int, content: bytes) -> Any:
    from mcap.data_stream import ReadDataStream
    from mcap.records import (
        Attachment,
        Channel,
        Chunk,
        Header,
        Message,
        Metadata,
        Schema,
    )

    kinds = {_OP_HEADER: Header, _OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_MESSAGE: Message,
             _OP_CHUNK: Chunk, _OP_ATTACHMENT: Attachment, _OP_METADATA: Metadata}
    kind = kinds.get(op)
    if kind is None:
        return None
    stream = ReadDataStream(io.BytesIO(content))
    if kind is Message:
        return Message.read(stream, len(content))
    return kind.read(stream)


def _chunk_records(chunk: Any) -> list[Any]:
    """The records inside a chunk; _Damage if its bytes are not whole."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import get_chunk_data_stream

    if chunk.uncompressed_size > _MAX_RECORD:
        raise _Damage(f"a chunk claims {chunk.uncompressed_size} uncompressed bytes")
    try:
        stream, length = get_chunk_data_stream(chunk, validate_crc=True)
        data = stream.read(length)
    except (McapError, ValueError, RuntimeError, EOFError, MemoryError) as err:
        raise _Damage(f"a chunk does not decompress: {err}") from err
    if len(data) != chunk.uncompressed_size:
        raise _Damage(f"a chunk holds {len(data)} bytes, not the {chunk.uncompressed_size} it states")
    records, pos = [], 0
    while pos < len(data):
        if pos + 9 > len(data):
            raise _Damage("a chunk ends inside a record header")
        op, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > len(data):
            raise _Damage("a chunk ends inside a record")
        records.append(_parse(op, data[pos + 9:pos + 9 + length]))
        pos += 9 + length
    return [r for r in records if r is not None]


def _header(fh: BinaryIO, source: Path) -> tuple[Any, int]:
    if fh.read(len(MAGIC)) != MAGIC:
        raise ContractError(f"The file {str(source)!r} is not an MCAP file (bad magic bytes); nothing to recover.")
    head = fh.read(9)
    if len(head) < 9 or head[0] != _OP_HEADER:
        raise ContractError(f"The MCAP file {str(source)!r} has no header record; nothing to recover.")
    length = struct.unpack_from("<Q", head, 1)[0]
    content = fh.read(length) if length <= _MAX_RECORD else b""
    if len(content) != length:
        raise ContractError(f"The MCAP file {str(source)!r} is cut inside its header; nothing to recover.")
    try:
        return _parse(_OP_HEADER, content), len(MAGIC) + 9 + length
    except Exception as err:  # mcap raises many kinds for garbage
        raise ContractError(f"The MCAP header of {str(source)!r} is unreadable ({err}); nothing to recover.") from err


def _walk(fh: BinaryIO, size: int, rewriter: _Rewriter, walk: _Walk) -> None:
    for op, content in _records(fh, size, walk):
        try:
            record = _parse(op, content)
            inner = _chunk_records(record) if op == _OP_CHUNK else [record]
        except _Damage:
            walk.dropped_chunks += 1
            walk.dropped_bytes += 9 + len(content)
            continue
        except Exception:  # a record whose fields do not parse: drop it, its framing was whole
            walk.dropped_bytes += 9 + len(content)
            continue
        if op == _OP_CHUNK:
            walk.chunks += 1
        for rec in inner:
            rewriter.add(rec)


def recover_mcap(src: str | Path, dst: str | Path, *, allow_empty: bool = False) -> RecoveryReport:
    """Rewrite what ``src`` still holds into the complete MCAP ``dst`` (written atomically) with a
    ``fleetmine.recovery`` metadata record; ContractError if not one message can be kept (unless
    ``allow_empty``)."""
    from mcap.writer import Writer

    source = Path(src)
    size = source.stat().st_size
    walk = _Walk()
    with open(source, "rb") as fh:
        header, walk.kept_bytes = _header(fh, source)
        with replaced_when_done(dst, suffix=".mcap") as tmp, open(tmp, "wb") as out:
            writer = Writer(out)
            writer.start(profile=header.profile, library=header.library or "fleetmine recover")
            rewriter = _Rewriter(writer)
            _walk(fh, size, rewriter, walk)
            report = RecoveryReport(
                source=str(source), size=size, kept_bytes=walk.kept_bytes,
                lost_bytes=size - walk.kept_bytes + walk.dropped_bytes if not walk.complete else walk.dropped_bytes,
                messages=rewriter.messages, chunks=walk.chunks, dropped_chunks=walk.dropped_chunks,
                dropped_messages=rewriter.orphans, complete=walk.complete, first_ns=rewriter.first_ns,
                last_complete_ns=rewriter.last_ns, stopped=walk.stopped)
            if rewriter.messages == 0 and not allow_empty:
                raise ContractError(f"The MCAP file {str(source)!r} is damaged and holds no complete message to "
                                    f"recover ({walk.stopped}; {size} bytes).")
            writer.add_metadata(RECOVERY_METADATA, report.to_metadata())
            writer.finish()
    return report


def recovery_of(path: str | Path) -> dict[str, str] | None:
    """The ``fleetmine.recovery`` metadata of a recovered MCAP (None if it was not recovered)."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        for record in make_reader(fh).iter_metadata():
            if record.name == RECOVERY_METADATA:
                return dict(record.metadata)
    return None
