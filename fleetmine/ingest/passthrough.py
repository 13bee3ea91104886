"""A zero-copy path for image files passed through untouched (KITTI / EuRoC PNGs).

The core ``RecordingWriter`` hands every message to the mcap Python writer, which copies an image
about five times (protobuf serialisation, chunk buffer, chunk record, record buffer, file) and
CRCs every chunk; ingest then runs several times slower than copying the files. This subclass adds
``write_image_file``: the image stream's chunks are written by hand as MCAP records, the protobuf
``CompressedImage`` is framed around the file's bytes, and the bytes themselves go from the source
file into the output with ``os.sendfile`` (in the kernel, as ``shutil.copyfile`` does), on a
sender thread while the next chunk is prepared (both calls release the GIL). Chunks
carry CRC 0 ("not computed", MCAP spec). Chunk indexes, message indexes and statistics are added
to the mcap writer's own summary bookkeeping, so the file is an ordinary indexed MCAP.

This is a local workaround (see the ingest report): the right home is ``fleetmine.core``.
It relies on private fields of ``mcap.writer.Writer`` and is only used when they exist
(``PassthroughWriter.supported``); otherwise callers fall back to ``write_image``.
"""

from __future__ import annotations

import errno
import os
import struct
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from fleetmine.core.contract import image_topic
from fleetmine.core.errors import IngestError
from fleetmine.core.mcapio import RecordingWriter

__all__ = ["PassthroughWriter"]

_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_CHUNK_FIXED = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_OP_MESSAGE, _OP_CHUNK = 0x05, 0x06
_MAX_OPEN = 128  # files queued (open) per chunk at most, whatever their size
_PRIVATE = ("_Writer__chunk_indices", "_Writer__statistics", "_Writer__channels", "_Writer__schemas", "_Writer__stream")


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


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
    systems do not support it."""
    sent = 0
    use_sendfile = True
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


class PassthroughWriter(RecordingWriter):
    """RecordingWriter with ``write_image_file``: image files go into MCAP without user-space copies."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._queue: list[_Pending] = []
        self._queued_bytes = 0
        self._announced: set[int] = set()
        self._chunk_limit = self._streams["image"].flush_bytes
        self._sender = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-passthrough")
        self._inflight: tuple[list[_Pending], Future[Any]] | None = None

    @property
    def supported(self) -> bool:
        """True if the mcap writer has the fields this path updates (and sendfile exists)."""
        return hasattr(os, "sendfile") and all(hasattr(self._writer, name) for name in _PRIVATE)

    def write_image_file(self, *, camera: str, fd: int, size: int, path: str, fmt: str, log_time_ns: int,
                         stamp_ns: int | None = None) -> None:
        """Queue ``size`` bytes of the open file ``fd`` (``path``, for messages) as a CompressedImage on
        ``/<camera>/image``. The writer takes over ``fd`` and closes it once the bytes are written."""
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        topic = image_topic(camera)
        try:
            cid = self._channel(topic, "foxglove.CompressedImage", "protobuf")
        except BaseException:
            os.close(fd)
            raise
        fields = CompressedImage(frame_id=camera, format=fmt)
        fields.timestamp.FromNanoseconds(log_time_ns if stamp_ns is None else stamp_ns)
        data_tag = _varint(CompressedImage.DESCRIPTOR.fields_by_name["data"].number << 3 | 2) + _varint(size)
        proto_head = fields.SerializeToString() + data_tag
        publish = log_time_ns if stamp_ns is None else stamp_ns
        head = _MESSAGE_HEADER.pack(_OP_MESSAGE, _MESSAGE_FIXED + len(proto_head) + size, cid, 0, log_time_ns,
                                    publish) + proto_head
        self._queue.append(_Pending(cid, log_time_ns, head, fd, size, path))
        self._queued_bytes += size
        self.message_counts[topic] += 1
        self.bytes_written_payload += len(proto_head) + size
        if self._queued_bytes >= self._chunk_limit or len(self._queue) >= _MAX_OPEN:
            self._flush_files()

    def _announcements(self, pending: list[_Pending]) -> bytes:
        """Schema and Channel records of channels this path has not written yet (they may sit in the
        mcap writer's open chunk, later in the file than our chunk)."""
        from mcap.data_stream import RecordBuilder

        builder = RecordBuilder()
        channels = self._writer._Writer__channels  # type: ignore[attr-defined]
        schemas = self._writer._Writer__schemas  # type: ignore[attr-defined]
        for cid in dict.fromkeys(p.channel_id for p in pending):
            if cid in self._announced:
                continue
            channel = channels[cid]
            schemas[channel.schema_id].write(builder)
            channel.write(builder)
            self._announced.add(cid)
        return builder.end()

    def _flush_files(self) -> None:
        """Hand the queued files to the background sender (after the previous chunk is done)."""
        if not self._queue:
            return
        self._wait()
        pending, self._queue, self._queued_bytes = self._queue, [], 0
        try:
            chunk = _prepare_chunk(pending, self._announcements(pending))
            self._fh.flush()  # the sender writes to the descriptor directly
        except BaseException:
            _close_all(pending)
            raise
        self._inflight = (pending, self._sender.submit(_send_chunk, self._fh.fileno(), chunk, pending))

    def _wait(self) -> None:
        """Finish the chunk in flight, then account it in the mcap writer's summary bookkeeping.

        Called before anything else writes to the file (other streams, attachments, metadata).
        """
        inflight = getattr(self, "_inflight", None)  # also called during RecordingWriter.__init__
        if inflight is None:
            return
        pending, future = inflight
        self._inflight = None
        chunk_index = future.result()
        self._fh.seek(0, os.SEEK_END)
        self._account(pending, chunk_index)

    def _account(self, pending: list[_Pending], chunk_index: Any) -> None:
        stats = self._writer._Writer__statistics  # type: ignore[attr-defined]
        for p in pending:
            if stats.message_count == 0:
                stats.message_start_time = p.log_time_ns
            else:
                stats.message_start_time = min(stats.message_start_time, p.log_time_ns)
            stats.message_end_time = max(stats.message_end_time, p.log_time_ns)
            stats.channel_message_counts[p.channel_id] += 1
            stats.message_count += 1
        stats.chunk_count += 1
        self._writer._Writer__chunk_indices.append(chunk_index)  # type: ignore[attr-defined]

    # -- everything else that writes to the file waits for the chunk in flight -------------------
    def _flush_stream(self, name: str) -> None:
        self._wait()
        super()._flush_stream(name)

    def add_attachment(self, *args: Any, **kwargs: Any) -> None:
        self._wait()
        super().add_attachment(*args, **kwargs)

    def add_metadata(self, *args: Any, **kwargs: Any) -> None:
        self._wait()
        super().add_metadata(*args, **kwargs)

    def close(self):  # -> Path
        if not self._closed:
            try:
                self._flush_files()
                self._wait()
            except BaseException:
                self.abort()
                raise
        self._sender.shutdown()
        return super().close()

    def abort(self) -> None:
        if self._inflight is not None:
            _, future = self._inflight
            self._inflight = None
            future.exception()  # wait; its error is the one being handled already, or irrelevant now
        _close_all(self._queue)
        self._queue = []
        self._sender.shutdown()
        super().abort()
