"""The zero-copy image path (RecordingWriter.write_image_file): a valid, indexed MCAP whatever the
chunking; and the guard on the mcap internals it relies on."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest
from helpers_ts import decode_with_ts, node_available
from ingest_builders import png_bytes, write_kitti

from fleetmine.core.check import validate
from fleetmine.core.errors import ContractError, IngestError
from fleetmine.core.frames import Image
from fleetmine.core.geometry import Transform
from fleetmine.core.mcapchunks import McapInternals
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
    if node_available():
        rows = decode_with_ts(out, ["/cam_left/image"])
        assert [r["message"]["data"]["sha256"] for r in rows] == [hashlib.sha256(f.read_bytes()).hexdigest()
                                                                   for f in files[0::2]]


def test_file_shrinking_while_queued_is_an_error_and_leaves_nothing(tmp_path: Path) -> None:
    files = _files(tmp_path, 2)
    out = tmp_path / "p.mcap"
    with pytest.raises(IngestError, match="shrank"), RecordingWriter(out) as w:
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
    # the kernel may write or send fewer bytes than asked: every call here moves at most 777 bytes
    real_writev, real_sendfile = os.writev, os.sendfile

    def short_writev(fd: int, parts: list[bytes]) -> int:
        return real_writev(fd, [b"".join(parts)[:777]])

    def short_sendfile(out: int, src: int, offset: int, count: int) -> int:
        return real_sendfile(out, src, offset, min(count, 777))

    monkeypatch.setattr(os, "writev", short_writev)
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
