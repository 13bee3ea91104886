"""EuRoC / ASL -> unified MCAP: PNG passthrough, raw calibration + stereo rectification, rig."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ingest_builders import EUROC_T0_NS, write_euroc

from fleetmine.core.check import validate
from fleetmine.core.errors import IngestError
from fleetmine.core.mcapio import RecordingReader
from fleetmine.ingest import detect_format, ingest_path


def _errors(path: Path) -> list[str]:
    return [str(p) for p in validate(path) if p.severity == "error"]


def test_synthetic_folder_round_trip(tmp_path: Path) -> None:
    mav0 = write_euroc(tmp_path / "MH_00", frames=3, missing=(1,))
    assert detect_format(mav0) == "euroc" and detect_format(mav0.parent) == "euroc"
    out = tmp_path / "e.mcap"
    summary = ingest_path(mav0.parent, out)
    assert summary.frames["/cam_left/image"] == 2 and summary.frames["/cam_right/image"] == 2
    assert summary.skipped == {"/cam_left/image: missing file": 1, "/cam_right/image: missing file": 1}
    assert "imu0" in summary.ignored
    assert _errors(out) == []
    with RecordingReader(out) as reader:
        assert reader.recording_info().sequence == "MH_00"
        assert [im.log_time_ns for im in reader.images("cam_left")] == [EUROC_T0_NS, EUROC_T0_NS + 100_000_000]
        rig = reader.stereo_rig()
        assert rig.baseline == pytest.approx(0.11, rel=1e-6)
        assert rig.left.D.tolist() == pytest.approx([-0.28, 0.07, 0.0002, 0.00002, 0.0])
        np.testing.assert_allclose(rig.left.K, [[40, 0, 20], [0, 40, 15], [0, 0, 1]])
        static = {(t.parent, t.child): t for t in reader.transforms(static=True)}
        np.testing.assert_allclose(static[("body", "cam_right")].translation, [0.11, 0, 0])
        assert ("body", "imu0") in static


def test_bad_sensor_yaml_and_csv(tmp_path: Path) -> None:
    mav0 = write_euroc(tmp_path / "a", frames=2)
    yaml = mav0 / "cam1" / "sensor.yaml"
    yaml.write_text(yaml.read_text().replace("intrinsics: [40.0, 40.0,", "intrinsics: [40.0,"))
    with pytest.raises(IngestError, match=r"cam1/sensor.yaml': intrinsics must be 4 numbers"):
        ingest_path(mav0, tmp_path / "a.mcap")
    yaml.write_text("T_BS: [1, 2\nresolution: ]]")
    with pytest.raises(IngestError, match=r"sensor.yaml' line \d+ is not valid YAML"):
        ingest_path(mav0, tmp_path / "a.mcap")
    mav0 = write_euroc(tmp_path / "b", frames=2)
    csv = mav0 / "cam0" / "data.csv"
    csv.write_text(csv.read_text() + "1403715273x62142976,x.png\n")
    with pytest.raises(IngestError, match=r"cam0/data.csv' line 4: timestamp"):
        ingest_path(mav0, tmp_path / "b.mcap")
    assert not any(p.suffix == ".mcap" for p in tmp_path.iterdir())


def test_image_size_must_match_sensor_yaml(tmp_path: Path) -> None:
    mav0 = write_euroc(tmp_path / "a", frames=1)
    yaml = mav0 / "cam0" / "sensor.yaml"
    yaml.write_text(yaml.read_text().replace("resolution: [40, 30]", "resolution: [752, 480]"))
    with pytest.raises(IngestError, match=r"is 40x30 but the calibration in .*cam0/sensor.yaml' says 752x480"):
        ingest_path(mav0, tmp_path / "a.mcap")


@pytest.mark.realdata
def test_real_euroc_mh01_stereo(real_data: Path, tmp_path: Path) -> None:
    src = real_data / "euroc_mh01_stereo"
    out = tmp_path / "mh01.mcap"
    summary = ingest_path(src, out)
    assert summary.frames["/cam_left/image"] == 40 and summary.frames["/cam_right/image"] == 40
    assert summary.skipped == {}
    assert _errors(out) == []
    first = int((src / "mav0" / "cam0" / "data.csv").read_text().splitlines()[1].split(",")[0])
    with RecordingReader(out) as reader:
        frames = list(reader.stereo_frames())
        assert len(frames) == 40 and frames[0].log_time_ns == first == 1403715273262142976
        assert frames[0].left.data == (src / "mav0" / "cam0" / "data" / f"{first}.png").read_bytes()
        rig = reader.stereo_rig()
        assert rig.baseline == pytest.approx(0.110, abs=0.002)  # the VI-Sensor's 11 cm
        assert rig.left.K[0, 0] == pytest.approx(458.654) and (rig.left.width, rig.left.height) == (752, 480)
        assert set(reader.attachments()) == {"cam0/sensor.yaml", "cam1/sensor.yaml"}
