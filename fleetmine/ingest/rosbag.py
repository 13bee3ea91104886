"""ROS1 bags, folders of split bags, rosbag2 folders and ROS MCAP files -> unified MCAP.

Read with ``rosbags``' ``AnyReader`` (several ROS1 bags of one recording, such as SPENCER's
``front_rgbd_*.bag`` + ``tf_odom_*.bag``, are merged by time). Topics become contract streams by
the rules of ``ros_topics`` (automatic RGB-D profile or ``--topic-map``): compressed RGB passes
through, compressedDepth is decoded to ``RawImage`` 16UC1/32FC1, ``camera_info`` becomes
``CameraCalibration`` (written when it changes and once a second), tf becomes
``FrameTransforms``. Topics of other types are listed as not converted.
"""

from __future__ import annotations

import errno
import logging
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.contract import GPS
from fleetmine.core.errors import IngestError
from fleetmine.ingest import ros_convert as rc
from fleetmine.ingest.base import Sink
from fleetmine.ingest.ros_topics import TopicMap, TopicRule, load_topic_map, rule_for

__all__ = ["RosbagSource", "bag_paths"]

log = logging.getLogger(__name__)


def _is_ros_mcap(path: Path) -> bool:
    """An .mcap file written by ROS tooling (profile ros1/ros2), not a fleetmine recording."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8 + 1 + 8 + 4 + 16)
    except OSError:
        return False
    # magic, then the Header record: opcode 0x01, u64 length, profile as u32 length + bytes
    if head[:9] != b"\x89MCAP0\r\n\x01" or len(head) < 21:
        return False
    size = struct.unpack_from("<I", head, 17)[0]
    return head[21:21 + size] in (b"ros1", b"ros2")


def bag_paths(path: Path) -> list[Path]:
    """The paths AnyReader opens for ``path`` (one bag, the bags of a folder, a rosbag2 folder)."""
    if path.is_file():
        return [path]
    if (path / "metadata.yaml").is_file():
        return [path]
    bags = sorted(path.glob("*.bag"))
    if bags:
        return bags
    mcaps = sorted(p for p in path.glob("*.mcap") if _is_ros_mcap(p))
    if mcaps:
        return mcaps
    raise IngestError(f"{str(path)!r} holds no .bag files, no rosbag2 metadata.yaml and no ROS .mcap files.")


class RosbagSource:
    """Reader of ROS1/ROS2 bags through rosbags."""

    name = "rosbag"
    description = "ROS bag (.bag, a folder of split .bag files, a rosbag2 folder with metadata.yaml, or a ROS .mcap)"

    def detect(self, path: Path) -> bool:
        if path.is_file():
            return path.suffix == ".bag" or (path.suffix == ".mcap" and _is_ros_mcap(path)) or path.suffix == ".db3"
        return (path / "metadata.yaml").is_file() or any(path.glob("*.bag")) or \
            any(_is_ros_mcap(p) for p in path.glob("*.mcap"))

    def default_sequence(self, path: Path) -> str:
        return path.stem if path.is_file() else path.resolve().name

    def ingest(self, path: Path, sink: Sink) -> None:
        _RosRun(path, sink).run()


@dataclass
class _TopicState:
    rule: TopicRule
    topic: str
    msgtype: str
    last_log_ns: int = -1
    last_calibration: CameraCalibration | None = None
    next_calibration_ns: int = 0


# What rosbags lets through from damaged bytes besides its own errors: its parsers' asserts and
# struct errors, and MemoryError when a damaged length field asks for more than the process may hold.
_BAD_BYTES = (ValueError, KeyError, EOFError, IndexError, OverflowError, AssertionError, struct.error, MemoryError)


def _reader_errors() -> tuple[type[Exception], ...]:
    """The errors of rosbags' bag readers (AnyReader passes them through from ``open``)."""
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error

    return (Ros1Error, Ros2Error)


def _types_of(connection: Any) -> dict[str, Any]:
    """The type definitions one connection carries (rosbags' AnyReader._open, per connection)."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    msgdef = connection.msgdef
    if msgdef.format == MessageDefinitionFormat.MSG:
        return dict(get_types_from_msg(msgdef.data, connection.msgtype))
    sep = "=" * 80 + "\n"
    parts = [d.split("\n", 1)[1] for d in msgdef.data.split(sep)[1:]] if msgdef.data.startswith(f"{sep}IDL: ") \
        else [msgdef.data]
    typs: dict[str, Any] = {}
    for idl in parts:
        typs.update(get_types_from_idl(idl))
    return typs


def _tolerant_reader(paths: Sequence[Path], default: Any) -> Any:
    """An ``AnyReader`` that leaves out the connections whose message definition does not parse
    (ROS 2 service events, say) instead of refusing the whole bag; they are in ``unparsable``."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, get_typestore

    class TolerantReader(AnyReader):  # type: ignore[misc]
        unparsable: list[tuple[Any, str]]

        def _open(self) -> None:
            self.unparsable = []
            for reader in self.readers:
                self.stack.enter_context(reader)
            connections = [c for r in self.readers for c in r.connections]
            if not any(c.msgdef.format != MessageDefinitionFormat.NONE for c in connections):
                self._fallback(connections)
                return
            typs: dict[str, Any] = {}
            good = []
            for conn in connections:
                if conn.msgdef.format == MessageDefinitionFormat.NONE:
                    good.append(conn)
                    continue
                try:
                    found = _types_of(conn)
                    probe = get_typestore(Stores.EMPTY)
                    probe.register({**typs, **found})
                except Exception as err:  # rosbags raises its own and plain errors on a bad definition
                    self.unparsable.append((conn, f"{type(err).__name__}: {err}".strip()))
                    continue
                typs.update(found)
                good.append(conn)
            typestore = get_typestore(Stores.EMPTY)
            typestore.register(typs)
            hashed = typestore.hash_rihs01 if self.is2 else (lambda t: typestore.generate_msgdef(t)[1])
            kept = []
            for conn in good:
                if conn.digest and conn.msgdef.format != MessageDefinitionFormat.NONE:
                    try:
                        have = hashed(conn.msgtype)
                    except Exception as err:  # a type the definitions do not complete
                        self.unparsable.append((conn, f"{type(err).__name__}: {err}"))
                        continue
                    if have != conn.digest:
                        self.unparsable.append((conn, f"type hash mismatch {have} != {conn.digest}"))
                        continue
                kept.append(conn)
            self.connections, self.typestore = kept, typestore

        def _fallback(self, connections: list[Any]) -> None:
            if self.default_typestore is None:
                raise AnyReaderError("Bag contains no type definitions.")
            typestore = get_typestore(Stores.EMPTY)
            typestore.register(self.default_typestore.fielddefs)
            self.connections, self.typestore, self.unparsable = connections, typestore, []

    return TolerantReader(list(paths), default_typestore=default)


def _open(paths: Sequence[Path]) -> Any:
    from rosbags.highlevel import AnyReaderError

    reader_errors = _reader_errors()
    from rosbags.typesys import Stores, get_typestore

    reader = _tolerant_reader(paths, get_typestore(Stores.LATEST))
    try:
        reader.open()
    except (AnyReaderError, *reader_errors, *_BAD_BYTES, OSError, TypeError) as err:
        names = ", ".join(repr(str(p)) for p in paths)
        raise IngestError(f"cannot open the bag {names}: {err} (truncated, unindexed or not a bag?)") from err
    return reader


class _RosRun:
    def __init__(self, path: Path, sink: Sink) -> None:
        self.path, self.sink = path, sink
        self.paths = bag_paths(path)
        self.topic_map: TopicMap = load_topic_map(sink.options.topic_map)
        if sink.options.topic_map is not None:
            sink.writer.add_attachment(sink.options.topic_map.name, sink.options.topic_map.read_bytes())

    def _plan(self, reader: Any) -> dict[tuple[str, str], _TopicState]:
        """State per (topic, type); connection ids repeat across the bags of a split recording."""
        states: dict[tuple[str, str], _TopicState] = {}
        for conn, err in getattr(reader, "unparsable", []):
            reason = f"{conn.topic}: message definition does not parse"
            for _ in range(max(int(conn.msgcount), 1)):
                self.sink.skip(reason, f"topic {conn.topic!r} ({conn.msgtype}) of {str(self.path)!r} is skipped with its "
                               f"{conn.msgcount} messages: its message definition does not parse ({err})")
        for conn in reader.connections:
            key = (conn.topic, conn.msgtype)
            rule = rule_for(self.topic_map, conn.topic, conn.msgtype)
            if rule is None:
                self.sink.ignore(conn.topic, conn.msgtype)
                continue
            states[key] = _TopicState(rule=rule, topic=conn.topic, msgtype=conn.msgtype)
        missing = set(self.topic_map.rules) - {c.topic for c in reader.connections}
        for topic in sorted(missing):
            log.warning("topic map %r names %r, which the bag does not have", self.topic_map.path, topic)
        if not states:
            found = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "none"
            unparsable = ", ".join(f"{c.topic} ({c.msgtype})" for c, _ in getattr(reader, "unparsable", []))
            found += f"; skipped, their definitions do not parse: {unparsable}" if unparsable else ""
            raise IngestError(f"no topic of {str(self.path)!r} has a type fleetmine converts; topics found: {found}. "
                              "Images, depth, camera_info, tf and NavSatFix are converted; map others with --topic-map.")
        return states

    def run(self) -> None:
        from rosbags.highlevel import AnyReaderError

        reader_errors = _reader_errors()
        reader = _open(self.paths)
        try:
            states = self._plan(reader)
            conns = [c for c in reader.connections if (c.topic, c.msgtype) in states]
            self.sink.start(sum(c.msgcount for c in conns) or None, "messages")
            for conn, bag_ns, raw in reader.messages(connections=conns):
                self._message(reader, conn, states[conn.topic, conn.msgtype], bag_ns, raw)
                self.sink.advance(bytes_read=len(raw))
        except (AnyReaderError, *reader_errors, *_BAD_BYTES) as err:
            raise IngestError(f"reading {str(self.path)!r} failed: {type(err).__name__}: {err} "
                              "(a truncated or corrupt bag?)") from err
        except OSError as err:
            if err.errno != errno.EINVAL:  # a real I/O error stays an OSError
                raise
            raise IngestError(f"reading {str(self.path)!r} failed: a damaged offset sends the reader outside "
                              f"the file ({err}); a truncated or corrupt bag?") from err
        finally:
            reader.close()

    def _message(self, reader: Any, conn: Any, state: _TopicState, bag_ns: int, raw: bytes) -> None:
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as err:  # rosbags raises struct/index/value errors on bad bytes
            self.sink.skip(f"{state.topic}: undecodable", f"message on {state.topic!r} at {bag_ns} ns in "
                           f"{str(self.path)!r} does not deserialise as {state.msgtype}: {err}")
            return
        try:
            self._convert(state, msg, bag_ns)
        except rc.DecodeSkip as err:
            self.sink.skip(f"{state.topic}: {err.reason}",
                           f"message on {state.topic!r} at {bag_ns} ns in {str(self.path)!r} is skipped: {err}")
        except IngestError as err:
            raise IngestError(f"{str(self.path)!r}, topic {state.topic!r} ({state.msgtype}) at {bag_ns} ns: {err}.") from err

    def _in_order(self, state: _TopicState, t_ns: int, bag_ns: int) -> bool:
        if t_ns < state.last_log_ns:
            self.sink.skip(f"{state.topic}: stamp out of order",
                           f"message on {state.topic!r} at {bag_ns} ns has header stamp {t_ns}, earlier than the "
                           f"previous {state.last_log_ns} on that topic")
            return False
        state.last_log_ns = t_ns
        return True

    def _convert(self, state: _TopicState, msg: Any, bag_ns: int) -> None:
        kind, camera, w = state.rule.kind, state.rule.camera, self.sink.writer
        if kind in ("tf", "tf_static"):
            w.write_transforms(rc.transforms_from_tf(msg, bag_ns), bag_ns, static=kind == "tf_static")
            self.sink.note_time(bag_ns)
            return
        t = rc.stamp_ns(msg, bag_ns)
        if kind == "calibration":
            self._calibration(state, rc.calibration_from_info(msg, camera), t)
            return
        if not self._in_order(state, t, bag_ns):
            return
        if kind == "gps":
            self._gps(msg, t, bag_ns)
        elif kind == "image" and state.msgtype == "sensor_msgs/msg/CompressedImage":
            w.write_protobuf(rc.topics_for("image", camera), rc.compressed_image(msg, camera, t), t, bag_ns, stream="image")
        elif kind == "depth" and state.msgtype == "sensor_msgs/msg/CompressedImage":
            w.write_protobuf(rc.topics_for("depth", camera), rc.decode_compressed_depth(msg, camera, t), t, bag_ns,
                             stream="raw")
        else:
            w.write_protobuf(rc.topics_for(kind, camera), rc.raw_image(msg, camera, t, depth=kind == "depth"), t, bag_ns,
                             stream="raw")
        self.sink.note_time(t)

    def _calibration(self, state: _TopicState, cal: CameraCalibration, t_ns: int) -> None:
        """Write when it changes or a static period has passed (camera_info comes with every frame)."""
        last = state.last_calibration
        changed = last is None or (last.width, last.height) != (cal.width, cal.height) or not (
            (last.K == cal.K).all() and (last.P == cal.P).all() and (last.R == cal.R).all()
            and last.D.shape == cal.D.shape and (last.D == cal.D).all())
        if (changed or t_ns >= state.next_calibration_ns) and t_ns >= state.last_log_ns:
            self.sink.writer.write_calibration(state.rule.camera, cal, t_ns)
            state.last_calibration, state.last_log_ns = cal, t_ns
            state.next_calibration_ns = t_ns + self.sink.options.static_period_ns
            self.sink.note_time(t_ns)

    def _gps(self, msg: Any, t_ns: int, bag_ns: int) -> None:
        from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

        fix = LocationFix(frame_id=rc.frame_id(msg, "gps"), latitude=float(msg.latitude), longitude=float(msg.longitude),
                          altitude=float(msg.altitude))
        fix.timestamp.FromNanoseconds(t_ns)
        fix.position_covariance.extend(float(v) for v in msg.position_covariance)
        fix.position_covariance_type = int(msg.position_covariance_type)  # type: ignore[assignment]  # same enum values
        self.sink.writer.write_protobuf(GPS, fix, t_ns, bag_ns)
