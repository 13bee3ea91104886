"""The unified MCAP contract (DESIGN.md 2.1 / 2.2) as code: topics, schemas, metadata names.

Every fleetmine MCAP uses protobuf with the Foxglove well-known schemas (exact names such as
``foxglove.CompressedImage``) for what Foxglove displays, and JSON-schema channels for the
machine-readable ``fleetmine.*`` track records.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from functools import cache
from types import ModuleType

__all__ = [
    "GPS",
    "LIDAR",
    "RECORDING_METADATA",
    "SCHEMA_TRACK",
    "SCHEMA_TRACK_OBSERVATION",
    "TF",
    "TF_STATIC",
    "TOPIC_RULES",
    "TRACKS_OBSERVATIONS",
    "TRACKS_SCENE",
    "TRACKS_SUMMARY",
    "CLUSTERS_SUMMARY",
    "SCHEMA_TRACK_CLUSTER",
    "clusters_topic",
    "allowed_schemas",
    "calibration_topic",
    "camera_of",
    "depth_topic",
    "image_topic",
    "json_schema_bytes",
    "protobuf_class",
    "protobuf_schema_bytes",
    "tracks_topic",
]

TF = "/tf"
TF_STATIC = "/tf_static"
GPS = "/gps"
LIDAR = "/lidar/points"
TRACKS_SCENE = "/tracks/scene"
TRACKS_OBSERVATIONS = "/tracks/observations"
TRACKS_SUMMARY = "/tracks/summary"
CLUSTERS_SUMMARY = "/clusters/summary"
RECORDING_METADATA = "fleetmine.recording"

SCHEMA_TRACK_OBSERVATION = "fleetmine.TrackObservation"
SCHEMA_TRACK = "fleetmine.Track"
SCHEMA_TRACK_CLUSTER = "fleetmine.TrackCluster"


def image_topic(camera: str) -> str:
    return f"/{camera}/image"


def depth_topic(camera: str) -> str:
    return f"/{camera}/depth"


def calibration_topic(camera: str) -> str:
    return f"/{camera}/calibration"


def tracks_topic(camera: str) -> str:
    return f"/{camera}/tracks"


def clusters_topic(camera: str) -> str:
    """Discovery's per-camera annotations: each track's box labelled with its cluster."""
    return f"/{camera}/clusters"


_CAMERA_TOPIC = re.compile(r"^/([A-Za-z0-9_]+)/(image|depth|calibration|tracks|clusters)$")


def camera_of(topic: str) -> str | None:
    """The camera name of a per-camera topic (``/cam_left/image`` -> ``cam_left``), else None."""
    match = _CAMERA_TOPIC.match(topic)
    return match.group(1) if match else None


# (topic pattern, schema names allowed on it)
TOPIC_RULES: tuple[tuple[re.Pattern[str], frozenset[str]], ...] = (
    (re.compile(r"^/[A-Za-z0-9_]+/image$"), frozenset({"foxglove.CompressedImage", "foxglove.RawImage"})),
    (re.compile(r"^/[A-Za-z0-9_]+/depth$"), frozenset({"foxglove.RawImage"})),
    (re.compile(r"^/[A-Za-z0-9_]+/calibration$"), frozenset({"foxglove.CameraCalibration"})),
    (re.compile(r"^/[A-Za-z0-9_]+/tracks$"), frozenset({"foxglove.ImageAnnotations"})),
    (re.compile(r"^/tf(_static)?$"), frozenset({"foxglove.FrameTransforms"})),
    (re.compile(r"^/gps$"), frozenset({"foxglove.LocationFix"})),
    (re.compile(r"^/lidar/points$"), frozenset({"foxglove.PointCloud"})),
    (re.compile(r"^/tracks/scene$"), frozenset({"foxglove.SceneUpdate"})),
    (re.compile(r"^/tracks/observations$"), frozenset({SCHEMA_TRACK_OBSERVATION})),
    (re.compile(r"^/tracks/summary$"), frozenset({SCHEMA_TRACK})),
    (re.compile(r"^/[A-Za-z0-9_]+/clusters$"), frozenset({"foxglove.ImageAnnotations"})),
    (re.compile(r"^/clusters/summary$"), frozenset({SCHEMA_TRACK_CLUSTER})),
)


def allowed_schemas(topic: str) -> frozenset[str] | None:
    """Schema names the contract allows on ``topic``; None for a topic the contract does not know."""
    for pattern, names in TOPIC_RULES:
        if pattern.match(topic):
            return names
    return None


_PROTOBUF_MODULES = {
    "foxglove.CompressedImage": "CompressedImage_pb2",
    "foxglove.RawImage": "RawImage_pb2",
    "foxglove.CameraCalibration": "CameraCalibration_pb2",
    "foxglove.FrameTransforms": "FrameTransforms_pb2",
    "foxglove.FrameTransform": "FrameTransform_pb2",
    "foxglove.LocationFix": "LocationFix_pb2",
    "foxglove.PointCloud": "PointCloud_pb2",
    "foxglove.ImageAnnotations": "ImageAnnotations_pb2",
    "foxglove.SceneUpdate": "SceneUpdate_pb2",
}


def protobuf_class(schema_name: str) -> type:
    """The generated protobuf class for a Foxglove schema name (``foxglove.RawImage`` ...)."""
    from importlib import import_module

    module_name = _PROTOBUF_MODULES.get(schema_name)
    if module_name is None:
        raise KeyError(f"{schema_name!r} is not a Foxglove schema fleetmine writes")
    module: ModuleType = import_module(f"foxglove_schemas_protobuf.{module_name}")
    return getattr(module, schema_name.split(".", 1)[1])


@cache
def protobuf_schema_bytes(schema_name: str) -> bytes:
    """Serialized FileDescriptorSet for ``schema_name`` with all its dependencies (MCAP schema data)."""
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor) -> None:
        for dep in file_descriptor.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        file_descriptor.CopyToProto(fds.file.add())

    add(protobuf_class(schema_name).DESCRIPTOR.file)
    return fds.SerializeToString()


_NUM = {"type": "number"}
_INT = {"type": "integer"}
JSON_SCHEMAS: Mapping[str, dict] = {
    SCHEMA_TRACK_OBSERVATION: {
        "title": SCHEMA_TRACK_OBSERVATION,
        "description": "One observation of a mined track in one frame (machine-readable; DESIGN.md 2.2).",
        "type": "object",
        "properties": {
            "track_id": _INT,
            "camera": {"type": "string"},
            "timestamp_ns": _INT,
            "box": {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4,
                    "description": "x1, y1, x2, y2 in pixels"},
            "mask_rle": {"type": ["object", "null"], "description": "COCO RLE {size: [h, w], counts: str}"},
            "position": {"type": ["array", "null"], "items": _NUM, "description": "x, y, z camera frame, m"},
            "extent": {"type": ["array", "null"], "items": _NUM, "description": "width, height, length, m"},
            "score": _NUM,
            "class_posterior": {"type": "object", "additionalProperties": _NUM},
            "label": {"type": "string"},
            "known": {"type": "boolean"},
            "observed": {"type": "boolean", "description": "false where the tracker only predicted"},
        },
        "required": ["track_id", "camera", "timestamp_ns", "box", "score"],
    },
    SCHEMA_TRACK: {
        "title": SCHEMA_TRACK,
        "description": "Summary of one mined track, written at its end.",
        "type": "object",
        "properties": {
            "track_id": _INT, "camera": {"type": "string"}, "start_ns": _INT,
            "stop_ns": {**_INT, "description": "half-open: last frame time + 1 ns"},
            "length": _INT, "label": {"type": "string"}, "known": {"type": "boolean"},
            "score": _NUM, "cluster_id": {"type": ["integer", "null"]},
        },
        "required": ["track_id", "camera", "start_ns", "stop_ns", "length"],
    },
    SCHEMA_TRACK_CLUSTER: {
        "title": SCHEMA_TRACK_CLUSTER,
        "description": "The cluster discovery gave one mined track, written at the track's first frame.",
        "type": "object",
        "properties": {
            "track_id": _INT, "camera": {"type": "string"}, "start_ns": _INT, "stop_ns": _INT,
            "cluster_id": {"type": "integer", "description": "-1: noise"},
            "cluster_probability": {"type": ["number", "null"]},
            "outlier_score": {"type": ["number", "null"]},
            "label": {"type": "string", "description": "the mining classifier's label"},
        },
        "required": ["track_id", "camera", "cluster_id"],
    },
}


@cache
def json_schema_bytes(schema_name: str) -> bytes:
    """The JSON Schema document of a ``fleetmine.*`` channel, as MCAP schema data."""
    return json.dumps(JSON_SCHEMAS[schema_name], sort_keys=True).encode()
