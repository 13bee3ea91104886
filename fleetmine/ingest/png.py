"""Cheap structural checks of PNG bytes, so passthrough never copies a broken file into MCAP.

``png_info`` walks the chunk list (no decompression, no CRC): it catches truncation, garbage and
files that are not PNG at all, and returns the size and colour type from IHDR. Decoding is left
to whoever needs pixels.
"""

from __future__ import annotations

import mmap
import struct
from dataclasses import dataclass

from fleetmine.core.errors import IngestError

__all__ = ["HEAD_BYTES", "IEND", "PngError", "PngInfo", "png_ends", "png_info"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHUNK_HEADER = struct.Struct(">I4s")
_IHDR = struct.Struct(">IIBBBBB")
# colour type -> channels
_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


class PngError(IngestError, ValueError):
    """The bytes are not a complete PNG file (the reason is the message); an IngestError, and a
    ValueError for the callers that catch it as one."""


@dataclass(frozen=True, kw_only=True)
class PngInfo:
    width: int
    height: int
    bit_depth: int
    channels: int


HEAD_BYTES = 8 + 25  # signature + IHDR chunk
IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def _header(data: bytes | memoryview) -> PngInfo:
    """The IHDR of PNG bytes that hold at least the signature and the IHDR chunk; PngError if wrong."""
    if bytes(data[:8]) != _SIGNATURE:
        raise PngError("it does not start with the PNG signature")
    length, kind = _CHUNK_HEADER.unpack_from(data, 8)
    if kind != b"IHDR" or length != 13:
        raise PngError("its first chunk is not a 13-byte IHDR")
    width, height, depth, colour, _, _, _ = _IHDR.unpack_from(data, 16)
    if width == 0 or height == 0 or colour not in _CHANNELS:
        raise PngError(f"its IHDR is invalid ({width}x{height}, colour type {colour})")
    return PngInfo(width=width, height=height, bit_depth=depth, channels=_CHANNELS[colour])


def png_ends(head: bytes, tail: bytes) -> PngInfo | None:
    """The IHDR of a PNG from its first 33 and last 12 bytes when it ends with IEND, else None.

    The quick check for large files: a truncated file lacks the IEND trailer. Raises PngError
    when the header is already wrong.
    """
    if len(head) < HEAD_BYTES:
        raise PngError("it does not start with the PNG signature")
    info = _header(head)
    return info if tail == IEND else None


def png_info(data: bytes | memoryview | mmap.mmap) -> PngInfo:
    """Size and pixel layout of a PNG; raises PngError if it is truncated or malformed."""
    view = memoryview(data)
    try:
        return _walk(view)
    finally:
        view.release()  # an mmap cannot close while a view of it lives (e.g. in a traceback)


def _walk(view: memoryview) -> PngInfo:
    if len(view) < HEAD_BYTES + 12 or bytes(view[:8]) != _SIGNATURE:
        raise PngError("it does not start with the PNG signature" if len(view) >= 8 else "it is too short to be a PNG")
    info = _header(view)
    offset, end, seen_data = 8, len(view), False
    while True:
        if offset + 12 > end:
            raise PngError(f"it is truncated at byte {end} (no IEND chunk)")
        length, kind = _CHUNK_HEADER.unpack_from(view, offset)
        offset += 12 + length
        if offset > end:
            raise PngError(f"chunk {kind!r} runs past the end of the file (truncated at byte {end})")
        if kind == b"IDAT":
            seen_data = True
        elif kind == b"IEND":
            break
    if not seen_data:
        raise PngError("it has no image data (IDAT chunk)")
    return info
