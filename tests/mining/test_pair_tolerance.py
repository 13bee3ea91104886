"""Mining pairs stereo images that keep their own times (the right camera 3 ms after the left)."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleetmine.core.errors import MiningError
from fleetmine.core.mcapio import RecordingReader, RecordingWriter
from fleetmine.mining import mine_recording

SHIFT_NS = 3_000_000


@pytest.fixture(scope="module")
def shifted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4-frame synthetic drive (seed 21) whose right images are 3 ms later than the left ones."""
    from fleetmine.samples import McapSink, feed, generate

    root = tmp_path_factory.mktemp("shifted")
    drive = generate(kind="kitti", frames=4, seed=21, size="small")
    feed(drive, [McapSink(drive, root / "equal.mcap")])
    out = root / "shifted.mcap"
    with RecordingReader(root / "equal.mcap") as reader, RecordingWriter(out, recording=reader.recording_info()) as w:
        for m in reader.messages():
            t = m.log_time_ns + (SHIFT_NS if m.topic == "/cam_right/image" else 0)
            stream = "image" if m.topic.endswith("/image") else "small"
            w.write_bytes(m.topic, m.schema_name, m.data, t, encoding="json" if m.schema_name.startswith("fleetmine.")
                          else "protobuf", stream=stream)
    return out


def test_frames_pair_within_the_default_tolerance(shifted: Path, tmp_path: Path) -> None:
    with RecordingReader(shifted) as reader:
        assert [f.right.log_time_ns - f.left.log_time_ns for f in reader.stereo_frames()] == [SHIFT_NS] * 4
    result = mine_recording(shifted, tmp_path)
    assert result.statistics.frames == 4
    assert result.sensors is not None and result.sensors.pair_tolerance_ns is None


def test_a_tolerance_below_the_offset_pairs_nothing(shifted: Path, tmp_path: Path) -> None:
    with pytest.raises(MiningError):
        mine_recording(shifted, tmp_path, pair_tolerance_ns=SHIFT_NS - 1)
