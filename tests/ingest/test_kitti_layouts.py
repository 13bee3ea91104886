"""KITTI Tracking / Odometry / Object layouts -> unified MCAP: the real samples, hand-built trees
for the error cases, and a synthetic drive put into the Tracking layout, mined and evaluated."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from fleetmine.core.check import validate
from fleetmine.core.errors import IngestError
from fleetmine.core.mcapio import RecordingReader
from fleetmine.ingest import INGEST_METADATA, detect_format, ingest_path
from fleetmine.ingest.kitti_bench import GROUND_TRUTH_ATTACHMENT
from fleetmine.mining.evaluation_io import load_ground_truth_sequence

TRACKING = "kitti_tracking_left_0001_0016"
ODOMETRY = "kitti_odometry_color_seq02_20f"
OBJECT = "kitti_object_stereo_rcnn_demo"


def _errors(path: Path) -> list[str]:
    return [str(p) for p in validate(path) if p.severity == "error"]


def _label_rows(path: Path, frames: set[int]) -> list[list[str]]:
    return [ln.split() for ln in path.read_text().splitlines() if ln.strip() and int(ln.split()[0]) in frames]


# -- Tracking ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("seq", "frames", "size"), [("0001", [10, 15, 20], (1242, 375)),
                                                     ("0016", [2, 7, 12], (1224, 370))])
def test_real_tracking_left_only(real_data: Path, tmp_path: Path, seq: str, frames: list[int],
                                 size: tuple[int, int]) -> None:
    root = real_data / TRACKING
    assert detect_format(root) == "kitti-tracking"
    out = tmp_path / f"{seq}.mcap"
    summary = ingest_path(root, out, sequence=seq)
    assert summary.frames["/cam_left/image"] == 3 and "/cam_right/image" not in summary.frames
    assert summary.frames["/tf"] == 3 and summary.frames["/gps"] == 3 and summary.skipped == {}
    assert _errors(out) == []
    split = root / "training"
    with RecordingReader(out) as reader:
        images = list(reader.images("cam_left"))
        assert [im.data for im in images] == [(split / "image_02" / seq / f"{i:06d}.png").read_bytes() for i in frames]
        assert [im.log_time_ns for im in images] == [i * 100_000_000 for i in frames]
        cal = reader.calibrations()["cam_left"]
        assert (cal.width, cal.height) == size
        p2 = next(ln for ln in (split / "calib" / f"{seq}.txt").read_text().splitlines() if ln.startswith("P2:"))
        np.testing.assert_allclose(cal.P.ravel(), [float(v) for v in p2.split()[1:]])
        info = reader.recording_info()
        assert info is not None and info.source_format == "kitti-tracking" and info.sequence == seq
        meta = reader.metadata()[INGEST_METADATA]
        assert meta["source_frames"] == " ".join(map(str, frames)) and "time_base" in meta
        labels = reader.attachments()[GROUND_TRUTH_ATTACHMENT].decode().splitlines()
    # the labels of source frames 10, 15, 20 became frames 0, 1, 2, every field kept
    source = _label_rows(split / "label_02" / f"{seq}.txt", set(frames))
    assert len(labels) == len(source) > 0
    for line, row in zip(labels, source, strict=True):
        parts = line.split()
        assert int(parts[0]) == frames.index(int(row[0])) and parts[1:] == row[1:17]
    gt = load_ground_truth_sequence(out)
    assert len(gt.gt) == 3
    for k, f in enumerate(frames):
        objects = [r for r in source if int(r[0]) == f and r[2] != "DontCare"]
        assert len(gt.gt[k].ids) == len(objects)


def test_real_tracking_oxts_pose_moves_with_the_car(real_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "t.mcap"
    ingest_path(real_data / TRACKING, out, sequence="0001")
    with RecordingReader(out) as reader:
        poses = [m.decode() for m in reader.messages(["/tf"])]
    xyz = np.array([[t.translation.x, t.translation.y, t.translation.z] for p in poses for t in p.transforms])
    step = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    # sequence 0001 drives at ~10 m/s: five frames (0.5 s) are a few metres, never zero, never 100 m
    assert np.all(step > 1.0) and np.all(step < 20.0)


def test_tracking_needs_a_sequence_when_there_are_several(real_data: Path, tmp_path: Path) -> None:
    with pytest.raises(IngestError, match="--sequence"):
        ingest_path(real_data / TRACKING, tmp_path / "x.mcap")
    with pytest.raises(IngestError, match="'0099' is not in"):
        ingest_path(real_data / TRACKING, tmp_path / "x.mcap", sequence="0099")
    assert not (tmp_path / "x.mcap").exists()


def _tiny_tracking(root: Path, *, frames: int = 3, stereo: bool = True, label: str | None = None,
                   calib: bool = True) -> Path:
    import cv2

    split = root / "training"
    rng = np.random.default_rng(0)
    for folder in ("image_02", "image_03") if stereo else ("image_02",):
        (split / folder / "0000").mkdir(parents=True)
        for i in range(frames):
            cv2.imwrite(str(split / folder / "0000" / f"{i:06d}.png"), rng.integers(0, 255, (16, 48, 3), np.uint8))
    (split / "calib").mkdir()
    if calib:
        (split / "calib" / "0000.txt").write_text(
            "P0: 700 0 24 0 0 700 8 0 0 0 1 0\nP1: 700 0 24 -378 0 700 8 0 0 0 1 0\n"
            "P2: 700 0 24 45 0 700 8 0 0 0 1 0\nP3: 700 0 24 -333 0 700 8 0 0 0 1 0\n"
            "R_rect 1 0 0 0 1 0 0 0 1\nTr_velo_cam 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n"
            "Tr_imu_velo 1 0 0 -0.8 0 1 0 0.3 0 0 1 -0.8\n")
    if label is not None:
        (split / "label_02").mkdir()
        (split / "label_02" / "0000.txt").write_text(label)
    return root


def test_tiny_stereo_tracking_pairs_and_baseline(tmp_path: Path) -> None:
    root = _tiny_tracking(tmp_path / "trk", label="0 3 Car 0 0 -1.5 1 2 30 14 1.5 1.6 4 1 1.6 12 0.1\n")
    out = tmp_path / "t.mcap"
    summary = ingest_path(root, out)  # one sequence: chosen without --sequence
    assert summary.frames["/cam_left/image"] == 3 and summary.frames["/cam_right/image"] == 3
    with RecordingReader(out) as reader:
        assert len(list(reader.stereo_frames())) == 3
        calibs = reader.calibrations()
        baseline = (calibs["cam_left"].P[0, 3] - calibs["cam_right"].P[0, 3]) / 700.0
        assert baseline == pytest.approx(378 / 700)
        static = [t for m in reader.messages(["/tf_static"]) for t in m.decode().transforms]
        assert {(t.parent_frame_id, t.child_frame_id) for t in static} >= {
            ("imu", "velodyne"), ("velodyne", "cam_gray_left"), ("cam_gray_left", "cam_left"),
            ("cam_gray_left", "cam_right")}


def test_tracking_without_calibration_names_the_file(tmp_path: Path) -> None:
    root = _tiny_tracking(tmp_path / "trk", calib=False)
    with pytest.raises(IngestError, match=r"calibration file '.*calib/0000\.txt' does not exist"):
        ingest_path(root, tmp_path / "t.mcap")
    assert not (tmp_path / "t.mcap").exists()


@pytest.mark.parametrize(("line", "match"), [
    ("0 3 Car 0 0 -1.5 1 2 30 14 1.5 1.6 4 1 1.6\n", r"0000\.txt' line 2: a KITTI tracking label has 17 fields"),
    ("0 3 Car 0 0 -1.5 one 2 30 14 1.5 1.6 4 1 1.6 12 0.1\n", r"0000\.txt' line 2: .*'one'"),
    ("x 3 Car 0 0 -1.5 1 2 30 14 1.5 1.6 4 1 1.6 12 0.1\n", r"0000\.txt' line 2"),
])
def test_bad_label_line_names_file_and_line(tmp_path: Path, line: str, match: str) -> None:
    good = "0 3 Car 0 0 -1.5 1 2 30 14 1.5 1.6 4 1 1.6 12 0.1\n"
    root = _tiny_tracking(tmp_path / "trk", label=good + line)
    with pytest.raises(IngestError, match=match):
        ingest_path(root, tmp_path / "t.mcap")


def test_calibration_without_p3_names_file_and_key(tmp_path: Path) -> None:
    root = _tiny_tracking(tmp_path / "trk")
    calib = root / "training" / "calib" / "0000.txt"
    calib.write_text("\n".join(ln for ln in calib.read_text().splitlines() if not ln.startswith("P3")) + "\n")
    with pytest.raises(IngestError, match=r"0000\.txt' has no 'P3' line"):
        ingest_path(root, tmp_path / "t.mcap")
    calib.write_text("P2: 700 0 24 45 0 700 8\nP3: 700 0 24 -333 0 700 8 0 0 0 1 0\n")
    with pytest.raises(IngestError, match=r"0000\.txt' line 1: P2 has 7 values, 12 expected"):
        ingest_path(root, tmp_path / "t.mcap")


def test_missing_right_image_is_a_counted_skip(tmp_path: Path) -> None:
    root = _tiny_tracking(tmp_path / "trk")
    (root / "training" / "image_03" / "0000" / "000001.png").unlink()
    summary = ingest_path(root, tmp_path / "t.mcap")
    assert summary.frames["/cam_left/image"] == 3 and summary.frames["/cam_right/image"] == 2
    assert summary.skipped == {"/cam_right/image: missing file": 1}
    with pytest.raises(IngestError, match="--strict"):
        ingest_path(root, tmp_path / "s.mcap", strict=True)


# -- Odometry ----------------------------------------------------------------------------------
def test_real_odometry_stereo_video(real_data: Path, tmp_path: Path) -> None:
    root = real_data / ODOMETRY
    seq_dir = root / "sequences" / "02"
    assert detect_format(root) == "kitti-odometry" and detect_format(seq_dir) == "kitti-odometry"
    out = tmp_path / "02.mcap"
    summary = ingest_path(root, out, sequence="02")
    assert summary.frames["/cam_left/image"] == 20 and summary.frames["/cam_right/image"] == 20
    assert _errors(out) == []
    times = [round(float(v) * 1e9) for v in (seq_dir / "times.txt").read_text().split()[:20]]
    with RecordingReader(out) as reader:
        pairs = list(reader.stereo_frames())
        assert len(pairs) == 20
        assert [im.log_time_ns for im in reader.images("cam_right")] == times
        assert reader.images("cam_left").__next__().data == (seq_dir / "image_2" / "000000.png").read_bytes()
        calibs = reader.calibrations()
        assert (calibs["cam_left"].width, calibs["cam_left"].height) == (1241, 376)
        # P2[0,3] = 45.38225, P3[0,3] = -337.2877, fx 718.856: 0.532 m between the colour cameras
        baseline = (calibs["cam_left"].P[0, 3] - calibs["cam_right"].P[0, 3]) / calibs["cam_left"].fx
        assert baseline == pytest.approx((45.38225 + 337.2877) / 718.856, rel=1e-6)
        assert reader.recording_info().sequence == "02"


def _odometry_with_poses(real_data: Path, root: Path, frames: int = 3) -> Path:
    seq = real_data / ODOMETRY / "sequences" / "02"
    dst = root / "sequences" / "07"
    for folder in ("image_2", "image_3"):
        (dst / folder).mkdir(parents=True)
        for i in range(frames):
            os.symlink(seq / folder / f"{i:06d}.png", dst / folder / f"{i:06d}.png")
    os.symlink(seq / "calib.txt", dst / "calib.txt")
    (dst / "times.txt").write_text("".join(f"{0.1 * i:e}\n" for i in range(frames)))
    (root / "poses").mkdir()
    (root / "poses" / "07.txt").write_text("".join(f"1 0 0 0 0 1 0 0 0 0 1 {1.5 * i}\n" for i in range(frames)))
    return root


def test_odometry_poses_become_tf_below_world(real_data: Path, tmp_path: Path) -> None:
    root = _odometry_with_poses(real_data, tmp_path / "odo")
    out = tmp_path / "07.mcap"
    ingest_path(root, out)
    with RecordingReader(out) as reader:
        tf = [t for m in reader.messages(["/tf"]) for t in m.decode().transforms]
        assert [(t.parent_frame_id, t.child_frame_id) for t in tf] == [("world", "cam_gray_left")] * 3
        assert [t.translation.z for t in tf] == pytest.approx([0.0, 1.5, 3.0])
        static = [t for m in reader.messages(["/tf_static"]) for t in m.decode().transforms]
        assert all(t.child_frame_id != "cam_gray_left" for t in static)  # one parent only: world


def test_odometry_bad_times_and_poses_name_the_line(real_data: Path, tmp_path: Path) -> None:
    root = _odometry_with_poses(real_data, tmp_path / "odo")
    times = root / "sequences" / "07" / "times.txt"
    times.write_text("0.0\n0.1\nnoon\n")
    with pytest.raises(IngestError, match=r"times\.txt' line 3: 'noon' is not a time"):
        ingest_path(root, tmp_path / "o.mcap")
    times.write_text("0.0\n0.1\n0.2\n")
    (root / "poses" / "07.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(IngestError, match=r"07\.txt' line 1: a pose has 12 finite numbers"):
        ingest_path(root, tmp_path / "o.mcap")


# -- Object ------------------------------------------------------------------------------------
def _object_tree(real_data: Path, root: Path, label: str | None) -> Path:
    """The real object-format pair put into the benchmark layout (symlinks, nothing copied)."""
    demo = real_data / OBJECT / "demo"
    split = root / "training"
    for folder, name in (("image_2", "left.png"), ("image_3", "right.png")):
        (split / folder).mkdir(parents=True)
        os.symlink(demo / name, split / folder / "000000.png")
    (split / "calib").mkdir()
    os.symlink(demo / "calib.txt", split / "calib" / "000000.txt")
    (split / "velodyne").mkdir()
    os.symlink(demo / "lidar.bin", split / "velodyne" / "000000.bin")
    if label is not None:
        (split / "label_2").mkdir()
        (split / "label_2" / "000000.txt").write_text(label)
    return root


# Hand-drawn (not KITTI's): the nearest parked car on the right of the demo pair, plus a DontCare.
HAND_LABEL = ("Car 0.00 0 -1.50 820.0 170.0 1160.0 330.0 1.50 1.60 4.00 3.0 1.6 8.0 -1.57\n"
              "DontCare -1 -1 -10 10.0 170.0 40.0 200.0 -1 -1 -1 -1000 -1000 -1000 -10\n")


def test_real_object_pair(real_data: Path, tmp_path: Path) -> None:
    root = _object_tree(real_data, tmp_path / "obj", HAND_LABEL)
    assert detect_format(root) == "kitti-object"
    out = tmp_path / "obj.mcap"
    summary = ingest_path(root, out)
    assert summary.frames["/cam_left/image"] == 1 and summary.frames["/cam_right/image"] == 1
    assert summary.frames["/lidar/points"] == 1
    assert _errors(out) == []
    with RecordingReader(out) as reader:
        assert len(list(reader.stereo_frames())) == 1
        calibs = reader.calibrations()
        assert (calibs["cam_left"].width, calibs["cam_left"].height) == (1242, 375)
        baseline = (calibs["cam_left"].P[0, 3] - calibs["cam_right"].P[0, 3]) / calibs["cam_left"].fx
        assert baseline == pytest.approx((44.85728 + 339.5242) / 721.5377, rel=1e-6)
        labels = reader.attachments()[GROUND_TRUTH_ATTACHMENT].decode().splitlines()
    assert labels[0].split()[:3] == ["0", "0", "Car"] and labels[1].split()[:3] == ["0", "-1", "DontCare"]
    gt = load_ground_truth_sequence(out)
    assert len(gt.gt) == 1 and list(gt.gt[0].ids) == [0] and len(gt.ignore[0]) == 1


def test_object_frame_range_and_missing_calibration(real_data: Path, tmp_path: Path) -> None:
    root = _object_tree(real_data, tmp_path / "obj", None)
    split = root / "training"
    os.symlink(real_data / OBJECT / "demo" / "left.png", split / "image_2" / "000001.png")
    os.symlink(real_data / OBJECT / "demo" / "right.png", split / "image_3" / "000001.png")
    summary = ingest_path(root, tmp_path / "a.mcap", sequence="0-0")
    assert summary.frames["/cam_left/image"] == 1
    with pytest.raises(IngestError, match=r"frame 1 .* has no calibration file '.*calib/000001\.txt'"):
        ingest_path(root, tmp_path / "b.mcap")
    with pytest.raises(IngestError, match="frame range"):
        ingest_path(root, tmp_path / "c.mcap", sequence="first")


def test_object_bad_label_names_file_and_line(real_data: Path, tmp_path: Path) -> None:
    root = _object_tree(real_data, tmp_path / "obj", HAND_LABEL + "Car 0 0\n")
    with pytest.raises(IngestError, match=r"label_2/000000\.txt' line 3: a KITTI object label has 15 fields"):
        ingest_path(root, tmp_path / "o.mcap")


# -- a synthetic drive in the Tracking layout: ingest, mine, evaluate against the attachment --
def _synthetic_tracking(root: Path, frames: int, seed: int) -> tuple[Path, Path]:
    """A seeded synthetic street drive written as KITTI Raw, re-laid as KITTI Tracking sequence
    0007 (symlinked PNGs, calibration translated to P0..P3, label_02 from the ground truth)."""
    from fleetmine.ingest.textparse import parse_calib
    from fleetmine.samples import feed, generate
    from fleetmine.samples.writers.ground_truth import GroundTruthSink
    from fleetmine.samples.writers.kitti import KittiRawSink

    drive = generate(kind="kitti", frames=frames, seed=seed, size="small")
    raw, gt = feed(drive, [KittiRawSink(drive, root / "raw"), GroundTruthSink(drive, root / "gt")])
    split = root / "tracking" / "training"
    for folder in ("image_02", "image_03"):
        (split / folder / "0007").mkdir(parents=True)
        for i in range(frames):
            os.symlink(raw / folder / "data" / f"{i:010d}.png", split / folder / "0007" / f"{i:06d}.png")
    cam = parse_calib((raw.parent / "calib_cam_to_cam.txt").read_text(), "cam")
    (split / "calib").mkdir()
    (split / "calib" / "0007.txt").write_text("".join(
        f"P{n}: {' '.join(f'{v:e}' for v in cam.values[f'P_rect_0{n}'])}\n" for n in range(4)))
    (split / "label_02").mkdir()
    os.symlink(gt / "label_02.txt", split / "label_02" / "0007.txt")
    return split.parent, gt


@pytest.mark.slow  # ~16 s: renders, ingests and mines 8 frames
def test_synthetic_tracking_sequence_mines_and_evaluates_from_the_recording(tmp_path: Path) -> None:
    from fleetmine.mining import evaluate_tracking, mine_recording

    root, gt_dir = _synthetic_tracking(tmp_path, frames=8, seed=4)
    out = tmp_path / "0007.mcap"
    summary = ingest_path(root, out, sequence="0007")
    assert summary.frames["/cam_left/image"] == 8 and summary.frames["/cam_right/image"] == 8
    result = mine_recording(out, tmp_path / "mined")
    from_recording = evaluate_tracking(result.sidecar, out)
    from_gt_dir = evaluate_tracking(result.sidecar, gt_dir)
    assert from_recording.frames == from_gt_dir.frames == 8
    assert from_recording.gt_tracks == from_gt_dir.gt_tracks > 0
    assert from_recording.pred_tracks == from_gt_dir.pred_tracks > 0
    # the same boxes up to the synthetic world's inclusive pixel corners (+1 px in its own loader)
    assert abs(from_recording.metrics["HOTA"] - from_gt_dir.metrics["HOTA"]) < 0.1


def test_cli_commands(real_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from typer.testing import CliRunner

    from fleetmine.cli import app

    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["ingest", "kitti-tracking", str(real_data / TRACKING), "--sequence", "0016"],
                           env={"COLUMNS": "120"})
    assert result.exit_code == 0, result.output
    assert (tmp_path / "0016.mcap").is_file()  # default output: the sequence's name
    result = runner.invoke(app, ["ingest", str(real_data / ODOMETRY), "-o", str(tmp_path / "odo.mcap")],
                           env={"COLUMNS": "120"})
    assert result.exit_code == 0 and "detected format: kitti-odometry" in result.output
    result = runner.invoke(app, ["ingest", "kitti-tracking", str(real_data / TRACKING)], env={"COLUMNS": "120"})
    assert result.exit_code == 1 and "--sequence" in result.output
