"""One odd topic does not sink a bag: a topic whose message definition does not parse (ROS 2
service events, in rosbag2's own test bag) is skipped, counted and named; the rest is converted."""

from __future__ import annotations

from pathlib import Path

import pytest
from rosbuild import write_spencer_ros2

from fleetmine.core.errors import IngestError
from fleetmine.ingest import ingest_path

EVENTS = "rosbag2_mcap/rosbag2_tests/resources/mcap/bag_with_topics_and_service_events"
SERVICE_TOPICS = ("/test_service1/_service_event", "/test_service2/_service_event")


def _merge(sources: list[Path], dst: Path) -> Path:
    """One ROS 2 MCAP holding every schema, channel and message of ``sources`` (log-time order)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(dst, "wb") as fout:
        w = Writer(fout)
        w.start(profile="ros2", library="fleetmine-tests")
        for src in sources:
            schemas: dict[int, int] = {}
            channels: dict[int, int] = {}
            with open(src, "rb") as fin:
                for schema, channel, msg in make_reader(fin).iter_messages():
                    if schema is not None and schema.id not in schemas:
                        schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                    if channel.id not in channels:
                        channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                                  schemas.get(channel.schema_id, 0), dict(channel.metadata))
                    w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    return dst


@pytest.mark.realdata
def test_service_event_topics_are_skipped_and_the_rest_converted(real_data: Path, tmp_path: Path) -> None:
    events = real_data / EVENTS / "bag_with_topics_and_service_events.mcap"
    rgbd = write_spencer_ros2(tmp_path / "ros2bag", n=3)
    [rgbd_mcap] = sorted(rgbd.paths[0].glob("*.mcap"))
    bag = _merge([events, rgbd_mcap], tmp_path / "mixed.mcap")
    summary = ingest_path(bag, tmp_path / "out.mcap", format="rosbag")
    assert summary.frames["/rgbd_front/image"] == 3 and summary.frames["/rgbd_front/depth"] == 3
    assert {k: v for k, v in summary.skipped.items() if "definition" in k} == {
        f"{t}: message definition does not parse": 4 for t in SERVICE_TOPICS}
    assert set(summary.ignored) >= {"/test_topic1", "/test_topic2"}  # parsed, but not a contract stream
    with pytest.raises(IngestError, match="--strict turns skips into errors"):
        ingest_path(bag, tmp_path / "strict.mcap", format="rosbag", strict=True)
    assert not (tmp_path / "strict.mcap").exists()


@pytest.mark.realdata
def test_the_real_bag_opens_and_names_what_it_skipped(real_data: Path, tmp_path: Path) -> None:
    with pytest.raises(IngestError) as err:
        ingest_path(real_data / EVENTS, tmp_path / "e.mcap", format="rosbag")
    text = str(err.value)
    assert "cannot open the bag" not in text and "/test_topic1 (test_msgs/msg/Strings)" in text
    assert all(t in text for t in SERVICE_TOPICS) and "definitions do not parse" in text
    assert not (tmp_path / "e.mcap").exists()
