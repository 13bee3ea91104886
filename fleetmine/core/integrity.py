"""Byte-level integrity checks of ``fleetmine check``: one pass over an MCAP file's records.

* Chunk CRCs and the data-section CRC, where the writer computed them (a CRC of 0 means "not
  computed" in MCAP; the zero-copy ingest path, ``RecordingWriter.write_image_file``, writes 0).
* Chunk time ranges: every message's log time lies in its chunk record's [start, end], and each
  chunk record's range equals its chunk index's in the summary (readers skip chunks by these
  ranges, so a wrong one silently drops messages from windowed reads).
* PNG chunk CRC32s of every PNG in a ``foxglove.CompressedImage`` message (the bytes that carry
  no MCAP chunk CRC are then still covered: a flipped byte in an ingested PNG fails its chunk's
  CRC32). JPEG images and raw images have no checksum of their own and are not verified beyond
  the MCAP CRCs that cover them.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

__all__ = ["ChunkRange", "RecordScan", "png_crc_error", "scan_records"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
COMPRESSED_IMAGE = "foxglove.CompressedImage"


@dataclass(frozen=True, slots=True, kw_only=True)
class ChunkRange:
    """One chunk record as found in the file: its stated [start, end] and the messages' extremes."""

    start_ns: int
    end_ns: int
    outside: int  # messages whose log time lies outside [start, end]
    first_outside: tuple[str, int, int] | None  # (topic, per-topic message number, log time)


@dataclass
class RecordScan:
    """What one pass over the records found (filled in while ``scan_records`` iterates)."""

    chunks: list[ChunkRange] = field(default_factory=list)


def png_crc_error(data: bytes | memoryview) -> str | None:
    """None if ``data`` is a PNG whose every chunk matches its CRC32 (through IEND); else the problem."""
    view = memoryview(data)
    if bytes(view[:8]) != PNG_SIGNATURE:
        return "does not start with the PNG signature"
    pos, size = 8, len(view)
    while pos + 12 <= size:
        length = int.from_bytes(view[pos:pos + 4], "big")
        kind = bytes(view[pos + 4:pos + 8])
        end = pos + 8 + length
        if end + 4 > size:
            return f"PNG chunk {kind!r} at byte {pos} claims {length} bytes, past the end of the image ({size} bytes)"
        stored = int.from_bytes(view[end:end + 4], "big")
        actual = zlib.crc32(view[pos + 4:end])
        if stored != actual:
            return f"PNG chunk {kind!r} at byte {pos} fails its CRC32 (stored {stored:08x}, computed {actual:08x})"
        if kind == b"IEND":
            return None
        pos = end + 4
    return f"the PNG ends after {size} bytes without an IEND chunk"


def _image_bytes(data: bytes) -> tuple[str, bytes]:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    msg = CompressedImage()
    msg.ParseFromString(data)
    return msg.format, msg.data


def image_error(schema_name: str, data: bytes) -> str | None:
    """The PNG CRC problem of a CompressedImage message holding a PNG (None for other messages)."""
    if schema_name != COMPRESSED_IMAGE:
        return None
    try:
        fmt, payload = _image_bytes(data)
    except Exception:  # noqa: BLE001 - a message that does not parse is reported by the decode check
        return None
    if "png" not in fmt.lower():
        return None
    return png_crc_error(payload)


def scan_records(fh: BinaryIO, scan: RecordScan) -> Iterator[tuple[str, str, int, int, bytes]]:
    """(topic, schema name, log time, publish time, data) of every message in file order, validating
    chunk and data-section CRCs (raises on corrupt or truncated data) and recording each chunk's
    time range into ``scan``."""
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, int]] = {}
    counts: dict[str, int] = {}

    def message(record: Message) -> tuple[str, str, int, int, bytes]:
        topic, schema_id = channels.get(record.channel_id, (f"<channel {record.channel_id}>", 0))
        counts[topic] = counts.get(topic, 0) + 1
        return topic, schemas.get(schema_id, ""), record.log_time, record.publish_time, record.data

    def learn(record: object) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            channels[record.id] = (record.topic, record.schema_id)

    for record in StreamReader(fh, emit_chunks=True, validate_crcs=True).records:
        if not isinstance(record, Chunk):
            learn(record)
            if isinstance(record, Message):
                yield message(record)
            continue
        outside, first = 0, None
        for inner in breakup_chunk(record, validate_crc=True):
            learn(inner)
            if isinstance(inner, Message):
                item = message(inner)
                if not record.message_start_time <= inner.log_time <= record.message_end_time:
                    outside += 1
                    first = first or (item[0], counts[item[0]] - 1, inner.log_time)
                yield item
        scan.chunks.append(ChunkRange(start_ns=record.message_start_time, end_ns=record.message_end_time,
                                      outside=outside, first_outside=first))
