"""What ``RecordingWriter`` does below mcap's public API: per-stream compression and image files
written into the MCAP without user-space copies.

mcap's Python ``Writer`` copies an image about five times (protobuf serialisation, chunk buffer,
chunk record, record buffer, file) and CRCs every chunk, so ingest ran several times slower than
copying the files. ``FileChunks`` writes the image stream's chunks by hand as MCAP records: the
protobuf ``CompressedImage`` is framed around the file's bytes, and the bytes themselves go from
the source file into the output with ``os.sendfile`` (in the kernel, as ``shutil.copyfile`` does),
on a sender thread while the next chunk is prepared (both calls release the GIL). Chunks carry
CRC 0 ("not computed", MCAP spec). Chunk indexes, message indexes and statistics are added to the
mcap writer's own summary bookkeeping, so the file is an ordinary indexed MCAP.

That bookkeeping, and switching the compression per chunk, use private fields of
``mcap.writer.Writer``. ``McapInternals`` is the only place that touches them: it checks at
construction that the installed mcap is a version this was verified with and that every field is
there with the expected type, and raises ``ContractError`` otherwise, so that a change in mcap
fails loudly (in the tests first) instead of silently writing something else.
"""

from __future__ import annotations

import errno
import os
import struct
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from fleetmine.core.errors import ContractError, IngestError

__all__ = ["VERIFIED_MCAP_MAJOR", "FileChunks", "McapInternals", "compressed_image_head"]

VERIFIED_MCAP_MAJOR = 1
"""mcap's major version whose ``Writer`` internals ``McapInternals`` was verified against (1.6.0)."""

_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_CHUNK_FIXED = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_OP_MESSAGE, _OP_CHUNK = 0x05, 0x06
MAX_OPEN = 128  # files queued (open) per chunk at most, whatever their size

# private field of mcap.writer.Writer -> what it must be (checked by McapInternals)
_FIELDS: dict[str, Callable[[Any], bool]] = {
    "_Writer__chunk_indices": lambda v: isinstance(v, list),
    "_Writer__statistics": lambda v: all(hasattr(v, a) for a in (
        "message_count", "message_start_time", "message_end_time", "channel_message_counts", "chunk_count")),
    "_Writer__channels": lambda v: isinstance(v, dict),
    "_Writer__schemas": lambda v: isinstance(v, dict),
    "_Writer__compression": lambda v: hasattr(v, "value"),
    "_Writer__enable_data_crcs": lambda v: v is False,  # a data-section CRC would miss the hand-written chunks
}


class McapInternals:
    """The private fields of one ``mcap.writer.Writer`` that ``RecordingWriter`` relies on.

    Raises ContractError at construction if the installed mcap's major version is not
    ``VERIFIED_MCAP_MAJOR`` or a field is missing or of another kind.
    """

    def __init__(self, writer: Any, version: str | None = None) -> None:
        if version is None:
            from mcap.writer import __version__ as version
        major = version.split(".")[0]
        if major != str(VERIFIED_MCAP_MAJOR):
            raise ContractError(
                f"mcap {version} is installed, but fleetmine's RecordingWriter was verified with mcap "
                f"{VERIFIED_MCAP_MAJOR}.x only (it updates the writer's private summary fields); install "  # pragma: no mutate
                f"mcap>={VERIFIED_MCAP_MAJOR},<{VERIFIED_MCAP_MAJOR + 1} or re-verify "  # pragma: no mutate
                "fleetmine/core/mcapchunks.py")  # pragma: no mutate
        wrong = [name for name, ok in _FIELDS.items() if not hasattr(writer, name) or not ok(getattr(writer, name))]
        if wrong:
            raise ContractError(
                f"mcap {version}'s Writer no longer has the private fields {wrong} as fleetmine's RecordingWriter "
                "expects them; its chunk and summary bookkeeping would be wrong, so nothing is written "  # pragma: no mutate
                "(re-verify fleetmine/core/mcapchunks.py against this mcap)")  # pragma: no mutate
        self._writer = writer

    def set_compression(self, compression: Any) -> None:
        """The compression of the chunk mcap closes next (mcap has one setting per writer)."""
        self._writer._Writer__compression = compression

    def announcement(self, channel_id: int) -> tuple[Any, Any]:
        """(Schema, Channel) records of a registered channel."""
        channel = self._writer._Writer__channels[channel_id]
        return self._writer._Writer__schemas[channel.schema_id], channel

    def account(self, times: list[tuple[int, int]], chunk_index: Any) -> None:
        """Add one hand-written chunk ((channel id, log time) per message) to the summary."""
        stats = self._writer._Writer__statistics
        for channel_id, log_time in times:
            if stats.message_count == 0:
                stats.message_start_time = log_time
            else:
                stats.message_start_time = min(stats.message_start_time, log_time)
            stats.message_end_time = max(stats.message_end_time, log_time)
            stats.channel_message_counts[channel_id] += 1
            stats.message_count += 1
        stats.chunk_count += 1
        self._writer._Writer__chunk_indices.append(chunk_index)


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def compressed_image_head(channel_id: int, *, frame_id: str, fmt: str, log_time_ns: int, publish_time_ns: int,
                          size: int) -> tuple[bytes, int]:
    """The bytes of an MCAP Message record of a ``foxglove.CompressedImage`` before its last ``size``
    bytes (the image file), and the protobuf message's length. The message's ``timestamp`` is the
    log time. ``data`` comes last so that the file's bytes end the record (protobuf parsers accept
    fields in any order; ``write_image`` serialises the same fields in field-number order)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    fields = CompressedImage(frame_id=frame_id, format=fmt)
    fields.timestamp.FromNanoseconds(log_time_ns)
    data_field = CompressedImage.DESCRIPTOR.fields_by_name["data"].number
    proto_head = fields.SerializeToString() + _varint(data_field << 3 | 2) + _varint(size)
    head = _MESSAGE_HEADER.pack(_OP_MESSAGE, _MESSAGE_FIXED + len(proto_head) + size, channel_id, 0, log_time_ns,
                                publish_time_ns) + proto_head
    return head, len(proto_head) + size


@dataclass
class _Pending:
    channel_id: int
    log_time_ns: int
    head: bytes  # message record header + protobuf fields before the data bytes
    fd: int
    size: int
    path: str


@dataclass(frozen=True)
class _Chunk:
    header: bytes  # chunk record header + schema/channel records
    fixed_len: int  # opcode, length and the chunk's fields before its records
    records_len: int
    start: int
    end: int
    offsets: dict[int, list[tuple[int, int]]]  # channel -> (log time, offset in the records)


def _prepare_chunk(pending: list[_Pending], prefix: bytes) -> _Chunk:
    offsets: dict[int, list[tuple[int, int]]] = {}
    pos = len(prefix)
    for p in pending:
        offsets.setdefault(p.channel_id, []).append((p.log_time_ns, pos))
        pos += len(p.head) + p.size
    start, end = min(p.log_time_ns for p in pending), max(p.log_time_ns for p in pending)
    body = _CHUNK_FIXED.pack(start, end, pos, 0) + struct.pack("<I", 0) + struct.pack("<Q", pos)  # "" = no compression
    header = struct.pack("<BQ", _OP_CHUNK, len(body) + pos) + body + prefix
    return _Chunk(header=header, fixed_len=9 + len(body), records_len=pos, start=start, end=end, offsets=offsets)


def _write_all(fd: int, parts: list[bytes]) -> None:
    """writev, finishing a short write (possible when a signal or a full disk interrupts it)."""
    done = os.writev(fd, parts)
    data = b"".join(parts)
    while done < len(data):
        done += os.write(fd, data[done:])


def _close_all(pending: list[_Pending]) -> None:
    for p in pending:
        os.close(p.fd)


def _copy_file(out: int, p: _Pending) -> None:
    """``p.size`` bytes of ``p.fd`` appended to ``out``: sendfile, or read/write where the file
    systems (or the platform) do not support it."""
    sent = 0
    use_sendfile = hasattr(os, "sendfile")
    while sent < p.size:
        if use_sendfile:
            try:
                n = os.sendfile(out, p.fd, sent, p.size - sent)
            except OSError as err:
                if err.errno not in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
                    raise
                use_sendfile = False
                continue
        else:
            block = os.pread(p.fd, min(p.size - sent, 1 << 20), sent)
            n = len(block)
            if n:
                _write_all(out, [block])
        if n == 0:
            raise IngestError(f"{p.path!r} shrank while it was being written ({sent} of {p.size} bytes).")
        sent += n


def _send_chunk(fd: int, chunk: _Chunk, pending: list[_Pending]) -> Any:
    """Write one chunk and its message indexes at the end of ``fd`` (runs on the sender thread:
    sendfile and writev release the GIL, so the next chunk is prepared meanwhile). Returns the
    ChunkIndex; closes the files."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import ChunkIndex, MessageIndex

    try:
        chunk_offset = os.lseek(fd, 0, os.SEEK_END)
        heads = [chunk.header]
        for p in pending:
            heads.append(p.head)
            _write_all(fd, heads)
            heads = []
            _copy_file(fd, p)
    finally:
        _close_all(pending)
    chunk_length = chunk.fixed_len + chunk.records_len
    index_offset = chunk_offset + chunk_length
    builder, index_offsets = RecordBuilder(), {}
    for cid, records in chunk.offsets.items():
        index_offsets[cid] = index_offset + builder.count
        MessageIndex(channel_id=cid, records=records).write(builder)
    index_bytes = builder.end()
    _write_all(fd, [index_bytes])
    return ChunkIndex(message_start_time=chunk.start, message_end_time=chunk.end, chunk_start_offset=chunk_offset,
                      chunk_length=chunk_length, message_index_offsets=index_offsets,
                      message_index_length=len(index_bytes), compression="", compressed_size=chunk.records_len,
                      uncompressed_size=chunk.records_len)


class FileChunks:
    """The queue of image files to write as uncompressed chunks of their own.

    ``add`` takes over an open file descriptor; ``flush`` hands the queue to the sender thread as
    one chunk (after the previous one is done); ``wait`` finishes the chunk in flight and accounts
    it. The owner calls ``wait`` before anything else writes to the file.
    """

    def __init__(self, fh: Any, internals: McapInternals, chunk_bytes: int) -> None:
        self._fh, self._internals, self._chunk_bytes = fh, internals, chunk_bytes
        self._queue: list[_Pending] = []
        self._queued_bytes = 0
        self._announced: set[int] = set()
        self._sender = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-passthrough")
        self._inflight: tuple[list[_Pending], Future[Any]] | None = None

    def add(self, *, channel_id: int, log_time_ns: int, head: bytes, fd: int, size: int, path: str) -> None:
        self._queue.append(_Pending(channel_id, log_time_ns, head, fd, size, path))
        self._queued_bytes += size
        if self._queued_bytes >= self._chunk_bytes or len(self._queue) >= MAX_OPEN:
            self.flush()

    def _announcements(self, pending: list[_Pending]) -> bytes:
        """Schema and Channel records of channels this path has not written yet (they may sit in the
        mcap writer's open chunk, later in the file than our chunk)."""
        from mcap.data_stream import RecordBuilder

        builder = RecordBuilder()
        for cid in dict.fromkeys(p.channel_id for p in pending):
            if cid in self._announced:
                continue
            schema, channel = self._internals.announcement(cid)
            schema.write(builder)
            channel.write(builder)
            self._announced.add(cid)
        return builder.end()

    def flush(self) -> None:
        """Hand the queued files to the background sender (after the previous chunk is done)."""
        if not self._queue:
            return
        self.wait()
        pending, self._queue, self._queued_bytes = self._queue, [], 0
        try:
            chunk = _prepare_chunk(pending, self._announcements(pending))
            self._fh.flush()  # the sender writes to the descriptor directly
        except BaseException:
            _close_all(pending)
            raise
        self._inflight = (pending, self._sender.submit(_send_chunk, self._fh.fileno(), chunk, pending))

    def wait(self) -> None:
        """Finish the chunk in flight, then account it in the mcap writer's summary bookkeeping."""
        if self._inflight is None:
            return
        pending, future = self._inflight
        self._inflight = None
        chunk_index = future.result()
        self._fh.seek(0, os.SEEK_END)
        self._internals.account([(p.channel_id, p.log_time_ns) for p in pending], chunk_index)

    def close(self) -> None:
        """Write what is queued and wait for it."""
        self.flush()
        self.wait()
        self._sender.shutdown()

    def abort(self) -> None:
        """Wait for the chunk in flight (its error is irrelevant now), close the queued files."""
        if self._inflight is not None:
            _, future = self._inflight
            self._inflight = None
            future.exception()
        _close_all(self._queue)
        self._queue = []
        self._sender.shutdown()
