"""``fleetmine layout``: a Foxglove layout for a recording and its tracks sidecar.

The layout JSON follows the format Foxglove exports and imports (``configById`` panel configs
keyed ``<PanelType>!<id>``, a ``layout`` tree of ``{first, second, direction, splitPercentage}``
splits whose leaves are panel ids, ``globalVariables``, ``userNodes``, ``playbackConfig``):

* one **Image** panel per camera (``imageMode.imageTopic`` = ``/<cam>/image``, its
  ``calibrationTopic``, and the sidecar's ``/<cam>/tracks`` annotations switched on);
* a **3D** panel with ``/tracks/scene`` and the ``/tf`` transforms, following the mined camera frame;
* a **Plot** of tracks per frame: ``/<cam>/tracks.texts.@length`` (one text per track; ``@length``
  is the FoxQL array length function).

Every topic named is checked against the files' channels (``check_layout``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from fleetmine.core import contract as c
from fleetmine.core.errors import ContractError, ReportError
from fleetmine.core.mcapio import RecordingReader

__all__ = ["PANEL_TYPES", "LayoutResult", "check_layout", "find_sidecar", "foxglove_layout", "layout_topics",
           "write_layout"]

PANEL_TYPES = frozenset({"Image", "3D", "Plot"})


@dataclass(frozen=True, kw_only=True)
class LayoutResult:
    path: Path
    recording: Path
    sidecar: Path | None
    panels: tuple[str, ...]


def find_sidecar(recording: Path) -> Path | None:
    """``<stem>.tracks.mcap`` beside the recording or in a ``mined/`` folder beside it."""
    stem = recording.name[: -len(".mcap")] if recording.name.endswith(".mcap") else recording.stem
    for candidate in (recording.with_name(f"{stem}.tracks.mcap"), recording.parent / "mined" / f"{stem}.tracks.mcap"):
        if candidate.is_file():
            return candidate
    return None


def _topics(paths: Iterable[Path]) -> tuple[dict[str, str], str | None]:
    """The files' channels, and the optical frame of the (first) camera that has tracks."""
    topics: dict[str, str] = {}
    calibrations = {}
    for path in paths:
        try:
            with RecordingReader(path) as reader:
                topics.update(reader.topics())
                calibrations.update(reader.calibrations())
        except ContractError as err:
            raise ReportError(str(err)) from err
    annotated = sorted(cam for t in topics if t.endswith("/tracks") and (cam := c.camera_of(t)))
    chosen = next((calibrations[cam] for cam in annotated if cam in calibrations), None)
    chosen = chosen or next(iter(calibrations.values()), None)
    return topics, chosen.frame_id if chosen is not None else None


def _split(items: list[str], direction: str) -> str | dict:
    """A balanced split tree of panel ids (equal shares)."""
    if len(items) == 1:
        return items[0]
    half = len(items) // 2
    return {"first": _split(items[:half], direction), "second": _split(items[half:], direction),
            "direction": direction, "splitPercentage": round(100.0 * half / len(items), 1)}


def foxglove_layout(topics: Mapping[str, str], *, follow_frame: str | None = None) -> dict:
    """The layout for files whose channels are ``topics`` (topic -> schema name)."""
    cameras = sorted({cam for t in topics if t.endswith("/image") and (cam := c.camera_of(t))})
    if not cameras:
        raise ReportError("the recording has no /<camera>/image topic, so there is nothing for an Image panel.")
    config: dict[str, dict] = {}
    images = []
    for k, cam in enumerate(cameras):
        pid = f"Image!cam{k}"
        mode: dict[str, object] = {"imageTopic": c.image_topic(cam)}
        if c.calibration_topic(cam) in topics:
            mode["calibrationTopic"] = c.calibration_topic(cam)
        annotations = {t: {"visible": True} for t in (c.tracks_topic(cam), c.clusters_topic(cam)) if t in topics}
        if annotations:
            mode["annotations"] = annotations
        config[pid] = {"imageMode": mode}
        images.append(pid)
    bottom = []
    if c.TRACKS_SCENE in topics or c.TF in topics:
        scene_topics = {t: {"visible": True} for t in (c.TRACKS_SCENE, c.TF, c.TF_STATIC) if t in topics}
        three = {"topics": scene_topics, "followMode": "follow-pose", "scene": {"transforms": {"showLabel": False}},
                 "cameraState": {"distance": 40, "perspective": True, "phi": 55, "thetaOffset": 0,
                                 "targetOffset": [0, 0, 0]}}
        if follow_frame:
            three["followTf"] = follow_frame
        config["3D!scene"] = three
        bottom.append("3D!scene")
    annotated = [cam for cam in cameras if c.tracks_topic(cam) in topics]
    if annotated:
        config["Plot!tracks"] = {
            "title": "tracks per frame",
            "paths": [{"value": f"{c.tracks_topic(cam)}.texts.@length", "enabled": True, "label": f"{cam} tracks",
                       "timestampMethod": "receiveTime"} for cam in annotated],
            "showLegend": True, "legendDisplay": "floating", "isSynced": True, "xAxisVal": "timestamp"}
        bottom.append("Plot!tracks")
    tree: str | dict = _split(images, "row")
    if bottom:
        tree = {"first": tree, "second": _split(bottom, "row"), "direction": "column", "splitPercentage": 55}
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1.0}, "layout": tree}


def _leaves(tree: object) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    if isinstance(tree, dict):
        return _leaves(tree.get("first")) + _leaves(tree.get("second"))
    return [f"<bad node {tree!r}>"]


def layout_topics(layout: Mapping) -> set[str]:
    """Every topic a layout's panels name."""
    names: set[str] = set()
    for cfg in layout.get("configById", {}).values():
        mode = cfg.get("imageMode") or {}
        names.update(t for t in (mode.get("imageTopic"), mode.get("calibrationTopic")) if t)
        names.update(mode.get("annotations") or {})
        names.update(cfg.get("topics") or {})
        names.update(p["value"].split(".", 1)[0] for p in cfg.get("paths") or [])
    return names


def check_layout(layout: Mapping, topics: Iterable[str]) -> list[str]:
    """Problems of ``layout`` against the documented format and the files' ``topics`` ([] when sound)."""
    problems = []
    for key in ("configById", "layout"):
        if key not in layout:
            problems.append(f"the layout lacks {key!r}")
    config = layout.get("configById", {})
    for pid in config:
        kind, sep, _ = pid.partition("!")
        if not sep or kind not in PANEL_TYPES:
            problems.append(f"panel id {pid!r} is not '<{'|'.join(sorted(PANEL_TYPES))}>!<id>'")
    leaves = _leaves(layout.get("layout"))
    problems += [f"layout leaf {leaf!r} has no entry in configById" for leaf in leaves if leaf not in config]
    problems += [f"panel {pid!r} is not placed in the layout tree" for pid in config if pid not in leaves]
    known = set(topics)
    problems += [f"topic {t!r} is named by the layout but is in none of the files" for t in
                 sorted(layout_topics(layout) - known)]
    return problems


def write_layout(recording: str | os.PathLike[str], out: str | os.PathLike[str], *,
                 sidecar: str | os.PathLike[str] | None = None,
                 clusters: str | os.PathLike[str] | None = None) -> LayoutResult:
    """Write the Foxglove layout of ``recording`` (and its sidecar, found beside it when not given;
    ``clusters``: discovery's ``<recording>.clusters.mcap``, shown on the Image panels too)."""
    rec = Path(recording)
    if not rec.is_file():
        raise FileNotFoundError(f"recording {str(rec)!r} does not exist")
    if clusters is not None and not Path(clusters).is_file():
        raise FileNotFoundError(f"cluster sidecar {str(clusters)!r} does not exist")
    side = Path(sidecar) if sidecar is not None else find_sidecar(rec)
    extra = [Path(clusters)] if clusters is not None else []
    topics, frame = _topics([rec] + ([side] if side is not None else []) + extra)
    layout = foxglove_layout(topics, follow_frame=frame)
    problems = check_layout(layout, topics)
    if problems:
        raise ReportError(f"the layout for {str(rec)!r} is unsound: {'; '.join(problems)}")
    target = Path(out)
    tmp = target.with_name(f".{target.name}.partial-{os.getpid()}")
    try:
        tmp.write_text(json.dumps(layout, indent=2))
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    return LayoutResult(path=target, recording=rec, sidecar=side, panels=tuple(layout["configById"]))
