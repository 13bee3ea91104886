"""Which bag topic becomes which contract stream: the automatic RGB-D profile and topic maps.

The automatic profile decides by message type and topic name, as the SPENCER robot recorded them
(``/spencer/sensors/rgbd_front_top/rgb/image_raw/compressed``, ``.../depth/image_raw/compressedDepth``,
``.../rgb/camera_info``, ``/tf``): the camera is the last topic segment that is not a stream or
transport name, with SPENCER's ``rgbd_front_top`` / ``rgbd_rear_top`` called ``rgbd_front`` /
``rgbd_rear``. A topic map (TOML or JSON) overrides it per topic::

    auto = true                                  # unlisted topics still use the profile
    [topics."/kinect/rgb/image_color/compressed"]
    kind = "image"                               # image | depth | calibration | tf | tf_static | gps | ignore
    camera = "kinect"
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from fleetmine.core.errors import IngestError

__all__ = ["ALIASES", "KINDS", "MSGTYPES", "TopicMap", "TopicRule", "auto_rule", "camera_from_topic", "load_topic_map", "rule_for"]

KINDS = ("image", "depth", "calibration", "tf", "tf_static", "gps", "ignore")
COMPRESSED = "sensor_msgs/msg/CompressedImage"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
NAVSAT = "sensor_msgs/msg/NavSatFix"
# kind -> message types it can be made from
MSGTYPES: Mapping[str, frozenset[str]] = {
    "image": frozenset({COMPRESSED, IMAGE}),
    "depth": frozenset({COMPRESSED, IMAGE}),
    "calibration": frozenset({CAMERA_INFO}),
    "tf": frozenset({TF_MESSAGE}),
    "tf_static": frozenset({TF_MESSAGE}),
    "gps": frozenset({NAVSAT}),
}
ALIASES: Mapping[str, str] = {"rgbd_front_top": "rgbd_front", "rgbd_rear_top": "rgbd_rear"}
_STREAM_SEGMENTS = frozenset({
    "compressed", "compresseddepth", "image_raw", "image_rect", "image_rect_color", "image_color", "image",
    "image_mono", "image_rect_raw", "camera_info", "rgb", "color", "depth", "depth_registered", "ir", "theora",
})


@dataclass(frozen=True, kw_only=True)
class TopicRule:
    """What to make of one topic: ``kind`` of contract stream and, for cameras, the camera name."""

    kind: str
    camera: str = ""


@dataclass(frozen=True, kw_only=True)
class TopicMap:
    """Explicit rules per topic; ``auto`` lets unlisted topics fall back to the automatic profile."""

    rules: Mapping[str, TopicRule] = field(default_factory=dict)
    auto: bool = True
    path: str = ""


def camera_from_topic(topic: str) -> str:
    """``/spencer/sensors/rgbd_front_top/rgb/image_raw/compressed`` -> ``rgbd_front``."""
    segments = [s for s in topic.split("/") if s]
    while segments and segments[-1].lower() in _STREAM_SEGMENTS:
        segments.pop()
    name = re.sub(r"[^A-Za-z0-9_]", "_", segments[-1]) if segments else "camera"
    return ALIASES.get(name, name)


def _is_depth_topic(topic: str) -> bool:
    return any(s.lower() in ("depth", "depth_registered", "compresseddepth") for s in topic.split("/"))


def auto_rule(topic: str, msgtype: str) -> TopicRule | None:
    """The automatic profile's rule for a topic, or None for a type it does not convert."""
    if msgtype in (COMPRESSED, IMAGE):
        return TopicRule(kind="depth" if _is_depth_topic(topic) else "image", camera=camera_from_topic(topic))
    if msgtype == CAMERA_INFO:
        if _is_depth_topic(topic):
            return None  # one calibration per camera: the colour one (depth is registered to it)
        return TopicRule(kind="calibration", camera=camera_from_topic(topic))
    if msgtype == TF_MESSAGE:
        return TopicRule(kind="tf_static" if topic.rstrip("/").endswith("tf_static") else "tf")
    if msgtype == NAVSAT:
        return TopicRule(kind="gps")
    return None


def _parse(path: Path) -> dict:
    text = path.read_text(encoding="utf-8")
    try:
        if path.suffix.lower() == ".json":
            return json.loads(text)
        return tomllib.loads(text)
    except json.JSONDecodeError as err:
        raise IngestError(f"topic map {str(path)!r} line {err.lineno} is not valid JSON: {err.msg}.") from err
    except tomllib.TOMLDecodeError as err:
        raise IngestError(f"topic map {str(path)!r} is not valid TOML: {err}.") from err


def load_topic_map(path: Path | None) -> TopicMap:
    """Read a TOML (``.toml``) or JSON (``.json``) topic map; IngestError on anything malformed."""
    if path is None:
        return TopicMap()
    data = _parse(path)
    where = f"topic map {str(path)!r}"
    if not isinstance(data, dict) or not isinstance(data.get("topics", {}), dict):
        raise IngestError(f"{where} must hold a table 'topics' of topic -> {{kind, camera}}.")
    auto = data.get("auto", True)
    if not isinstance(auto, bool):
        raise IngestError(f"{where}: 'auto' must be true or false.")
    rules: dict[str, TopicRule] = {}
    for topic, entry in data.get("topics", {}).items():
        if not isinstance(entry, dict) or entry.get("kind") not in KINDS:
            raise IngestError(f"{where}: topic {topic!r} needs kind = one of {', '.join(KINDS)}.")
        camera = entry.get("camera", "")
        needs_camera = entry["kind"] in ("image", "depth", "calibration")
        if needs_camera and (not isinstance(camera, str) or not re.fullmatch(r"[A-Za-z0-9_]+", camera)):
            raise IngestError(f"{where}: topic {topic!r} of kind {entry['kind']!r} needs a camera name of "
                              "letters, digits and underscores.")
        rules[topic] = TopicRule(kind=entry["kind"], camera=camera if isinstance(camera, str) else "")
    return TopicMap(rules=rules, auto=auto, path=str(path))


def rule_for(topic_map: TopicMap, topic: str, msgtype: str) -> TopicRule | None:
    """The rule of ``topic``: the map's (checked against the message type), else the profile's."""
    rule = topic_map.rules.get(topic)
    if rule is None:
        return auto_rule(topic, msgtype) if topic_map.auto else None
    if rule.kind == "ignore":
        return None
    if msgtype not in MSGTYPES[rule.kind]:
        raise IngestError(
            f"topic map {topic_map.path!r} maps {topic!r} to {rule.kind!r}, but its message type {msgtype!r} "
            f"cannot become that (accepted: {', '.join(sorted(MSGTYPES[rule.kind]))}).")
    return rule
