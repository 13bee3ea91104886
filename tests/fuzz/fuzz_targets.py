"""The readers under fuzz (registered as module ``fuzz_targets`` by conftest.py): each builds a small
valid input in code and reads a damaged copy of it the way fleetmine does."""

from __future__ import annotations

import random
from pathlib import Path

from fuzz_harness import Target


def _ingest(src: Path, out: Path) -> None:
    from fleetmine.ingest import ingest_path

    ingest_path(src, out / "out.mcap")


def _mcap_build(folder: Path) -> Path:
    from fleetmine import samples

    drive = samples.generate(kind="kitti", frames=2, seed=11, size="small")
    return samples.write_mcap(drive, folder / "drive.mcap", vehicle="fuzz")


def _mcap_read(src: Path, out: Path) -> None:
    """Everything a consumer reads: summary, metadata, calibrations, every message decoded, images
    decoded to pixels, stereo pairs, transforms."""
    from fleetmine.core import contract as c
    from fleetmine.core.mcapio import RecordingReader, decode_image

    with RecordingReader(src) as reader:
        reader.topics()
        reader.message_counts()
        reader.metadata()
        reader.recording_info()
        reader.attachments()
        reader.calibrations()
        for msg in reader.messages():
            msg.decode()
            if c.camera_of(msg.topic) is not None and msg.schema_name in ("foxglove.CompressedImage", "foxglove.RawImage"):
                decode_image(msg).to_array()
        list(reader.transforms())


def _recover(src: Path, out: Path) -> None:
    from fleetmine.core.recover import recover_mcap

    recover_mcap(src, out / "recovered.mcap")


def _ros1_build(folder: Path) -> Path:
    from rosbuild import write_spencer_ros1

    write_spencer_ros1(folder / "bags", n=3)
    return folder / "bags"


def _ros2_build(folder: Path) -> Path:
    from rosbuild import write_spencer_ros2

    write_spencer_ros2(folder / "ros2bag", n=3)
    return folder / "ros2bag"


def _image_build(kind: str) -> object:
    def build(folder: Path) -> Path:
        import cv2
        import numpy as np

        rng = np.random.default_rng(3)
        img = (rng.random((24, 32, 3)) * 255).astype(np.uint8)
        ok, data = cv2.imencode(".png" if kind == "png" else ".jpg", img)
        assert ok
        path = folder / f"frame.{kind}"
        path.write_bytes(data.tobytes())
        return path
    return build


def _image_read(kind: str) -> object:
    def read(src: Path, out: Path) -> None:
        from fleetmine.core.frames import Image

        data = src.read_bytes()
        if kind == "png":
            from fleetmine.ingest.png import png_info

            png_info(data)
        Image(camera="cam", log_time_ns=0, frame_id="cam", encoding=kind, data=data).to_array()
    return read


def _kitti_build(folder: Path) -> Path:
    from ingest_builders import write_kitti

    return write_kitti(folder / "kitti", frames=3).drive.parent


def _kitti_run(src: Path, out: Path) -> None:
    [drive] = sorted(src.glob("*_drive_*"))
    _ingest(drive, out)


def _robotcar_build(folder: Path) -> Path:
    from ingest_builders import write_robotcar

    return write_robotcar(folder / "robotcar", frames=3, size=(64, 48)).session


def _euroc_build(folder: Path) -> Path:
    from ingest_builders import write_euroc

    return write_euroc(folder / "euroc", frames=3).parent


def _text_first(files: list[Path], rng: random.Random) -> Path:
    """Trees: half the cases damage a text file (timestamps, calibration, CSV), half any file."""
    texts = [p for p in files if p.suffix in (".txt", ".csv", ".yaml", ".timestamps")]
    return rng.choice(texts if texts and rng.random() < 0.5 else files)


TARGETS: dict[str, Target] = {t.name: t for t in (
    Target(name="mcap", build=_mcap_build, run=_mcap_read),
    Target(name="mcap-recover", build=_mcap_build, run=_recover),
    Target(name="ros1-bag", build=_ros1_build, run=_ingest),
    Target(name="rosbag2", build=_ros2_build, run=_ingest, pick=_text_first),
    Target(name="png", build=_image_build("png"), run=_image_read("png")),  # type: ignore[arg-type]
    Target(name="jpeg", build=_image_build("jpeg"), run=_image_read("jpeg")),  # type: ignore[arg-type]
    Target(name="kitti", build=_kitti_build, run=_kitti_run, pick=_text_first),
    Target(name="robotcar", build=_robotcar_build, run=_ingest, pick=_text_first),
    Target(name="euroc", build=_euroc_build, run=_ingest, pick=_text_first),
)}
