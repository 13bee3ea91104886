"""The overlapped front end (``FrontEndConfig.overlap``): same output as sequential, errors from the
background thread surface in the caller naming the file, and the thread stops when the consumer does."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.core.frames import Image
from fleetmine.core.mcapio import RecordingInfo, RecordingReader, RecordingWriter
from fleetmine.mining import load_config, mine_recording
from fleetmine.mining.config import MiningConfig
from fleetmine.mining.frontend.frame import Background, FrontEnd, FrontEndConfig

import front_scene as fs  # registered by tests/conftest.py

THREADS = ("fleetmine-frontend-prepare", "fleetmine-frontend-observe")


def _background_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name in THREADS and t.is_alive()]


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from fleetmine.samples import McapSink, feed, generate

    root = tmp_path_factory.mktemp("kitti")
    d = generate(kind="kitti", frames=6, seed=4, size="small")
    feed(d, [McapSink(d, root / "street.mcap")])
    return root / "street.mcap"


def _config(overlap: bool, observe: bool = False) -> MiningConfig:
    mapping = load_config().to_mapping()
    mapping["frontend"] = {**mapping["frontend"], "overlap": overlap, "overlap_observe": observe}
    return MiningConfig.from_mapping(mapping, source="test")


def _stream(mcap: Path, overlap: bool, observe: bool = False) -> list:
    with RecordingReader(mcap) as reader:
        rig = reader.stereo_rig("cam_left", "cam_right")
        fe = FrontEnd(FrontEndConfig(egomotion="none", overlap_observe=observe), rig=rig)
        out = list(fe.stream(reader.stereo_frames("cam_left", "cam_right"), overlap=overlap))
    assert fe.overlapped == overlap and fe.frames == len(out)
    return out


@pytest.mark.parametrize("observe", [False, True])
def test_overlap_gives_the_sequential_front_end_output(drive: Path, observe: bool) -> None:
    sequential, overlapped = _stream(drive, False), _stream(drive, True, observe)
    assert len(sequential) == len(overlapped) == 6
    for (d1, o1), (d2, o2) in zip(sequential, overlapped, strict=True):
        assert d1.index == d2.index and d1.timestamp_ns == d2.timestamp_ns
        np.testing.assert_array_equal(d1.depth, d2.depth)
        np.testing.assert_array_equal(d1.image, d2.image)
        assert d1.ground is not None and d2.ground is not None
        np.testing.assert_array_equal(d1.ground.normal, d2.ground.normal)
        assert d1.ground.offset == d2.ground.offset
        assert [o.box for o in o1] == [o.box for o in o2] and [o.score for o in o1] == [o.score for o in o2]
        for a, b in zip(o1, o2, strict=True):
            np.testing.assert_array_equal(a.class_posterior, b.class_posterior)
            np.testing.assert_array_equal(a.points, b.points)
    assert not _background_threads()


def test_mine_recording_is_the_same_with_and_without_overlap(drive: Path, tmp_path: Path) -> None:
    results = {}
    for overlap, observe in ((False, False), (True, False), (True, True)):
        result = mine_recording(drive, tmp_path / f"{overlap}{observe}", config=_config(overlap, observe),
                                keep_proposals=True)
        with RecordingReader(result.sidecar) as reader:
            messages = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
        results[overlap, observe] = (result.statistics, result.proposal_boxes, messages)
        assert result.statistics.frames == 6
        assert all(f"frontend.{step}" in result.cpu_seconds for step in ("decode", "depth", "proposals"))
        assert result.overlapped == overlap
        assert 0 <= result.cpu_seconds["tracklets"] <= result.cpu_seconds["total"]
    assert results[False, False] == results[True, False] == results[True, True]
    assert not _background_threads()


def _corrupt_drive(path: Path, bad_frame: int, frames: int = 4) -> Path:
    rig = fs.rig()
    left, right, _, _ = fs.render(rig, fs.STREET)
    with RecordingWriter(path, recording=RecordingInfo(source_format="test", source_path="x")) as writer:
        writer.write_calibration("cam_left", rig.left, 1)
        writer.write_calibration("cam_right", rig.right, 1)
        for k in range(frames):
            t = 1_000_000 + k * 100_000_000
            good = Image.from_array(left, camera="cam_left", log_time_ns=t, encoding="png")
            bad = Image(camera="cam_left", log_time_ns=t, frame_id="cam_left", encoding="png", data=b"not a png")
            writer.write_image(bad if k == bad_frame else good)
            writer.write_image(Image.from_array(right, camera="cam_right", log_time_ns=t, encoding="png"))
    return path


@pytest.mark.parametrize(("overlap", "observe"), [(True, False), (True, True), (False, False)])
def test_a_frame_that_does_not_decode_names_the_file(tmp_path: Path, overlap: bool, observe: bool) -> None:
    mcap = _corrupt_drive(tmp_path / "broken.mcap", bad_frame=2)
    with pytest.raises(MiningError, match=r"broken\.mcap.*does not decode") as caught:
        mine_recording(mcap, tmp_path / "out", config=_config(overlap, observe))
    assert "at 201000000 ns" in str(caught.value)  # the third frame's time
    assert not _background_threads()


@pytest.mark.parametrize("observe", [False, True])
def test_closing_the_stream_early_stops_the_background_threads(observe: bool) -> None:
    rig = fs.rig()
    left, right, _, _ = fs.render(rig, fs.STREET)
    frames = (fs.stereo_frame(rig, left, right, t_ns=k) for k in range(50))
    fe = FrontEnd(FrontEndConfig(egomotion="none", classifier="uniform", prefetch_frames=1, overlap_observe=observe),
                  rig=rig)
    stream = fe.stream(frames, overlap=True)
    data, _ = next(stream)
    assert data.index == 0 and len(_background_threads()) == (2 if observe else 1)
    stream.close()
    assert not _background_threads()
    assert fe.frames <= (3 if observe else 1)


def test_background_keeps_order_and_raises_where_the_error_happened() -> None:
    def work(x: int) -> int:
        if x == 3:
            raise ValueError("three is not allowed")
        return 10 * x

    stage = Background(range(6), work, depth=2)
    seen = []
    with pytest.raises(ValueError, match="three"):
        for value in stage:
            seen.append(value)
    stage.close()
    assert seen == [0, 10, 20]
    with pytest.raises(MiningError, match="queue depth"):
        Background([], work, depth=0)


def test_background_close_unblocks_a_full_queue_and_closes_the_source() -> None:
    closed = threading.Event()

    def source():
        try:
            yield from range(1000)
        finally:
            closed.set()

    stage = Background(source(), lambda x: x, depth=1)
    assert next(iter(stage)) == 0
    stage.close()
    assert closed.is_set() and not stage._thread.is_alive()


def test_overlap_options_from_a_mapping() -> None:
    cfg = FrontEndConfig.from_mapping({"overlap": False, "prefetch_frames": 3, "blas_threads": 0})
    assert not cfg.overlap and cfg.prefetch_frames == 3 and cfg.blas_threads == 0
    assert FrontEndConfig().overlap and FrontEndConfig().blas_threads == 1
    with pytest.raises(MiningError, match="prefetch_frames"):
        FrontEndConfig(prefetch_frames=0)
    with pytest.raises(MiningError, match="blas_threads"):
        FrontEndConfig(blas_threads=-1)
    cfg = FrontEndConfig.from_mapping({"opencv_threads": 0})
    assert cfg.opencv_threads == 0 and FrontEndConfig().opencv_threads == 1
    with pytest.raises(MiningError, match="opencv_threads"):
        FrontEndConfig(opencv_threads=-1)


@pytest.mark.parametrize("overlap", [False, True])
def test_opencv_threads_are_limited_while_overlapped_and_restored(drive: Path, overlap: bool) -> None:
    import cv2

    previous = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        with RecordingReader(drive) as reader:
            rig = reader.stereo_rig("cam_left", "cam_right")
            fe = FrontEnd(FrontEndConfig(egomotion="none", opencv_threads=1), rig=rig)
            stream = fe.stream(reader.stereo_frames("cam_left", "cam_right"), overlap=overlap)
            next(stream)
            during = cv2.getNumThreads()
            stream.close()
        assert during == (1 if overlap else 2)  # sequential: OpenCV's workers are the only other thread
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(previous)


def test_the_ground_grid_is_built_ahead_and_used_only_by_its_own_configuration(drive: Path) -> None:
    from dataclasses import replace

    from fleetmine.mining.frontend.proposals import GroundGridProposals, ProposalConfig

    with RecordingReader(drive) as reader:
        rig = reader.stereo_rig("cam_left", "cam_right")
        fe = FrontEnd(FrontEndConfig(egomotion="none"), rig=rig)
        frame = next(iter(reader.stereo_frames("cam_left", "cam_right")))
        data = fe.prepare(frame, 0)
    assert "ground_grid" in data.prepared and fe.cpu_timings["grid"] > 0  # built in prepare (the background step)
    bare = replace(data, prepared={})
    boxes = [o.box for o in fe.generator.propose(data)]
    assert boxes and boxes == [o.box for o in fe.generator.propose(bare)]
    calls = []
    other = GroundGridProposals(ProposalConfig(scales=(1.0,), quickshift=False))
    original = other.grid
    other.grid = lambda f: calls.append(1) or original(f)  # type: ignore[method-assign]
    assert [o.box for o in other.propose(data)] == [o.box for o in other.propose(bare)]
    assert len(calls) == 2  # another configuration builds its own grid, never the prepared one
