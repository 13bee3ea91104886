"""Reading an MCAP's indexes without its message data: per-topic log times from the MessageIndex
records that follow each chunk (16 bytes per message), located by the summary's chunk indexes."""

from __future__ import annotations

import os
import struct
from typing import Any, BinaryIO

import numpy as np

__all__ = ["indexed_log_times"]

OP_MESSAGE_INDEX = 0x07  # mcap.opcode.Opcode.MESSAGE_INDEX
_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, records length


def _message_index_times(fh: BinaryIO, offset: int, channel_id: int) -> list[int] | None:
    """The log times of one MessageIndex record at ``offset`` (read with pread: the file position
    the mcap reader relies on does not move), or None if no such record is there."""
    fd = fh.fileno()
    head = os.pread(fd, _HEAD.size, offset)
    if len(head) < _HEAD.size:
        return None
    opcode, length, cid, records_length = _HEAD.unpack(head)
    if opcode != OP_MESSAGE_INDEX or cid != channel_id or records_length % 16 or records_length + 6 > length:
        return None
    body = os.pread(fd, records_length, offset + _HEAD.size)
    if len(body) < records_length:
        return None
    return np.frombuffer(body, dtype="<u8").reshape(-1, 2)[:, 0].astype(np.int64).tolist()


def indexed_log_times(fh: BinaryIO, summary: Any, topic: str) -> list[int] | None:
    """The log times (ns, unsorted) of every message on ``topic`` from the message indexes, or
    None when the file has no chunk indexes or an index is not where its chunk index says (the
    caller then reads the messages)."""
    if summary is None or not summary.chunk_indexes:
        return None
    ids = [cid for cid, ch in summary.channels.items() if ch.topic == topic]
    times: list[int] = []
    for index in summary.chunk_indexes:
        for cid in ids:
            offset = index.message_index_offsets.get(cid)
            if offset is None:
                continue
            found = _message_index_times(fh, offset, cid)
            if found is None:
                return None
            times.extend(found)
    return times
