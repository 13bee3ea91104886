"""The zero-copy image path (RecordingWriter.write_image_file): a valid, indexed MCAP whatever the
chunking; and the guard on the mcap internals it relies on."""

from __future__ import annotations

import errno
import hashlib
import os
import re
from pathlib import Path

import numpy as np
import pytest
from helpers_ts import decode_with_ts, node_available
from ingest_builders import png_bytes, write_kitti
from mcap.reader import make_reader

from fleetmine.core import mcapchunks
from fleetmine.core.check import info, validate
from fleetmine.core.errors import ContractError, IngestError
from fleetmine.core.frames import Image
from fleetmine.core.geometry import Transform
from fleetmine.core.mcapchunks import MAX_OPEN, McapInternals
from fleetmine.core.mcapindex import indexed_log_times
from fleetmine.core.mcapio import RecordingInfo, RecordingReader, RecordingWriter
from fleetmine.core.time import TimeWindow
from fleetmine.ingest import ingest_path


def _files(tmp_path: Path, n: int) -> list[Path]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        p = tmp_path / f"{i}.png"
        p.write_bytes(png_bytes(rng, 40, 30, 3))
        out.append(p)
    return out


def _queue(writer: RecordingWriter, path: Path, camera: str, t: int, publish: int | None = None) -> None:
    fd = os.open(path, os.O_RDONLY)
    writer.write_image_file(camera=camera, fd=fd, size=os.fstat(fd).st_size, path=str(path), fmt="png",
                            log_time_ns=t, publish_time_ns=publish)


def test_small_chunks_interleaved_with_other_streams(tmp_path: Path) -> None:
    files = _files(tmp_path, 12)
    out = tmp_path / "p.mcap"
    with RecordingWriter(out, recording=RecordingInfo(source_format="test", source_path="x"), chunk_size=5000) as w:
        for i, f in enumerate(files):
            _queue(w, f, "cam_left" if i % 2 == 0 else "cam_right", 1000 * (i // 2) + i % 2, publish=7 + i)
            w.write_transforms([Transform.from_matrix(parent="world", child="imu", timestamp_ns=i, matrix=np.eye(4))], i)
    assert [p for p in validate(out) if p.severity == "error" and "calibration" not in p.message] == []
    with RecordingReader(out) as reader:
        assert reader.message_counts() == {"/cam_left/image": 6, "/cam_right/image": 6, "/tf": 12}
        left = list(reader.images("cam_left"))
        assert [im.data for im in left] == [f.read_bytes() for f in files[0::2]]
        right = list(reader.messages(["/cam_right/image"]))
        assert [m.log_time_ns for m in right] == [1000 * i + 1 for i in range(6)]
        assert [m.decode().timestamp.ToNanoseconds() for m in right] == [1000 * i + 1 for i in range(6)]
        assert [m.publish_time_ns for m in right] == [8 + 2 * i for i in range(6)]
        assert len(reader.summary.chunk_indexes) > 6
        # both cameras share chunks: each channel's message index is where the chunk index says
        assert indexed_log_times(reader._fh, reader.summary, "/cam_left/image") == [1000 * i for i in range(6)]
        assert indexed_log_times(reader._fh, reader.summary, "/cam_right/image") == [1000 * i + 1 for i in range(6)]
    assert set(info(out).chunks) == {"none", "zstd"}  # image chunks uncompressed, /tf zstd
    if node_available():
        rows = decode_with_ts(out, ["/cam_left/image"])
        assert [r["message"]["data"]["sha256"] for r in rows] == [hashlib.sha256(f.read_bytes()).hexdigest()
                                                                   for f in files[0::2]]


def test_file_shrinking_while_queued_is_an_error_and_leaves_nothing(tmp_path: Path) -> None:
    files = _files(tmp_path, 2)
    out = tmp_path / "p.mcap"
    with pytest.raises(IngestError, match=re.escape(f"{str(files[0])!r} shrank")), RecordingWriter(out) as w:
        _queue(w, files[0], "cam_left", 1)
        files[0].write_bytes(b"")
    assert not out.exists() and not list(tmp_path.glob(".p.mcap*"))


def test_file_path_writes_the_message_write_image_writes(tmp_path: Path) -> None:
    """The same CompressedImage (timestamp, frame id, format, bytes) and counts as the generic path."""
    files = _files(tmp_path, 5)
    images, counts = [], []
    for name, by_file in (("fast.mcap", True), ("slow.mcap", False)):
        with RecordingWriter(tmp_path / name) as w:
            for i, f in enumerate(files):
                camera, t = ("cam_left", "cam_right")[i % 2], 1_000 + 10 * i
                if by_file:
                    _queue(w, f, camera, t)
                else:
                    w.write_image(Image(camera=camera, log_time_ns=t, frame_id=camera, encoding="png",
                                        data=f.read_bytes()))
            counts.append((dict(w.message_counts), w.bytes_written_payload))
        with RecordingReader(tmp_path / name) as reader:
            images.append([(m.topic, m.log_time_ns, m.publish_time_ns, m.decode().SerializeToString(deterministic=True))
                           for m in reader.messages()])
            assert reader.message_counts() == {"/cam_left/image": 3, "/cam_right/image": 2}
        with open(tmp_path / name, "rb") as fh:
            assert [m.sequence for _, _, m in make_reader(fh).iter_messages()] == [0] * 5
    assert images[0] == images[1] and len(images[0]) == 5
    assert counts[0] == counts[1]


def test_many_tiny_files_do_not_exhaust_file_descriptors(tmp_path: Path) -> None:
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    tree = write_kitti(tmp_path / "raw", frames=300, cams=("image_02",), size=(8, 4), oxts=False, velodyne=False)
    # head room above what this (possibly xdist-shared) process already holds open, below 300 files
    in_use = len(os.listdir("/proc/self/fd"))
    resource.setrlimit(resource.RLIMIT_NOFILE, (min(in_use + 250, hard), hard))
    try:
        summary = ingest_path(tree.drive, tmp_path / "tiny.mcap")
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    assert summary.frames["/cam_left/image"] == 300


def test_read_write_fallback_where_sendfile_is_unsupported(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import errno

    def no_sendfile(*args: object) -> int:
        raise OSError(errno.EINVAL, "sendfile not supported here")

    tree = write_kitti(tmp_path / "raw", frames=2, oxts=False, velodyne=False)
    monkeypatch.setattr(os, "sendfile", no_sendfile)
    out = tmp_path / "d.mcap"
    ingest_path(tree.drive, out)
    with RecordingReader(out) as reader:
        assert [im.data for im in reader.images("cam_left")] == tree.images["image_02"]
    assert [p for p in validate(out) if p.severity == "error"] == []


@pytest.mark.parametrize("chunk_size", [None, 8000])
def test_windowed_image_read_returns_exactly_the_frames_in_the_half_open_window(tmp_path: Path,
                                                                                chunk_size: int | None) -> None:
    """Frames 5-14 of a 20-frame drive, whether the window falls inside one chunk or crosses several:
    the reader skips chunks by their [start, end] times, so a chunk whose range is wrong loses frames."""
    files = _files(tmp_path, 20)
    out = tmp_path / "w.mcap"
    kwargs = {} if chunk_size is None else {"chunk_size": chunk_size}
    times = [1_000_000 + 100_000 * i for i in range(20)]
    with RecordingWriter(out, recording=RecordingInfo(source_format="test", source_path="x"), **kwargs) as w:
        for f, t in zip(files, times):
            _queue(w, f, "cam_left", t)
    with RecordingReader(out) as reader:
        assert (len(reader.summary.chunk_indexes) > 3) == (chunk_size is not None)
        window = TimeWindow(start_ns=times[5], stop_ns=times[15])
        got = [(im.log_time_ns, im.data) for im in reader.images("cam_left", window)]
        assert got == [(t, f.read_bytes()) for t, f in zip(times[5:15], files[5:15])]
        assert [im.data for im in reader.images("cam_left", TimeWindow(start_ns=times[19]))] == [files[19].read_bytes()]
        assert list(reader.images("cam_left", TimeWindow(start_ns=times[0], stop_ns=times[0]))) == []


def test_windowed_read_of_an_ingested_kitti_drive(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=20, oxts=False, velodyne=False)
    out = tmp_path / "k.mcap"
    ingest_path(tree.drive, out)
    with RecordingReader(out) as reader:
        times = [m.log_time_ns for m in reader.messages(["/cam_left/image"])]
        assert len(times) == 20
        window = TimeWindow(start_ns=times[5], stop_ns=times[15])
        assert [im.data for im in reader.images("cam_left", window)] == tree.images["image_02"][5:15]


def _round_trip(tmp_path: Path, payloads: list[bytes]) -> list[bytes]:
    paths = []
    for i, data in enumerate(payloads):
        p = tmp_path / f"blob{i}.png"
        p.write_bytes(data)
        paths.append(p)
    out = tmp_path / "blobs.mcap"
    with RecordingWriter(out, recording=RecordingInfo(source_format="test", source_path="x"), chunk_size=8000) as writer:
        for i, p in enumerate(paths):
            _queue(writer, p, "cam_left", 1_000 + i)
    with RecordingReader(out) as reader:
        return [im.data for im in reader.images("cam_left")]


def test_short_writes_and_partial_sendfile_are_completed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the kernel may write or send fewer bytes than asked: writev moves at most 10 bytes a call,
    # write 50, sendfile 777
    real_writev, real_write, real_sendfile = os.writev, os.write, os.sendfile

    def short_writev(fd: int, parts: list[bytes]) -> int:
        return real_writev(fd, [b"".join(parts)[:10]])

    def short_write(fd: int, data: bytes) -> int:
        return real_write(fd, bytes(data[:50]))

    def short_sendfile(out: int, src: int, offset: int, count: int) -> int:
        return real_sendfile(out, src, offset, min(count, 777))

    monkeypatch.setattr(os, "writev", short_writev)
    monkeypatch.setattr(os, "write", short_write)
    monkeypatch.setattr(os, "sendfile", short_sendfile)
    rng = np.random.default_rng(5)
    payloads = [rng.integers(0, 256, n, dtype=np.uint8).tobytes() for n in (5_000, 12_345, 1)]
    assert _round_trip(tmp_path, payloads) == payloads


def test_read_write_fallback_copies_files_larger_than_one_block(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import errno

    def no_sendfile(*args: object) -> int:
        raise OSError(errno.ENOSYS, "no sendfile")

    monkeypatch.setattr(os, "sendfile", no_sendfile)
    rng = np.random.default_rng(6)
    payloads = [rng.integers(0, 256, (1 << 20) * 2 + 333, dtype=np.uint8).tobytes(), b"tail"]
    assert _round_trip(tmp_path, payloads) == payloads


def test_sendfile_errors_other_than_unsupported_propagate(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import errno

    def broken(*args: object) -> int:
        raise OSError(errno.EIO, "disk on fire")

    monkeypatch.setattr(os, "sendfile", broken)
    with pytest.raises(OSError, match="disk on fire"):
        _round_trip(tmp_path, [b"x" * 100])
    assert not (tmp_path / "blobs.mcap").exists()


# -- the guard on mcap's internals --------------------------------------------------------------
def test_the_installed_mcap_passes_the_guard(tmp_path: Path) -> None:
    from mcap.writer import Writer

    with open(tmp_path / "x.mcap", "wb") as fh:
        McapInternals(Writer(fh))  # the version and every private field are as verified


def test_another_mcap_major_version_is_refused_loudly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import mcap.writer

    monkeypatch.setattr(mcap.writer, "__version__", "2.0.0")
    with pytest.raises(ContractError, match=r"mcap 2\.0\.0 is installed.*verified with mcap 1\.x"):
        RecordingWriter(tmp_path / "x.mcap")
    assert list(tmp_path.iterdir()) == []  # no partial file left behind


@pytest.mark.parametrize("field", ["_Writer__chunk_indices", "_Writer__statistics", "_Writer__channels",
                                   "_Writer__schemas", "_Writer__compression"])
def test_a_renamed_private_field_is_refused_loudly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, field: str) -> None:
    import mcap.writer

    real_init = mcap.writer.Writer.__init__

    def renamed(self, *args, **kwargs):  # type: ignore[no-untyped-def]  # a later mcap that renamed one field
        real_init(self, *args, **kwargs)
        setattr(self, field.replace("__", "__renamed_", 1), getattr(self, field))
        delattr(self, field)

    monkeypatch.setattr(mcap.writer.Writer, "__init__", renamed)
    with pytest.raises(ContractError, match=rf"no longer has the private fields \['{field}'\]"):
        RecordingWriter(tmp_path / "x.mcap")
    assert list(tmp_path.iterdir()) == []


def test_a_field_of_another_kind_or_data_crcs_are_refused(tmp_path: Path) -> None:
    from mcap.writer import Writer

    with open(tmp_path / "x.mcap", "wb") as fh:
        with pytest.raises(ContractError, match="_Writer__enable_data_crcs"):
            McapInternals(Writer(fh, enable_data_crcs=True))
        writer = Writer(fh)
        writer._Writer__chunk_indices = ()  # type: ignore[attr-defined]
        with pytest.raises(ContractError, match="_Writer__chunk_indices"):
            McapInternals(writer)
        writer = Writer(fh)
        writer._Writer__statistics = object()  # type: ignore[attr-defined]
        with pytest.raises(ContractError, match="_Writer__statistics"):
            McapInternals(writer)
        for name, value in (("_Writer__channels", []), ("_Writer__schemas", []), ("_Writer__compression", "zstd")):
            writer = Writer(fh)
            setattr(writer, name, value)
            with pytest.raises(ContractError, match=name):
                McapInternals(writer)
    for version in ("1.0.0", "1.99.3"):
        with open(tmp_path / "y.mcap", "wb") as fh:
            McapInternals(Writer(fh), version=version)
    for version in ("0.9.0", "10.0", "11.2.0"):
        with open(tmp_path / "y.mcap", "wb") as fh, pytest.raises(ContractError, match=f"mcap {version} is installed"):
            McapInternals(Writer(fh), version=version)


# -- chunking, statistics and error paths of the file path -----------------------------------------
def _blobs(tmp_path: Path, n: int, size: int) -> list[Path]:
    rng = np.random.default_rng(8)
    out = []
    for i in range(n):
        p = tmp_path / f"b{i}.bin"
        p.write_bytes(rng.integers(0, 256, size, dtype=np.uint8).tobytes())
        out.append(p)
    return out


def test_summary_statistics_count_the_file_chunks_exactly(tmp_path: Path) -> None:
    files = _blobs(tmp_path, 7, 100)
    times = [5_000 + 10 * i for i in range(7)]
    out = tmp_path / "s.mcap"
    with RecordingWriter(out, chunk_size=1) as w:  # every file fills a chunk
        for f, t in zip(files, times, strict=True):
            _queue(w, f, "cam_left", t)
    with RecordingReader(out) as reader:
        stats = reader.summary.statistics
        assert (stats.message_count, stats.message_start_time, stats.message_end_time) == (7, 5_000, times[-1])
        assert stats.chunk_count == len(reader.summary.chunk_indexes) == 7
        assert [im.data for im in reader.images("cam_left")] == [f.read_bytes() for f in files]


@pytest.mark.parametrize(("chunk_size", "per_chunk"), [(200, 2), (201, 3)])
def test_a_chunk_closes_once_its_files_reach_the_chunk_size(tmp_path: Path, chunk_size: int, per_chunk: int) -> None:
    files = _blobs(tmp_path, 9, 100)
    out = tmp_path / "c.mcap"
    with RecordingWriter(out, chunk_size=chunk_size) as w:
        for i, f in enumerate(files):
            _queue(w, f, "cam_left", i)
    with RecordingReader(out) as reader:
        ranges = [(ci.message_start_time, ci.message_end_time) for ci in reader.summary.chunk_indexes]
    assert ranges == [(k, min(k + per_chunk, 9) - 1) for k in range(0, 9, per_chunk)]


def test_a_chunk_holds_at_most_max_open_files(tmp_path: Path) -> None:
    files = _blobs(tmp_path, MAX_OPEN + 20, 3)
    out = tmp_path / "m.mcap"
    with RecordingWriter(out) as w:
        for i, f in enumerate(files):
            _queue(w, f, "cam_left", i)
    with RecordingReader(out) as reader:
        ranges = [(ci.message_start_time, ci.message_end_time) for ci in reader.summary.chunk_indexes]
    assert ranges == [(0, MAX_OPEN - 1), (MAX_OPEN, MAX_OPEN + 19)]


@pytest.mark.parametrize("path", ["sendfile", "read_write"])
def test_exactly_size_bytes_from_the_file_start_whatever_the_descriptor_position(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, path: str) -> None:
    """The file grew after it was measured and its descriptor was read from: the message holds the
    first ``size`` bytes (a partial first sendfile included)."""
    real_sendfile, calls = os.sendfile, []

    def first_call_short(out: int, src: int, offset: int | None, count: int) -> int:
        calls.append(count)
        return real_sendfile(out, src, offset, min(count, 1000) if len(calls) == 1 else count)

    def unsupported(*args: object) -> int:
        raise OSError(errno.EINVAL, "no sendfile here")

    monkeypatch.setattr(os, "sendfile", first_call_short if path == "sendfile" else unsupported)
    data = np.random.default_rng(9).integers(0, 256, (1 << 20) + 5000, dtype=np.uint8).tobytes()
    src = tmp_path / "grown.bin"
    src.write_bytes(data)
    size = (1 << 20) + 100
    out = tmp_path / "g.mcap"
    with RecordingWriter(out) as w:
        fd = os.open(src, os.O_RDONLY)
        os.lseek(fd, 1234, os.SEEK_SET)
        w.write_image_file(camera="cam_left", fd=fd, size=size, path=str(src), fmt="png", log_time_ns=1)
    with RecordingReader(out) as reader:
        assert [im.data for im in reader.images("cam_left")] == [data[:size]]
        # nothing more was written than the chunk holds: the message index follows it where its index says
        assert indexed_log_times(reader._fh, reader.summary, "/cam_left/image") == [1]
    expected = ("PNG signature", "fleetmine.recording", "calibration")  # random bytes, a bare writer
    assert [p.message for p in validate(out) if p.severity == "error" and not any(e in p.message for e in expected)] == []
    assert (len(calls) >= 2) == (path == "sendfile")


def test_a_channel_is_defined_before_its_first_message_for_streaming_readers(tmp_path: Path) -> None:
    """Chunk 2 holds a camera already announced (chunk 1) and a new one: both are defined in order."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    files = _blobs(tmp_path, 4, 100)
    out = tmp_path / "o.mcap"
    with RecordingWriter(out, chunk_size=200) as w:
        for f, (camera, t) in zip(files, [("cam_left", 0), ("cam_left", 1), ("cam_left", 2), ("cam_right", 2)],
                                  strict=True):
            _queue(w, f, camera, t)
    seen: set[int] = set()
    topics = []
    with open(out, "rb") as fh:
        for record in StreamReader(fh).records:
            if isinstance(record, Channel):
                seen.add(record.id)
            elif isinstance(record, Message):
                assert record.channel_id in seen, f"message of channel {record.channel_id} before its definition"
                topics.append(record.channel_id)
    assert len(topics) == 4 and len(set(topics)) == 2


def test_an_error_preparing_a_chunk_closes_its_files_and_is_raised_as_is(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(pending, prefix):  # type: ignore[no-untyped-def]
        raise RuntimeError("chunk preparation failed")

    monkeypatch.setattr(mcapchunks, "_prepare_chunk", broken)
    files = _blobs(tmp_path, 1, 100)
    fd = os.open(files[0], os.O_RDONLY)
    with pytest.raises(RuntimeError, match="chunk preparation failed"), RecordingWriter(tmp_path / "e.mcap", chunk_size=1) as w:
        w.write_image_file(camera="cam_left", fd=fd, size=100, path=str(files[0]), fmt="png", log_time_ns=1)
    with pytest.raises(OSError, match="Bad file descriptor"):
        os.fstat(fd)
    assert not any(tmp_path.glob("*.mcap*")) and not any(tmp_path.glob(".e.mcap*"))


def test_an_error_while_a_chunk_is_in_flight_aborts_cleanly(tmp_path: Path) -> None:
    files = _blobs(tmp_path, 3, 100)
    with pytest.raises(ValueError, match="the caller's own error"), RecordingWriter(tmp_path / "f.mcap", chunk_size=1) as w:
        for i, f in enumerate(files):
            _queue(w, f, "cam_left", i)  # each fills a chunk: the last is in flight
        raise ValueError("the caller's own error")
    assert not any(tmp_path.glob("*.mcap")) and not any(tmp_path.glob(".f.mcap*"))
