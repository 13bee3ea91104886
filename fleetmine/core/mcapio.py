"""Writing and reading unified-contract MCAP files (DESIGN.md 2.1).

``RecordingWriter`` applies the chunking policy: compressed images (PNG/JPEG) go into their own
uncompressed chunks, raw pixel data and point clouds into zstd chunks of their own, and all small
messages (calibration, tf, gps, annotations) into zstd chunks; chunks of different streams may
overlap in time, which every MCAP reader handles. The file is written under a temporary name in
the target directory and renamed only when complete; an exception (Ctrl-C included) removes it.
``write_image_file`` puts an image file in without copying it in Python (``core.mcapchunks``,
which also guards the private mcap fields this relies on).

``RecordingReader`` yields typed frames for a half-open time window and a subset of topics using
the MCAP chunk index, so a window or topic subset does not decompress the whole file. Every
sensor keeps its own log time; stereo and RGB-D frames are paired within a tolerance
(``core.pairing``).
"""

from __future__ import annotations

import json
import logging
import os
import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt

from fleetmine import __version__
from fleetmine.core import contract as c
from fleetmine.core.camera import CameraCalibration, StereoRig
from fleetmine.core.errors import ContractError
from fleetmine.core.frames import Image, RGBDFrame, StereoFrame
from fleetmine.core.geometry import Transform
from fleetmine.core.mcapchunks import FileChunks, McapInternals, compressed_image_head
from fleetmine.core.mcapindex import indexed_log_times
from fleetmine.core.pairing import PairingCounts, default_tolerance_ns, pair_in_window, widened
from fleetmine.core.time import TimeWindow

__all__ = ["McapMessage", "RecordingInfo", "RecordingReader", "RecordingWriter", "decode_image"]

log = logging.getLogger(__name__)

_MIB = 1024 * 1024


@dataclass(frozen=True, kw_only=True)
class RecordingInfo:
    """The ``fleetmine.recording`` metadata record of a unified MCAP."""

    source_format: str
    source_path: str
    vehicle: str = "unknown"
    sequence: str = ""
    tool_version: str = __version__
    timezone: str = "UTC: source times without zone were read as UTC"

    def to_metadata(self) -> dict[str, str]:
        return {f.name: str(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_metadata(cls, data: Mapping[str, str]) -> RecordingInfo:
        names = {f.name for f in fields(cls)}
        missing = {"source_format", "source_path"} - set(data)
        if missing:
            raise ContractError(f"metadata {c.RECORDING_METADATA!r} lacks {sorted(missing)}")
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass
class _Stream:
    compression: str  # "zstd", "lz4" or ""
    flush_bytes: int
    pending: list[tuple[int, int, bytes, int]]
    size: int = 0


class RecordingWriter:
    """Context-managed writer of one unified MCAP file.

    Args:
        path: the final file name; refused if it exists unless ``overwrite``.
        recording: metadata written as ``fleetmine.recording`` (optional for sidecars).
        chunk_size: target bytes per image chunk (small-message chunks flush at 1 MiB).
    """

    def __init__(self, path: str | os.PathLike[str], *, recording: RecordingInfo | None = None,
                 overwrite: bool = False, chunk_size: int = 4 * _MIB, profile: str = "") -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{str(self.path)!r} exists; refusing to overwrite it")
        self.path.parent.mkdir(parents=True, exist_ok=True)  # like `mine -o DIR`: `ingest -o new/dir/x.mcap` works
        self._tmp = self.path.with_name(f".{self.path.name}.partial-{os.getpid()}")
        self._fh: BinaryIO = open(self._tmp, "wb")  # noqa: SIM115 - closed in close()/abort()
        self._writer = Writer(self._fh, chunk_size=1 << 40, compression=CompressionType.ZSTD)
        try:
            self._internals = McapInternals(self._writer)
        except ContractError:
            self._fh.close()
            self._tmp.unlink(missing_ok=True)
            raise
        self._compression_types = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
        self._writer.start(profile=profile, library=f"fleetmine {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._channel_schema: dict[str, str] = {}
        self._streams = {
            "small": _Stream("zstd", _MIB, []),
            "image": _Stream("", chunk_size, []),
            "raw": _Stream("zstd", chunk_size, []),
        }
        self._closed = False
        self._files: FileChunks | None = None  # image files passed through (write_image_file), made on first use
        self.message_counts: dict[str, int] = defaultdict(int)
        self.bytes_written_payload = 0
        if recording is not None:
            self.add_metadata(c.RECORDING_METADATA, recording.to_metadata())

    # -- context management -------------------------------------------------------------------
    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> Path:
        """Flush all streams, write the summary, and rename the file to its final name."""
        if self._closed:
            return self.path
        if self._files is not None:
            try:
                self._files.close()
            except BaseException:
                self.abort()
                raise
        for name in self._streams:
            self._flush_stream(name)
        self._writer.finish()
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
        os.replace(self._tmp, self.path)
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Drop the partial file; the final path is never created."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._files is not None:
                self._files.abort()
        finally:
            self._close_and_unlink()

    def _close_and_unlink(self) -> None:
        try:
            self._fh.close()
        finally:
            self._tmp.unlink(missing_ok=True)

    # -- registration -------------------------------------------------------------------------
    def _channel(self, topic: str, schema_name: str, encoding: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            if self._channel_schema[topic] != schema_name:
                raise ContractError(
                    f"topic {topic!r} already carries {self._channel_schema[topic]!r}, not {schema_name!r}")
            return cid
        sid = self._schemas.get(schema_name)
        if sid is None:
            if encoding == "protobuf":
                data = c.protobuf_schema_bytes(schema_name)
                sid = self._writer.register_schema(schema_name, "protobuf", data)
            else:
                sid = self._writer.register_schema(schema_name, "jsonschema", c.json_schema_bytes(schema_name))
            self._schemas[schema_name] = sid
        cid = self._writer.register_channel(topic, encoding, sid)
        self._channels[topic] = cid
        self._channel_schema[topic] = schema_name
        return cid

    # -- raw message paths --------------------------------------------------------------------
    def write_bytes(self, topic: str, schema_name: str, data: bytes, log_time_ns: int,
                    publish_time_ns: int | None = None, *, encoding: str = "protobuf", stream: str = "small") -> None:
        """Write an already serialised message (``encoding`` protobuf or json) to ``topic``."""
        if self._closed:
            raise ContractError(f"writer for {str(self.path)!r} is closed")
        cid = self._channel(topic, schema_name, encoding)
        s = self._streams[stream]
        s.pending.append((cid, int(log_time_ns), data, int(log_time_ns if publish_time_ns is None else publish_time_ns)))
        s.size += len(data)
        self.message_counts[topic] += 1
        self.bytes_written_payload += len(data)
        if s.size >= s.flush_bytes:
            if stream != "small":  # calibration and poses go ahead of the bulk: a cut file keeps them
                self._flush_stream("small")
            self._flush_stream(stream)

    def _flush_stream(self, name: str) -> None:
        s = self._streams[name]
        if not s.pending:
            return
        self._wait_files()
        # mcap's Writer has one compression setting; switch it per stream before the chunk closes.
        self._internals.set_compression(self._compression_types[s.compression])
        for cid, log_time, data, publish_time in s.pending:
            self._writer.add_message(cid, log_time, data, publish_time)
        self._writer.flush()
        s.pending.clear()
        s.size = 0

    def write_protobuf(self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None,
                       *, stream: str = "small") -> None:
        """Write a Foxglove protobuf message; its schema is named by the message's full name."""
        self.write_bytes(topic, msg.DESCRIPTOR.full_name, msg.SerializeToString(), log_time_ns,
                         publish_time_ns, stream=stream)

    def write_json(self, topic: str, schema_name: str, obj: Mapping[str, Any], log_time_ns: int) -> None:
        """Write a ``fleetmine.*`` JSON message (schema from fleetmine.core.contract)."""
        data = json.dumps(obj, separators=(",", ":")).encode()
        self.write_bytes(topic, schema_name, data, log_time_ns, encoding="json")

    # -- typed paths --------------------------------------------------------------------------
    def write_image(self, image: Image, *, depth: bool = False) -> None:
        """Write to ``/<camera>/image`` (or ``/<camera>/depth``): CompressedImage passthrough or RawImage."""
        topic = (c.depth_topic if depth else c.image_topic)(image.camera)
        if image.compressed:
            from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

            msg = CompressedImage(frame_id=image.frame_id, data=image.data, format=image.encoding)
            msg.timestamp.FromNanoseconds(image.log_time_ns)
            self.write_protobuf(topic, msg, image.log_time_ns, stream="image")
            return
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

        msg = RawImage(frame_id=image.frame_id, width=image.width, height=image.height,
                       encoding=image.encoding, step=image.step, data=image.data)
        msg.timestamp.FromNanoseconds(image.log_time_ns)
        self.write_protobuf(topic, msg, image.log_time_ns, stream="raw")

    def write_depth(self, image: Image) -> None:
        """Write a depth image (RawImage 16UC1 mm or 32FC1 m) to ``/<camera>/depth``."""
        if image.encoding not in ("16UC1", "32FC1"):
            raise ContractError(f"depth of {image.camera!r} must be 16UC1 or 32FC1, not {image.encoding!r}")
        self.write_image(image, depth=True)

    def write_calibration(self, camera: str, calibration: CameraCalibration, log_time_ns: int) -> None:
        self.write_protobuf(c.calibration_topic(camera), calibration.to_foxglove(log_time_ns), log_time_ns)

    def write_transforms(self, transforms: Iterable[Transform], log_time_ns: int, *, static: bool = False) -> None:
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

        msg = FrameTransforms()
        for t in transforms:
            msg.transforms.append(t.to_foxglove())
        self.write_protobuf(c.TF_STATIC if static else c.TF, msg, log_time_ns)

    def write_location(self, *, latitude: float, longitude: float, altitude: float, log_time_ns: int,
                       frame_id: str = "gps", position_covariance: Iterable[float] | None = None) -> None:
        from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix

        msg = LocationFix(frame_id=frame_id, latitude=latitude, longitude=longitude, altitude=altitude)
        msg.timestamp.FromNanoseconds(log_time_ns)
        if position_covariance is not None:
            msg.position_covariance.extend(list(position_covariance))
            msg.position_covariance_type = LocationFix.PositionCovarianceType.DIAGONAL_KNOWN
        self.write_protobuf(c.GPS, msg, log_time_ns)

    def write_pointcloud(self, data: bytes | npt.NDArray[np.float32], log_time_ns: int, *,
                         frame_id: str = "velodyne") -> None:
        """Write x, y, z, intensity float32 points (stride 16 bytes; KITTI .bin bytes pass through)."""
        from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
        from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

        raw = data if isinstance(data, bytes | bytearray | memoryview) else np.ascontiguousarray(data, "<f4").tobytes()
        if len(raw) % 16:
            raise ContractError(f"point cloud at {log_time_ns} has {len(raw)} bytes, not a multiple of 16")
        msg = PointCloud(frame_id=frame_id, point_stride=16, data=bytes(raw))
        msg.timestamp.FromNanoseconds(log_time_ns)
        msg.pose.orientation.w = 1.0
        for i, name in enumerate(("x", "y", "z", "intensity")):
            msg.fields.append(PackedElementField(name=name, offset=4 * i, type=PackedElementField.FLOAT32))
        self.write_protobuf(c.LIDAR, msg, log_time_ns, stream="raw")

    def write_image_file(self, *, camera: str, fd: int, size: int, path: str, fmt: str, log_time_ns: int,
                         publish_time_ns: int | None = None) -> None:
        """Queue ``size`` bytes of the open file ``fd`` (``path``, for messages) as a CompressedImage
        (``format`` = ``fmt``) on ``/<camera>/image``, without copying them in Python: the same
        message ``write_image`` writes for those bytes. The writer takes over ``fd`` and closes it
        once the bytes are written (or on error)."""
        topic = c.image_topic(camera)
        try:
            if self._closed:
                raise ContractError(f"writer for {str(self.path)!r} is closed")
            cid = self._channel(topic, "foxglove.CompressedImage", "protobuf")
            if self._files is None:
                self._files = FileChunks(self._fh, self._internals, self._streams["image"].flush_bytes)
        except BaseException:
            os.close(fd)
            raise
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        head, message_bytes = compressed_image_head(cid, frame_id=camera, fmt=fmt, log_time_ns=log_time_ns,
                                                    publish_time_ns=publish, size=size)
        self.message_counts[topic] += 1
        self.bytes_written_payload += message_bytes
        self._files.add(channel_id=cid, log_time_ns=log_time_ns, head=head, fd=fd, size=size, path=path)

    def _wait_files(self) -> None:
        """Anything else that writes to the file first waits for the image chunk in flight."""
        if self._files is not None:
            self._files.wait()

    def add_attachment(self, name: str, data: bytes, *, media_type: str = "text/plain", log_time_ns: int = 0) -> None:
        self._wait_files()
        self._writer.add_attachment(create_time=log_time_ns, log_time=log_time_ns, name=name,
                                    media_type=media_type, data=data)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._wait_files()
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})


@dataclass(frozen=True, slots=True, kw_only=True)
class McapMessage:
    """One message as stored: topic, schema name, times and serialised bytes."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes

    def decode(self) -> Any:
        """The decoded message: a protobuf object for Foxglove schemas, a dict for JSON ones."""
        if self.schema_name.startswith("fleetmine."):
            return json.loads(self.data)
        try:
            cls = c.protobuf_class(self.schema_name)
        except KeyError as err:
            raise ContractError(f"{self.topic!r} carries {self.schema_name!r}, which fleetmine cannot decode") from err
        msg = cls()
        try:
            msg.ParseFromString(self.data)
        except Exception as err:  # protobuf raises DecodeError and friends
            raise ContractError(f"message on {self.topic!r} at {self.log_time_ns} does not parse as {self.schema_name}") from err
        return msg


def decode_image(message: McapMessage) -> Image:
    """An ``Image`` from a CompressedImage or RawImage message on ``/<camera>/image|depth``."""
    camera = c.camera_of(message.topic) or message.topic.strip("/").replace("/", "_")
    msg = message.decode()
    if message.schema_name == "foxglove.CompressedImage":
        return Image(camera=camera, log_time_ns=message.log_time_ns, frame_id=msg.frame_id,
                     encoding=msg.format, data=msg.data)
    if message.schema_name == "foxglove.RawImage":
        return Image(camera=camera, log_time_ns=message.log_time_ns, frame_id=msg.frame_id, encoding=msg.encoding,
                     data=msg.data, width=msg.width, height=msg.height, step=msg.step)
    raise ContractError(f"{message.topic!r} carries {message.schema_name!r}, not an image schema")


class RecordingReader:
    """Context-managed reader of a unified MCAP; seeks with the chunk index where the file has one."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        self.path = Path(path)
        self._fh = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        try:
            self._reader = make_reader(self._fh)
            self._summary = self._reader.get_summary()
        except (McapError, ValueError, EOFError, OSError, KeyError, IndexError, OverflowError, struct.error,
                MemoryError) as err:  # MemoryError: a damaged length field asks for more than the process may hold
            self._fh.close()
            raise ContractError(f"{str(self.path)!r} is not a readable MCAP file: {err}") from err
        self.last_pairing: PairingCounts | None = None  # what the last stereo/RGB-D frame stream paired

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._fh.close()

    @property
    def summary(self):
        """The MCAP summary (None for a file without one)."""
        return self._summary

    def topics(self) -> dict[str, str]:
        """topic -> schema name, from the summary."""
        if self._summary is None:
            return {}
        schemas = self._summary.schemas
        return {ch.topic: (schemas[ch.schema_id].name if ch.schema_id in schemas else "")
                for ch in self._summary.channels.values()}

    def message_counts(self) -> dict[str, int]:
        if self._summary is None or self._summary.statistics is None:
            return {}
        counts = self._summary.statistics.channel_message_counts
        return {ch.topic: counts.get(cid, 0) for cid, ch in self._summary.channels.items()}

    def time_range(self) -> tuple[int, int]:
        """(first log time, last log time) in ns from the statistics record."""
        stats = None if self._summary is None else self._summary.statistics
        if stats is None:
            raise ContractError(f"{str(self.path)!r} has no statistics record")
        return stats.message_start_time, stats.message_end_time

    def cameras(self) -> list[str]:
        """Cameras with an ``/<camera>/image`` topic, sorted."""
        return sorted({cam for t in self.topics() if t.endswith("/image") and (cam := c.camera_of(t))})

    def _damaged(self, err: Exception, what: str) -> ContractError:
        """The ContractError for any exception mcap raised on bad bytes while reading ``what``."""
        return ContractError(f"{str(self.path)!r} is damaged: reading its {what} failed with "
                             f"{type(err).__name__}: {err}")

    def metadata(self) -> dict[str, dict[str, str]]:
        try:
            return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        except Exception as err:  # mcap raises many kinds (struct, zstd, overflow...) on bad bytes
            raise self._damaged(err, "metadata") from err

    def recording_info(self) -> RecordingInfo | None:
        meta = self.metadata().get(c.RECORDING_METADATA)
        return None if meta is None else RecordingInfo.from_metadata(meta)

    def attachments(self) -> dict[str, bytes]:
        try:
            return {a.name: bytes(a.data) for a in self._reader.iter_attachments()}
        except Exception as err:  # as in metadata()
            raise self._damaged(err, "attachments") from err

    # -- messages -----------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None, window: TimeWindow | None = None) -> Iterator[McapMessage]:
        """Messages in log-time order, restricted to ``topics`` and the half-open ``window``."""
        window = window or TimeWindow()
        topic_list = None if topics is None else list(topics)
        found = self._reader.iter_messages(topics=topic_list, starting_at=window.start_ns,
                                           ending_before=window.stop_ns, log_time_order=True)
        while True:
            try:  # only the reading is guarded: the consumer's exceptions never pass through here
                schema, channel, message = next(found)
            except StopIteration:
                return
            except Exception as err:  # as in metadata()
                raise self._damaged(err, "messages") from err
            yield McapMessage(topic=channel.topic, schema_name=schema.name if schema else "",
                              log_time_ns=message.log_time, publish_time_ns=message.publish_time, data=message.data)

    def images(self, camera: str, window: TimeWindow | None = None, *, depth: bool = False) -> Iterator[Image]:
        topic = (c.depth_topic if depth else c.image_topic)(camera)
        for message in self.messages([topic], window):
            yield decode_image(message)

    def calibrations(self) -> dict[str, CameraCalibration]:
        """The first calibration of each camera (calibrations are constant within a recording)."""
        topics = [t for t in self.topics() if t.endswith("/calibration")]
        found: dict[str, CameraCalibration] = {}
        for topic in topics:
            for message in self.messages([topic]):
                found[c.camera_of(topic) or topic] = CameraCalibration.from_foxglove(message.decode())
                break
        return found

    def calibration(self, camera: str) -> CameraCalibration:
        calibs = self.calibrations()
        if camera not in calibs:
            raise ContractError(f"{str(self.path)!r} has no {c.calibration_topic(camera)!r} message")
        return calibs[camera]

    def stereo_rig(self, left: str = "cam_left", right: str = "cam_right") -> StereoRig:
        return StereoRig(left=self.calibration(left), right=self.calibration(right))

    # -- per-topic times and paired frames ----------------------------------------------------
    def log_times(self, topic: str, window: TimeWindow | None = None) -> list[int]:
        """The sorted log times (ns) of ``topic`` in ``window``, from the message indexes when the
        file has them (no message data is read), else by reading the topic's messages."""
        window = window or TimeWindow()
        indexed = indexed_log_times(self._fh, self._summary, topic)
        times = indexed if indexed is not None else [m.log_time_ns for m in self.messages([topic])]
        return sorted(t for t in times if t in window)

    def pairing_tolerance_ns(self, topic: str, window: TimeWindow | None = None) -> int:
        """The default pairing tolerance for frames whose reference images are on ``topic``: half
        its frame period (median interval of its log times in ``window``)."""
        return default_tolerance_ns(self.log_times(topic, window))

    def _pairs(self, topic_a: str, topic_b: str, window: TimeWindow | None,
               tolerance_ns: int | None) -> Iterator[tuple[Image, Image]]:
        """(image on topic_a in ``window``, nearest image on topic_b within the tolerance, which may lie
        just outside the window: ``core.pairing.pair_in_window``); unpaired ones are left out and
        counted in ``last_pairing``."""
        window = window or TimeWindow()
        tol = self.pairing_tolerance_ns(topic_a, window) if tolerance_ns is None else int(tolerance_ns)
        read = self.messages([topic_a, topic_b], widened(window, tol))
        messages = ((m.log_time_ns, m.topic == topic_a, m) for m in read)
        counts = PairingCounts()
        for a, b in pair_in_window(messages, window, tol, counts):
            yield decode_image(a), decode_image(b)
        self.last_pairing = counts
        if counts.unpaired_reference or counts.unpaired_partner:
            log.info("%r: %d %s and %d %s images had no partner within %.3f ms", str(self.path),
                     counts.unpaired_reference, topic_a, counts.unpaired_partner, topic_b, tol / 1e6)

    def stereo_frames(self, left: str = "cam_left", right: str = "cam_right", window: TimeWindow | None = None,
                      *, tolerance_ns: int | None = None) -> Iterator[StereoFrame]:
        """Stereo pairs: each left image with the nearest right image within ``tolerance_ns``
        (default: half the left camera's frame period). The frame's time is the left image's."""
        rig = self.stereo_rig(left, right)
        for l_img, r_img in self._pairs(c.image_topic(left), c.image_topic(right), window, tolerance_ns):
            yield StereoFrame(log_time_ns=l_img.log_time_ns, left=l_img, right=r_img, rig=rig)

    def rgbd_frames(self, camera: str, window: TimeWindow | None = None, *,
                    tolerance_ns: int | None = None) -> Iterator[RGBDFrame]:
        """Colour images, each with the nearest depth image within ``tolerance_ns`` (default: half
        the colour stream's frame period). The frame's time is the colour image's."""
        calibration = self.calibration(camera)
        for color, depth in self._pairs(c.image_topic(camera), c.depth_topic(camera), window, tolerance_ns):
            yield RGBDFrame(log_time_ns=color.log_time_ns, color=color, depth=depth, calibration=calibration)

    def transforms(self, window: TimeWindow | None = None, *, static: bool = False) -> Iterator[Transform]:
        for message in self.messages([c.TF_STATIC if static else c.TF], window):
            for t in message.decode().transforms:
                yield Transform.from_foxglove(t)
