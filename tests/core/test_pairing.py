"""Stereo and RGB-D frames paired by log time within a tolerance: every sensor keeps its own time."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import ContractError
from fleetmine.core.frames import Image
from fleetmine.core.mcapindex import indexed_log_times
from fleetmine.core.mcapio import RecordingInfo, RecordingReader, RecordingWriter
from fleetmine.core.pairing import (
    DEFAULT_FRAME_PERIOD_NS,
    PairingCounts,
    TimePairer,
    default_tolerance_ns,
    frame_period_ns,
    pair_in_window,
    widened,
)
from fleetmine.core.time import TimeWindow, parse_iso_ns

T0 = 1_700_000_000_000_000_000
P = 100_000_000  # 10 Hz
MS = 1_000_000
REAL_DRIVE = "kitti_raw_2011_09_26_meta/2011_09_26_drive_0001_sync/2011_09_26/2011_09_26_drive_0001_sync"


def _calib(name: str, tx: float = 0.0) -> CameraCalibration:
    return CameraCalibration.pinhole(frame_id=name, width=8, height=4, fx=10, cx=4, cy=2, tx=tx)


def _mono(value: int, camera: str, t: int, encoding: str = "mono8") -> Image:
    dtype = np.uint16 if encoding == "16UC1" else np.uint8
    return Image.from_array(np.full((4, 8), value, dtype), camera=camera, log_time_ns=t, encoding=encoding)


def _stereo(path: Path, left: list[int | None], right: list[int | None]) -> None:
    """Frame i: left image of value i at left[i], right image of value 100 + i at right[i] (None = missing)."""
    with RecordingWriter(path, recording=RecordingInfo(source_format="test", source_path="/x")) as w:
        w.write_calibration("cam_left", _calib("cam_left"), T0)
        w.write_calibration("cam_right", _calib("cam_right", tx=-5.4), T0)
        for i, (tl, tr) in enumerate(zip(left, right, strict=True)):
            if tl is not None:
                w.write_image(_mono(i, "cam_left", tl))
            if tr is not None:
                w.write_image(_mono(100 + i, "cam_right", tr))


def _values(frames) -> list[tuple[int, int]]:
    return [(int(f.left.to_array()[0, 0]), int(f.right.to_array()[0, 0])) for f in frames]


# -- the pairer ------------------------------------------------------------------------------
def _run(items: list[tuple[int, str, bool]], tol: int) -> tuple[list[tuple[str, str]], TimePairer[str]]:
    pairer: TimePairer[str] = TimePairer(tolerance_ns=tol)
    out = [p for t, name, ref in items for p in pairer.push(t, name, reference=ref)]
    return out + pairer.finish(), pairer


def test_nearest_partner_within_tolerance_wins() -> None:
    items = [(0, "r0", False), (10, "L0", True), (14, "r1", False), (100, "L1", True), (148, "r2", False)]
    pairs, pairer = _run(items, tol=50)
    assert pairs == [("L0", "r1"), ("L1", "r2")]  # r1 is 4 from L0, r0 10; r2 is 48 from L1
    assert (pairer.counts.pairs, pairer.counts.unpaired_reference, pairer.counts.unpaired_partner) == (2, 0, 1)
    assert pairer.counts.largest_offset_ns == 48


def test_tolerance_is_inclusive_and_ties_take_the_earlier_partner() -> None:
    assert _run([(0, "L", True), (50, "r", False)], tol=50)[0] == [("L", "r")]
    assert _run([(0, "L", True), (51, "r", False)], tol=50)[0] == []
    assert _run([(0, "a", False), (5, "L", True), (10, "b", False)], tol=50)[0] == [("L", "a")]
    assert _run([(7, "L", True), (7, "r", False)], tol=0)[0] == [("L", "r")]


def test_pairs_are_settled_as_the_stream_moves_and_memory_stays_bounded() -> None:
    pairer: TimePairer[int] = TimePairer(tolerance_ns=40)
    settled: list[tuple[int, int]] = []
    for i in range(1000):
        settled += pairer.push(i * 100, i, reference=True)
        settled += pairer.push(i * 100 + 3, -i, reference=False)
        assert len(pairer._refs) + len(pairer._partners) <= 2  # nothing older than the tolerance is kept
    assert settled == [(i, -i) for i in range(999)]  # the last pair is open until the stream moves on
    assert pairer.finish() == [(999, -999)]


def test_out_of_order_items_and_negative_tolerance_are_refused() -> None:
    pairer: TimePairer[str] = TimePairer(tolerance_ns=5)
    pairer.push(10, "a", reference=True)
    with pytest.raises(ContractError, match="log-time order"):
        pairer.push(9, "b", reference=False)
    with pytest.raises(ContractError, match=">= 0"):
        TimePairer(tolerance_ns=-1)


def test_widened_window_and_pairs_at_its_edges() -> None:
    assert widened(TimeWindow(start_ns=100, stop_ns=200), 30) == TimeWindow(start_ns=70, stop_ns=230)
    assert widened(TimeWindow(start_ns=10, stop_ns=None), 30) == TimeWindow(start_ns=0, stop_ns=None)
    assert widened(TimeWindow(), 30) == TimeWindow()
    # references L at 100, 200, 300; partners r 5 before each; the window [100, 300) holds L100, L200
    items = sorted([(t, True, f"L{t}") for t in (100, 200, 300)] + [(t - 5, False, f"r{t}") for t in (100, 200, 300)])
    counts = PairingCounts()
    assert list(pair_in_window(items, TimeWindow(start_ns=100, stop_ns=300), 40, counts)) == [
        ("L100", "r100"), ("L200", "r200")]
    assert (counts.pairs, counts.unpaired_reference, counts.unpaired_partner, counts.largest_offset_ns) == (2, 0, 0, 5)


def test_frame_period_is_the_median_interval() -> None:
    assert frame_period_ns([0, 100, 200, 400, 500]) == 100  # one dropped frame does not move it
    assert frame_period_ns([5, 5]) is None and frame_period_ns([]) is None
    assert default_tolerance_ns([0, 100, 200]) == 50
    assert default_tolerance_ns([3]) == DEFAULT_FRAME_PERIOD_NS // 2
    from mcap.opcode import Opcode

    from fleetmine.core import mcapindex
    assert mcapindex.OP_MESSAGE_INDEX == Opcode.MESSAGE_INDEX


# -- recordings ------------------------------------------------------------------------------
def test_jittered_stereo_with_a_missing_partner_on_each_side(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n = 10
    left: list[int | None] = [T0 + i * P + int(rng.integers(-8, 9)) * MS for i in range(n)]
    right: list[int | None] = [T0 + i * P + int(rng.integers(-8, 9)) * MS for i in range(n)]
    right[3] = None  # the right image of frame 3 is lost
    left[6] = None  # the left image of frame 6 is lost
    path = tmp_path / "jitter.mcap"
    _stereo(path, left, right)
    with RecordingReader(path) as reader:
        assert abs(reader.pairing_tolerance_ns("/cam_left/image") - P // 2) <= 8 * MS  # half the median interval
        frames = list(reader.stereo_frames())
        assert _values(frames) == [(i, 100 + i) for i in range(n) if i not in (3, 6)]
        assert [f.log_time_ns for f in frames] == [left[i] for i in range(n) if i not in (3, 6)]
        assert [f.right.log_time_ns for f in frames] == [right[i] for i in range(n) if i not in (3, 6)]
        counts = reader.last_pairing
        assert counts is not None and (counts.pairs, counts.unpaired_reference, counts.unpaired_partner) == (8, 1, 1)
        # a tight tolerance pairs only the frames whose cameras are within 2 ms of each other
        tight = list(reader.stereo_frames(tolerance_ns=2 * MS))
        close = [i for i in range(n) if left[i] is not None and right[i] is not None
                 and abs(left[i] - right[i]) <= 2 * MS]  # type: ignore[operator]
        assert [v for v, _ in _values(tight)] == close
        # a window keeps the pairs of the frames whose left image lies in it
        window = TimeWindow(start_ns=T0 + 2 * P - P // 2, stop_ns=T0 + 5 * P + P // 2)
        assert [v for v, _ in _values(reader.stereo_frames(window=window))] == [2, 4, 5]


def test_exact_times_still_pair(tmp_path: Path) -> None:
    times: list[int | None] = [T0 + i * P for i in range(4)]
    path = tmp_path / "exact.mcap"
    _stereo(path, times, list(times))
    with RecordingReader(path) as reader:
        assert _values(reader.stereo_frames()) == [(i, 100 + i) for i in range(4)]
        assert reader.last_pairing is not None and reader.last_pairing.largest_offset_ns == 0


def test_rgbd_depth_a_few_ms_late_and_one_depth_missing(tmp_path: Path) -> None:
    path = tmp_path / "rgbd.mcap"
    with RecordingWriter(path) as w:
        w.write_calibration("rgbd_front", _calib("rgbd_front"), T0)
        for i in range(6):
            t = T0 + i * 33_333_333  # 30 Hz
            w.write_image(_mono(i, "rgbd_front", t))
            if i != 2:
                w.write_depth(_mono(1000 + i, "rgbd_front", t + (3 + i) * MS, encoding="16UC1"))
    with RecordingReader(path) as reader:
        frames = list(reader.rgbd_frames("rgbd_front"))
        got = [(int(f.color.to_array()[0, 0]), int(f.depth.to_array()[0, 0])) for f in frames]
        assert got == [(i, 1000 + i) for i in range(6) if i != 2]
        assert [f.log_time_ns for f in frames] == [T0 + i * 33_333_333 for i in range(6) if i != 2]


def test_log_times_come_from_the_message_index_and_match_a_scan(tmp_path: Path) -> None:
    times: list[int | None] = [T0 + i * P + (i % 3) * MS for i in range(7)]
    path = tmp_path / "t.mcap"
    _stereo(path, times, [None if t is None else t + MS for t in times])
    with RecordingReader(path) as reader:
        scanned = [m.log_time_ns for m in reader.messages(["/cam_right/image"])]
        assert indexed_log_times(reader._fh, reader.summary, "/cam_right/image") == scanned
        assert reader.log_times("/cam_right/image") == scanned
        assert reader.log_times("/nothing") == []
        window = TimeWindow(start_ns=T0 + P, stop_ns=T0 + 3 * P)
        assert reader.log_times("/cam_left/image", window) == [t for t in times if t is not None and t in window]


def test_log_times_of_an_unindexed_file_are_read_from_the_messages(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "plain.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh, use_chunking=False)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/a", "json", sid)
        for t in (5, 17, 29):
            w.add_message(cid, t, b"{}", t)
        w.finish()
    with RecordingReader(path) as reader:
        assert indexed_log_times(reader._fh, reader.summary, "/a") is None
        assert reader.log_times("/a") == [5, 17, 29]


# -- real KITTI timestamps ---------------------------------------------------------------------
def _real_times(real: Path, folder: str) -> list[int]:
    lines = (real / REAL_DRIVE / folder / "timestamps.txt").read_text().splitlines()
    return [parse_iso_ns(line) for line in lines if line.strip()]


@pytest.mark.realdata
def test_real_kitti_stereo_timestamps_pair_frame_by_frame(real_data: Path, tmp_path: Path) -> None:
    left, right = _real_times(real_data, "image_02"), _real_times(real_data, "image_03")
    assert len(left) == len(right) == 108
    offsets = np.array(right) - np.array(left)
    assert (offsets != 0).all() and np.abs(offsets).max() < MS  # the cameras differ by fractions of a ms
    path = tmp_path / "real_times.mcap"
    _stereo(path, list(left), list(right))
    with RecordingReader(path) as reader:
        tol = reader.pairing_tolerance_ns("/cam_left/image")
        assert 50 * MS < tol < 53 * MS  # half of KITTI's ~103.5 ms camera period
        frames = list(reader.stereo_frames())
        assert [(f.left.log_time_ns, f.right.log_time_ns) for f in frames] == list(zip(left, right, strict=True))
        assert _values(frames) == [(i % 256, (100 + i) % 256) for i in range(108)]
        assert reader.last_pairing is not None and reader.last_pairing.largest_offset_ns == int(np.abs(offsets).max())


@pytest.mark.realdata
def test_real_kitti_drive_ingests_with_each_cameras_own_time(real_data: Path, tmp_path: Path) -> None:
    """The real left images as image_02 and (as stand-ins for the absent right camera) image_03, each
    with its real timestamps.txt: ingest keeps both cameras' times, the reader pairs them."""
    from fleetmine.ingest import ingest_path

    meta = real_data / "kitti_raw_2011_09_26_meta"
    day = tmp_path / "2011_09_26"
    drive = day / "2011_09_26_drive_0001_sync"
    for calib in (meta / "2011_09_26_calib" / "2011_09_26").glob("calib_*.txt"):
        day.mkdir(parents=True, exist_ok=True)
        shutil.copy(calib, day / calib.name)
    for folder in ("image_02", "image_03"):
        (drive / folder).mkdir(parents=True)
        lines = (real_data / REAL_DRIVE / folder / "timestamps.txt").read_text().splitlines(keepends=True)
        (drive / folder / "timestamps.txt").write_text("".join(lines[:40]))
        (drive / folder / "data").symlink_to(real_data / "kitti_raw_2011_09_26_left" / "image_02" / "data")
    out = tmp_path / "real.mcap"
    summary = ingest_path(drive, out)
    assert summary.frames["/cam_left/image"] == summary.frames["/cam_right/image"] == 40
    left, right = _real_times(real_data, "image_02")[:40], _real_times(real_data, "image_03")[:40]
    with RecordingReader(out) as reader:
        assert reader.log_times("/cam_left/image") == left
        assert reader.log_times("/cam_right/image") == right  # not rewritten to the left camera's
        frames = list(reader.stereo_frames())
        assert [(f.log_time_ns, f.right.log_time_ns) for f in frames] == list(zip(left, right, strict=True))


def test_a_window_pairs_its_edge_images_as_a_full_read_does(tmp_path: Path) -> None:
    """The right camera fires 0.5 ms before the left (KITTI): a window that starts at a left image
    still pairs it with its right image, which lies just outside; the right image just inside the
    window's end belongs to a left image outside it and is neither yielded nor counted as lost."""
    left: list[int | None] = [T0 + i * P for i in range(8)]
    right: list[int | None] = [t - MS // 2 for t in left if t is not None]
    right[4] = None  # one lost right image inside the window
    path = tmp_path / "early_right.mcap"
    _stereo(path, left, right)
    with RecordingReader(path) as reader:
        window = TimeWindow(start_ns=left[3], stop_ns=left[6])  # right images 5 and 6 inside, 3 just before
        frames = list(reader.stereo_frames(window=window))
        assert _values(frames) == [(3, 103), (5, 105)]
        counts = reader.last_pairing
        assert counts is not None and (counts.pairs, counts.unpaired_reference, counts.unpaired_partner) == (2, 1, 0)
        assert _values(reader.stereo_frames()) == [(i, 100 + i) for i in range(8) if i != 4]
