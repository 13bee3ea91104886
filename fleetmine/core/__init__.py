"""Shared vocabulary of fleetmine: time, cameras, frames, the MCAP contract, track records, errors.

Imports no stage and none of torch, zenoh or rosbags (tests/test_import_graph.py checks it).
"""

from __future__ import annotations

from fleetmine.core.camera import CameraCalibration, StereoRig
from fleetmine.core.errors import (
    AdaptationError,
    ContractError,
    DiscoveryError,
    FleetError,
    FleetmineError,
    IngestError,
    MiningError,
    SamplesError,
)
from fleetmine.core.frames import Image, RGBDFrame, StereoFrame
from fleetmine.core.geometry import Transform
from fleetmine.core.mcapio import McapMessage, RecordingInfo, RecordingReader, RecordingWriter
from fleetmine.core.time import TimeWindow
from fleetmine.core.tracks import TrackObservation, TrackSummary

__all__ = [
    "AdaptationError", "CameraCalibration", "ContractError", "DiscoveryError", "FleetError",
    "FleetmineError", "Image", "IngestError", "McapMessage", "MiningError", "RGBDFrame",
    "RecordingInfo", "RecordingReader", "RecordingWriter", "SamplesError", "StereoFrame", "StereoRig",
    "TimeWindow", "TrackObservation", "TrackSummary", "Transform",
]
