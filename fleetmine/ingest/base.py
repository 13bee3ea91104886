"""What every source reader shares: options, the summary, progress reports and the ``Sink``.

A source (``kitti``, ``robotcar``, ``rosbag``, ``euroc``) implements the ``Source`` protocol and
writes messages into a ``Sink``. The sink wraps the core ``RecordingWriter`` (chunking policy,
temp name + rename), counts frames per topic, and decides what a skip means: with ``strict`` a
skip is an ``IngestError``, otherwise it is counted and logged.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from fleetmine.core.errors import IngestError
from fleetmine.core.mcapio import RecordingWriter
from fleetmine.core.time import NS_PER_S

__all__ = [
    "IngestOptions",
    "IngestSummary",
    "Progress",
    "ProgressCallback",
    "Sink",
    "Source",
    "StaticRepeater",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class IngestOptions:
    """Options of one ingest run; each source reads the ones that concern it.

    Attributes:
        vehicle, sequence: metadata of the recording.
        strict: turn every skip (missing frame, blank timestamp, corrupt image) into an error.
        lidar: convert lidar scans when the source has them.
        debayer: RobotCar: demosaic Bayer GBRG to rgb8 instead of storing ``bayer_gbrg8``.
        models: RobotCar: the SDK folder with ``models/`` and ``extrinsics/``.
        topic_map: rosbag: a TOML or JSON file mapping bag topics to contract topics.
        static_period_ns: how often calibration and ``/tf_static`` are repeated (log time).
    """

    vehicle: str = "unknown"
    sequence: str | None = None
    strict: bool = False
    lidar: bool = True
    debayer: bool = False
    models: Path | None = None
    topic_map: Path | None = None
    static_period_ns: int = NS_PER_S


@dataclass(frozen=True, kw_only=True)
class Progress:
    """A progress report: ``done`` of ``total`` units (frames or messages; total None if unknown)."""

    done: int
    total: int | None
    bytes_read: int
    stage: str


ProgressCallback = Callable[[Progress], None]


@dataclass(frozen=True, kw_only=True)
class IngestSummary:
    """What one ingest produced.

    Attributes:
        format: the source format name.
        output: the final MCAP path.
        frames: messages written per topic.
        skipped: skipped items per reason (``"/cam_left/image: missing file"`` -> count).
        duration_ns: last minus first log time written.
        bytes: size of the output file.
        seconds: wall-clock time of the ingest.
        ignored: source streams that were not converted (rosbag topics), with their message type.
    """

    format: str
    output: Path
    frames: Mapping[str, int]
    skipped: Mapping[str, int]
    duration_ns: int
    bytes: int
    seconds: float
    ignored: Mapping[str, str] = field(default_factory=dict)

    @property
    def mb_per_s(self) -> float:
        """Output megabytes (1e6 bytes) per wall-clock second."""
        return self.bytes / 1e6 / self.seconds if self.seconds > 0 else 0.0

    @property
    def total_skipped(self) -> int:
        return sum(self.skipped.values())


class Sink:
    """The writing side of a source: a RecordingWriter plus counts, skips and progress."""

    def __init__(self, writer: RecordingWriter, options: IngestOptions,
                 progress: ProgressCallback | None = None) -> None:
        self.writer = writer
        self.options = options
        self.skipped: Counter[str] = Counter()
        self.ignored: dict[str, str] = {}
        self.notes: dict[str, str] = {}
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.bytes_read = 0
        self._progress = progress
        self._total: int | None = None
        self._done = 0
        self._stage = ""

    def note_time(self, t_ns: int) -> None:
        """Record that a message at ``t_ns`` was written (for the summary's duration)."""
        if self.first_ns is None or t_ns < self.first_ns:
            self.first_ns = t_ns
        if self.last_ns is None or t_ns > self.last_ns:
            self.last_ns = t_ns

    def skip(self, reason: str, message: str) -> None:
        """A datum that cannot be converted: an IngestError when strict, else counted and logged.

        ``reason`` is the short key of the summary (``"/cam_left/image: missing file"``); ``message``
        a full sentence naming the file and line.
        """
        if self.options.strict:
            raise IngestError(f"{message} (--strict turns skips into errors)")
        if self.skipped[reason] == 0:
            log.warning("%s; further skips of this kind are counted in the summary", message)
        else:
            log.debug("%s", message)
        self.skipped[reason] += 1

    def note(self, key: str, text: str) -> None:
        """A remark stored in the ``fleetmine.ingest`` metadata (time conventions, approximations)."""
        self.notes[key] = text

    def ignore(self, stream: str, kind: str) -> None:
        """A source stream left out on purpose (not part of the contract)."""
        if stream not in self.ignored:
            log.info("not converting %s (%s)", stream, kind)
            self.ignored[stream] = kind

    def start(self, total: int | None, stage: str) -> None:
        self._total, self._done, self._stage = total, 0, stage
        self._report()

    def advance(self, n: int = 1, *, bytes_read: int = 0) -> None:
        self._done += n
        self.bytes_read += bytes_read
        self._report()

    def _report(self) -> None:
        if self._progress is not None:
            self._progress(Progress(done=self._done, total=self._total, bytes_read=self.bytes_read,
                                    stage=self._stage))

    def frames(self) -> dict[str, int]:
        return dict(self.writer.message_counts)


class StaticRepeater:
    """Writes calibration and ``/tf_static`` at the first frame and again every ``period_ns``.

    Windowed readers (a 10-s slice of a long drive) then find the static data without scanning
    from the start of the file.
    """

    def __init__(self, write: Callable[[int], None], period_ns: int) -> None:
        self._write = write
        self._period = period_ns
        self._next: int | None = None

    def at(self, t_ns: int) -> None:
        """Call once per frame time, in increasing order; writes when a period has passed."""
        if self._next is None or t_ns >= self._next:
            self._write(t_ns)
            self._next = t_ns + self._period


class Source(Protocol):
    """A source format reader (registered in ``fleetmine.ingest.SOURCES``)."""

    name: str
    description: str

    def detect(self, path: Path) -> bool:
        """True if ``path`` looks like this format (cheap: names, not contents)."""
        ...

    def default_sequence(self, path: Path) -> str:
        """The sequence name used when the caller gives none (drive or session name)."""
        ...

    def ingest(self, path: Path, sink: Sink) -> None:
        """Stream ``path`` into ``sink``; raise IngestError on bad input."""
        ...
