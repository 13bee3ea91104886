"""Ingest: source recordings (KITTI Raw, Oxford RobotCar, ROS1/ROS2 bags, EuRoC) -> unified MCAP.

Public API (used by the CLI and the fleet worker)::

    from fleetmine.ingest import detect_format, ingest_path
    fmt = detect_format("2011_09_26/2011_09_26_drive_0001_sync")    # "kitti"
    summary = ingest_path(drive, "drive.mcap", vehicle="car-7", progress=print)

Each format is a ``Source`` in ``SOURCES``; all of them write through ``fleetmine.core``'s
``RecordingWriter`` (temp name + rename, chunking policy) and stream, so memory stays flat.
"""

from __future__ import annotations

from fleetmine.ingest.api import INGEST_METADATA, detect_format, ingest_path
from fleetmine.ingest.base import (
    IngestOptions,
    IngestSummary,
    Progress,
    ProgressCallback,
    Sink,
    Source,
)
from fleetmine.ingest.registry import SOURCES

__all__ = [
    "INGEST_METADATA",
    "SOURCES",
    "IngestOptions",
    "IngestSummary",
    "Progress",
    "ProgressCallback",
    "Sink",
    "Source",
    "detect_format",
    "ingest_path",
]
