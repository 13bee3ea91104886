"""Oxford RobotCar stereo -> unified MCAP: Bayer passthrough, GBRG demosaicing, SDK models, gaps."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from ingest_builders import mosaic_gbrg, smooth_rgb, write_robotcar

from fleetmine.core.check import validate
from fleetmine.core.errors import IngestError
from fleetmine.core.mcapio import RecordingReader
from fleetmine.ingest import IngestOptions, detect_format, ingest_path

SMALL = (64, 48)


def _models(real: Path) -> Path:
    return real / "robotcar_sdk_models" / "sdk"


def test_bayer_frames_round_trip_losslessly(tmp_path: Path) -> None:
    tree = write_robotcar(tmp_path, frames=3, size=(1280, 960), folders=("left", "right"))
    assert detect_format(tree.session) == "robotcar"
    out = tmp_path / "rc.mcap"
    summary = ingest_path(tree.session, out, vehicle="robotcar")
    assert summary.frames["/cam_left/image"] == 3 and summary.frames["/cam_right/image"] == 3
    assert [p for p in validate(out) if p.severity == "error"] == []
    with RecordingReader(out) as reader:
        images = list(reader.images("cam_left"))
        assert [im.log_time_ns for im in images] == tree.times_ns
        assert images[0].encoding == "bayer_gbrg8" and (images[0].width, images[0].height) == (1280, 960)
        np.testing.assert_array_equal(images[1].to_array(), mosaic_gbrg(tree.truth["left"][1]))
        rig = reader.stereo_rig()  # built-in SDK models: wide pair, 0.239983 m
        assert rig.baseline == pytest.approx(0.239983) and rig.left.fx == pytest.approx(983.044006)
        assert len(list(reader.stereo_frames())) == 3
        assert "approximate" in reader.metadata()["fleetmine.ingest"]["calibration"]


def test_debayer_uses_gbrg_not_gb(tmp_path: Path) -> None:
    tree = write_robotcar(tmp_path, frames=1, size=SMALL, folders=("left",))
    out = tmp_path / "rc.mcap"
    ingest_path(tree.session, out, options=IngestOptions(debayer=True, models=None))
    with RecordingReader(out) as reader:
        image = next(reader.images("cam_left"))
    assert image.encoding == "rgb8"
    truth = tree.truth["left"][0].astype(int)
    inner = (slice(2, -2), slice(2, -2))
    error = np.abs(image.to_array().astype(int) - truth)[inner].mean()
    wrong = cv2.cvtColor(mosaic_gbrg(tree.truth["left"][0]), cv2.COLOR_BayerGB2RGB).astype(int)
    assert error < 6 < np.abs(wrong - truth)[inner].mean()


def test_missing_chunks_are_counted_and_strict_fails(tmp_path: Path) -> None:
    tree = write_robotcar(tmp_path, frames=4, size=SMALL, missing=(("left", 1), ("right", 1), ("centre", 1), ("left", 3)))
    out = tmp_path / "rc.mcap"
    summary = ingest_path(tree.session, out)
    assert summary.skipped == {"/cam_left/image: chunk not downloaded": 2, "/cam_right/image: chunk not downloaded": 1,
                               "/cam_centre/image: chunk not downloaded": 1}
    assert summary.frames["/cam_centre/image"] == 3
    with RecordingReader(out) as reader:
        assert [im.log_time_ns for im in reader.images("cam_right")] == [tree.times_ns[i] for i in (0, 2, 3)]
    with pytest.raises(IngestError, match=r"line 2, chunk 1\) is listed but not present"):
        ingest_path(tree.session, tmp_path / "s.mcap", strict=True)
    assert not (tmp_path / "s.mcap").exists()


def test_bad_timestamps_and_non_bayer_images(tmp_path: Path) -> None:
    tree = write_robotcar(tmp_path / "a", frames=2, size=SMALL, folders=("left",))
    ts = tree.session / "stereo.timestamps"
    ts.write_text(ts.read_text() + "14183817980x6682 1\n")
    with pytest.raises(IngestError, match=r"stereo.timestamps' line 3: timestamp"):
        ingest_path(tree.session, tmp_path / "a.mcap")
    tree = write_robotcar(tmp_path / "b", frames=1, size=SMALL, folders=("left",))
    png = next((tree.session / "stereo" / "left").glob("*.png"))
    ok, buf = cv2.imencode(".png", smooth_rgb(*SMALL))
    png.write_bytes(buf.tobytes())
    with pytest.raises(IngestError, match="single-channel 8-bit Bayer"):
        ingest_path(tree.session, tmp_path / "b.mcap")
    assert not (tmp_path / "b.mcap").exists()


@pytest.mark.realdata
def test_real_sdk_models_and_extrinsics(real_data: Path, tmp_path: Path) -> None:
    tree = write_robotcar(tmp_path, frames=2, size=(1280, 960))
    out = tmp_path / "rc.mcap"
    ingest_path(tree.session, out, options=IngestOptions(models=_models(real_data)))
    assert [p for p in validate(out) if p.severity == "error"] == []
    with RecordingReader(out) as reader:
        calibs = reader.calibrations()
        assert calibs["cam_centre"].fx == pytest.approx(964.828979) and calibs["cam_centre"].cy == pytest.approx(484.407990)
        assert reader.stereo_rig().baseline == pytest.approx(0.239983)
        static = {(t.parent, t.child): t for t in reader.transforms(static=True)}
        np.testing.assert_allclose(static[("stereo", "mono_left")].translation, [-0.0905, 1.6375, 0.2803])
        np.testing.assert_allclose(static[("stereo", "cam_right")].translation, [0, 0.239983, 0])
        # G_camera_image: image z (optical axis) -> vehicle x (forward)
        rot = static[("stereo", "cam_left")].matrix()[:3, :3]
        np.testing.assert_allclose(rot @ [0, 0, 1], [1, 0, 0], atol=1e-6)
        assert {"models/stereo_wide_left.txt", "extrinsics/mono_left.txt"} <= set(reader.attachments())


def test_model_not_fitting_the_images_is_an_error(tmp_path: Path, real_data: Path) -> None:
    tree = write_robotcar(tmp_path, frames=1, size=SMALL, folders=("left",))
    with pytest.raises(IngestError, match=r"principal point .* outside the 64x48 images"):
        ingest_path(tree.session, tmp_path / "rc.mcap", options=IngestOptions(models=_models(real_data)))
