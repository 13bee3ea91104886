"""`fleetmine check` on ingested files: PNG CRC32s cover the zero-copy image bytes (whose MCAP
chunks carry CRC 0), and chunk time ranges are verified against the messages and the chunk index."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from ingest_builders import write_kitti
from typer.testing import CliRunner

from fleetmine.cli import app
from fleetmine.core.check import validate
from fleetmine.core.integrity import png_crc_error
from fleetmine.core.mcapio import RecordingReader
from fleetmine.ingest import ingest_path
from fleetmine.core import mcapchunks as passthrough


def _errors(path: Path) -> list[str]:
    return [str(p) for p in validate(path) if p.severity == "error"]


@pytest.fixture
def drive(tmp_path: Path):  # type: ignore[no-untyped-def]
    tree = write_kitti(tmp_path / "raw", frames=12, oxts=False, velodyne=False)
    out = tmp_path / "k.mcap"
    ingest_path(tree.drive, out)
    assert _errors(out) == []
    return tree, out


def test_png_crc_error_names_the_chunk() -> None:
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", bytes(13)) + chunk(b"IDAT", b"abcdef") + chunk(b"IEND", b"")
    assert png_crc_error(png) is None
    flipped = bytearray(png)
    flipped[8 + 25 + 8 + 2] ^= 0x01  # a byte inside the IDAT data
    assert png_crc_error(bytes(flipped)).startswith("PNG chunk b'IDAT' at byte 33 fails its CRC32")
    assert "without an IEND" in png_crc_error(png[:-12])
    assert "past the end" in png_crc_error(png[:-14])
    assert "signature" in png_crc_error(b"JFIF" + png[4:])


def test_a_flipped_byte_inside_an_ingested_png_fails_check_naming_topic_and_message(drive) -> None:  # type: ignore[no-untyped-def]
    tree, out = drive
    data = bytearray(out.read_bytes())
    target = tree.images["image_03"][7]
    at = data.find(target)
    assert at > 0 and data.find(target, at + 1) == -1
    with RecordingReader(out) as reader:  # the chunk holding it carries no MCAP CRC (zero-copy path)
        chunk = max((i for i in reader.summary.chunk_indexes if i.chunk_start_offset < at),
                    key=lambda i: i.chunk_start_offset)
    assert struct.unpack_from("<I", data, chunk.chunk_start_offset + 9 + 24)[0] == 0
    data[at + len(target) // 2] ^= 0x10
    bad = out.with_name("flipped.mcap")
    bad.write_bytes(bytes(data))
    errors = _errors(bad)
    assert len(errors) == 1, errors
    assert errors[0].startswith("error [/cam_right/image]: message 7 (log time ")
    assert "fails its CRC32" in errors[0]
    result = CliRunner().invoke(app, ["check", str(bad)])
    assert result.exit_code == 1 and "/cam_right/image" in result.output and "message 7" in result.output


def _chunk_with_several_images(path: Path) -> tuple[int, int, int]:
    """(offset, start, end) of the first chunk holding messages at more than one log time."""
    with RecordingReader(path) as reader:
        for index in sorted(reader.summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
            if index.message_end_time > index.message_start_time:
                return index.chunk_start_offset, index.message_start_time, index.message_end_time
    raise AssertionError("no chunk spans several log times")


def test_a_chunk_record_whose_end_was_overwritten_fails_check(drive) -> None:  # type: ignore[no-untyped-def]
    _, out = drive
    offset, start, end = _chunk_with_several_images(out)
    data = bytearray(out.read_bytes())
    assert struct.unpack_from("<QQ", data, offset + 9) == (start, end)
    struct.pack_into("<Q", data, offset + 17, start)  # chunk record: start, end after opcode and length
    bad = out.with_name("range.mcap")
    bad.write_bytes(bytes(data))
    errors = _errors(bad)
    assert any(f"says its messages lie in [{start}, {start}] ns but" in e for e in errors), errors
    assert any(f"its index says [{start}, {end}] ns, the chunk record says [{start}, {start}]" in e
               for e in errors), errors


def test_chunks_written_with_end_equal_to_start_fail_check(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The writer bug itself (chunk record and index agree, both wrong): the messages give it away."""
    real = passthrough._prepare_chunk

    def end_is_start(pending, prefix):  # type: ignore[no-untyped-def]
        chunk = real(pending, prefix)
        body = bytearray(chunk.header)
        struct.pack_into("<Q", body, 17, chunk.start)
        return passthrough._Chunk(header=bytes(body), fixed_len=chunk.fixed_len, records_len=chunk.records_len,
                                  start=chunk.start, end=chunk.start, offsets=chunk.offsets)

    monkeypatch.setattr(passthrough, "_prepare_chunk", end_is_start)
    tree = write_kitti(tmp_path / "raw", frames=12, oxts=False, velodyne=False)
    out = tmp_path / "k.mcap"
    ingest_path(tree.drive, out)
    errors = _errors(out)
    # the first message outside [start, start] is the second of the chunk (each camera keeps its own time)
    assert any("[/cam_right/image]" in e and "windowed reads skip them" in e for e in errors), errors
