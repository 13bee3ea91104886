"""KITTI Raw -> unified MCAP: round trip, calibration, rig, poses, skips, bad input, real files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from ingest_builders import PERIOD_NS, T0_NS, write_kitti

from fleetmine.core.check import validate
from fleetmine.core.errors import IngestError
from fleetmine.core.mcapio import RecordingReader
from fleetmine.core.time import parse_iso_ns
from fleetmine.ingest import INGEST_METADATA, detect_format, ingest_path


def _errors(path: Path) -> list[str]:
    return [str(p) for p in validate(path) if p.severity == "error"]


def test_sync_drive_round_trip_is_exact(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=5)
    assert detect_format(tree.drive) == "kitti"
    out = tmp_path / "drive.mcap"
    summary = ingest_path(tree.drive, out, vehicle="car-7")
    assert summary.format == "kitti" and summary.output == out and out.is_file()
    assert summary.frames["/cam_left/image"] == 5 and summary.frames["/cam_right/image"] == 5
    assert summary.frames["/gps"] == 5 and summary.frames["/tf"] == 5 and summary.frames["/lidar/points"] == 5
    assert summary.skipped == {}
    assert summary.duration_ns == tree.times["velodyne_points"][-1] - tree.times["image_02"][0]
    assert _errors(out) == []
    with RecordingReader(out) as reader:
        left = list(reader.images("cam_left"))
        assert [im.data for im in left] == tree.images["image_02"]  # PNG bytes untouched
        assert [im.log_time_ns for im in left] == tree.times["image_02"]
        right = list(reader.messages(["/cam_right/image"]))
        # every camera keeps its own time (the builder offsets image_03 by 0.48 ms from image_02)
        assert [m.log_time_ns for m in right] == tree.times["image_03"]
        assert [m.decode().timestamp.ToNanoseconds() for m in right] == tree.times["image_03"]
        assert [m.publish_time_ns for m in right] == tree.times["image_03"]
        pairs = list(reader.stereo_frames())
        assert [p.log_time_ns for p in pairs] == tree.times["image_02"]
        assert [p.right.log_time_ns for p in pairs] == tree.times["image_03"]
        assert [p.right.data for p in pairs] == tree.images["image_03"]
        info = reader.recording_info()
        assert info is not None and info.source_format == "kitti" and info.vehicle == "car-7"
        assert info.sequence == "2011_09_26_drive_0001_sync" and "UTC" in info.timezone
        assert set(reader.attachments()) >= {"calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"}
        assert "stereo_log_time" not in reader.metadata()[INGEST_METADATA]


def test_rectified_calibration_and_baseline(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=2, cams=("image_00", "image_01", "image_02", "image_03"))
    out = tmp_path / "d.mcap"
    ingest_path(tree.drive, out)
    with RecordingReader(out) as reader:
        calibs = reader.calibrations()
        assert set(calibs) == {"cam_gray_left", "cam_gray_right", "cam_left", "cam_right"}
        right = calibs["cam_right"]
        p_rect_03 = np.array([[721.5377, 0, 609.5593, -339.5242], [0, 721.5377, 172.854, 0], [0, 0, 1, 0]])
        np.testing.assert_allclose(right.P, p_rect_03, rtol=1e-6)
        np.testing.assert_allclose(right.K, p_rect_03[:, :3], rtol=1e-6)
        assert right.D.size == 0 and (right.width, right.height) == (48, 16)
        rig = reader.stereo_rig()
        assert rig.baseline == pytest.approx((44.85728 + 339.5242) / 721.5377, rel=1e-6)
        assert reader.stereo_rig("cam_gray_left", "cam_gray_right").baseline == pytest.approx(387.5744 / 721.5377, rel=1e-6)


def test_rig_and_ego_pose(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=3)
    out = tmp_path / "d.mcap"
    ingest_path(tree.drive, out)
    with RecordingReader(out) as reader:
        static = {(t.parent, t.child): t for t in reader.transforms(static=True)}
        assert {("imu", "velodyne"), ("velodyne", "cam_gray_left"), ("cam_gray_left", "cam_left"),
                ("cam_gray_left", "cam_right")} <= set(static)
        # cam_left sits at -P_rect_02[0,3]/fx along cam0's x axis (pykitti's T_cam2 inverted)
        np.testing.assert_allclose(static[("cam_gray_left", "cam_left")].translation,
                                   [-44.85728 / 721.5377, 0, 0], atol=1e-9)
        poses = list(reader.transforms())
        assert [(t.parent, t.child) for t in poses] == [("world", "imu")] * 3
        np.testing.assert_allclose(poses[0].translation, 0, atol=1e-9)
        assert 1.0 < np.linalg.norm(poses[1].translation[:2]) < 2.0  # 1e-5 deg lat+lon ~ 1.4 m
        fixes = [m.decode() for m in reader.messages(["/gps"])]
        assert fixes[0].latitude == pytest.approx(49.015003823272) and fixes[0].frame_id == "imu"


def test_blank_timestamps_and_missing_frames_never_shift_later_frames(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=6, cams=("image_02",), blank=(1,), missing=(3,), oxts=False,
                       velodyne=False)
    out = tmp_path / "d.mcap"
    summary = ingest_path(tree.drive, out)
    assert summary.skipped == {"/cam_left/image: blank timestamp": 1, "/cam_left/image: missing file": 1}
    with RecordingReader(out) as reader:
        times = [im.log_time_ns for im in reader.images("cam_left")]
        assert times == [T0_NS + i * PERIOD_NS for i in (0, 2, 4, 5)]
        assert reader.metadata()[INGEST_METADATA]["skipped: /cam_left/image: missing file"] == "1"
    with pytest.raises(IngestError, match=r"line 2 is blank.*--strict"):
        ingest_path(tree.drive, tmp_path / "strict.mcap", strict=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.mcap", "raw"]  # no partial file left


def test_unordered_timestamps_are_written_in_time_order(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=5, oxts=False, velodyne=False)
    for folder in ("image_02", "image_03"):
        ts = tree.drive / folder / "timestamps.txt"
        lines = ts.read_text().splitlines()
        lines[2], lines[3] = lines[3], lines[2]  # frame 2 stamped after frame 3
        ts.write_text("\n".join(lines) + "\n")
    out = tmp_path / "d.mcap"
    summary = ingest_path(tree.drive, out)
    assert summary.frames["/cam_left/image"] == 5 and summary.skipped == {}
    assert _errors(out) == []
    with RecordingReader(out) as reader:
        left = list(reader.images("cam_left"))
        t = tree.times["image_02"]
        assert [im.log_time_ns for im in left] == [t[0], t[1], t[2], t[3], t[4]]
        assert left[2].data == tree.images["image_02"][3]  # the file stamped t[2] is frame 3
        assert len(list(reader.stereo_frames())) == 5


def test_no_lidar_option_and_gray_only_drive(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=2, cams=("image_00",))
    summary = ingest_path(tree.drive, tmp_path / "d.mcap", lidar=False)
    assert "/lidar/points" not in summary.frames and summary.frames["/cam_gray_left/image"] == 2


def test_extract_drive_uses_raw_calibration(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=2, cams=("image_02", "image_03"), variant="extract", velodyne=False)
    out = tmp_path / "e.mcap"
    summary = ingest_path(tree.drive, out)
    assert summary.frames["/cam_left/image"] == 2
    assert _errors(out) == []
    with RecordingReader(out) as reader:
        cal = reader.calibration("cam_left")
        assert cal.D.size == 5 and cal.K[0, 0] == pytest.approx(721.5377)
        assert (cal.width, cal.height) == (56, 20)
        right = list(reader.messages(["/cam_right/image"]))
        assert [m.log_time_ns for m in right] == tree.times["image_03"]  # unsynced: own times


# -- bad input -------------------------------------------------------------------------------
def test_missing_calibration_is_an_error(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=2)
    (tree.drive.parent / "calib_cam_to_cam.txt").unlink()
    with pytest.raises(IngestError, match="calib_cam_to_cam.txt"):
        ingest_path(tree.drive, tmp_path / "d.mcap", format="kitti")
    assert not (tmp_path / "d.mcap").exists()


def test_malformed_calibration_names_file_and_line(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=2)
    calib = tree.drive.parent / "calib_cam_to_cam.txt"
    lines = calib.read_text().splitlines()
    index = next(i for i, ln in enumerate(lines) if ln.startswith("P_rect_03"))
    lines[index] = lines[index].rsplit(" ", 1)[0]  # 11 values
    calib.write_text("\n".join(lines) + "\n")
    with pytest.raises(IngestError, match=rf"calib_cam_to_cam.txt' line {index + 1}: P_rect_03 has 11 values"):
        ingest_path(tree.drive, tmp_path / "d.mcap")
    assert not (tmp_path / "d.mcap").exists()


def test_unparseable_timestamp_names_line(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=3)
    ts = tree.drive / "image_02" / "timestamps.txt"
    lines = ts.read_text().splitlines()
    lines[2] = "2011-09-26 13:02:26.1x4361088"
    ts.write_text("\n".join(lines) + "\n")
    with pytest.raises(IngestError, match=r"image_02/timestamps.txt' line 3"):
        ingest_path(tree.drive, tmp_path / "d.mcap")


def test_image_size_not_matching_calibration_is_an_error(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=2, size=(48, 16))
    small = write_kitti(tmp_path / "other", frames=2, size=(40, 16))
    shutil.copy(small.drive / "image_03" / "data" / "0000000001.png", tree.drive / "image_03" / "data" / "0000000001.png")
    with pytest.raises(IngestError, match=r"0000000001.png' is 40x16 but the calibration .* says 48x16"):
        ingest_path(tree.drive, tmp_path / "d.mcap")
    assert not (tmp_path / "d.mcap").exists()


def test_corrupt_and_truncated_png_are_skipped_or_strict_errors(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=4, oxts=False, velodyne=False)
    png = tree.drive / "image_02" / "data" / "0000000001.png"
    png.write_bytes(png.read_bytes()[:-20])
    (tree.drive / "image_03" / "data" / "0000000002.png").write_bytes(b"not a png at all, just text")
    summary = ingest_path(tree.drive, tmp_path / "d.mcap")
    assert summary.skipped == {"/cam_left/image: corrupt PNG": 1, "/cam_right/image: corrupt PNG": 1}
    assert summary.frames["/cam_left/image"] == 3
    with pytest.raises(IngestError, match=r"0000000001.png' is not a valid PNG: .*truncated"):
        ingest_path(tree.drive, tmp_path / "s.mcap", strict=True)
    assert not (tmp_path / "s.mcap").exists()


def test_truncated_velodyne_scan_is_skipped(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=3, cams=("image_02",))
    scan = tree.drive / "velodyne_points" / "data" / "0000000001.bin"
    scan.write_bytes(scan.read_bytes()[:-3])
    summary = ingest_path(tree.drive, tmp_path / "d.mcap")
    assert summary.skipped == {"/lidar/points: truncated scan": 1} and summary.frames["/lidar/points"] == 2


def test_interrupt_leaves_no_partial_file(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=4)

    def interrupt(progress) -> None:
        if progress.done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ingest_path(tree.drive, tmp_path / "d.mcap", progress=interrupt)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["raw"]


def test_existing_output_is_refused(tmp_path: Path) -> None:
    tree = write_kitti(tmp_path / "raw", frames=1)
    (tmp_path / "d.mcap").write_bytes(b"keep me")
    with pytest.raises(FileExistsError):
        ingest_path(tree.drive, tmp_path / "d.mcap")
    assert (tmp_path / "d.mcap").read_bytes() == b"keep me"


# -- real files ------------------------------------------------------------------------------
def _real_drive(real: Path, base: Path, *, frames: int | None) -> Path:
    meta = real / "kitti_raw_2011_09_26_meta"
    day = base / "2011_09_26"
    drive = day / "2011_09_26_drive_0001_sync"
    (drive / "image_02").mkdir(parents=True)
    for calib in (meta / "2011_09_26_calib" / "2011_09_26").glob("calib_*.txt"):
        shutil.copy(calib, day / calib.name)
    lines = (meta / "2011_09_26_drive_0001_sync/2011_09_26/2011_09_26_drive_0001_sync/image_02/timestamps.txt"
             ).read_text().splitlines(keepends=True)
    (drive / "image_02" / "timestamps.txt").write_text("".join(lines[:frames]))
    (drive / "image_02" / "data").symlink_to(real / "kitti_raw_2011_09_26_left" / "image_02" / "data")
    return drive


@pytest.mark.realdata
def test_real_kitti_left_images_with_real_calibration(real_data: Path, tmp_path: Path) -> None:
    drive = _real_drive(real_data, tmp_path, frames=40)
    out = tmp_path / "real.mcap"
    summary = ingest_path(drive, out)
    assert summary.frames["/cam_left/image"] == 40 and summary.skipped == {}
    assert _errors(out) == []
    stamps = [parse_iso_ns(line) for line in (drive / "image_02" / "timestamps.txt").read_text().splitlines()]
    assert stamps[0] == 1317042145961661696  # 2011-09-26 13:02:25.961661696, to the nanosecond
    with RecordingReader(out) as reader:
        images = list(reader.images("cam_left"))
        assert [im.log_time_ns for im in images] == stamps
        src = real_data / "kitti_raw_2011_09_26_left" / "image_02" / "data"
        assert images[7].data == (src / "0000000007.png").read_bytes()
        cal = reader.calibration("cam_left")
        assert (cal.width, cal.height) == (1242, 375)
        assert cal.P[0, 3] == pytest.approx(44.85728) and cal.K[0, 0] == pytest.approx(721.5377)


@pytest.mark.realdata
def test_real_timestamps_longer_than_the_images_count_missing_frames(real_data: Path, tmp_path: Path) -> None:
    drive = _real_drive(real_data, tmp_path, frames=None)  # 108 lines, 40 images
    summary = ingest_path(drive, tmp_path / "real.mcap")
    assert summary.frames["/cam_left/image"] == 40
    assert summary.skipped == {"/cam_left/image: missing file": 68}
