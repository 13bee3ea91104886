"""Mined-track records shared by mining, the collection, discovery and the fleet.

These are the typed forms of the ``fleetmine.TrackObservation`` / ``fleetmine.Track`` JSON
channels (DESIGN.md 2.2); ``to_json``/``from_json`` sit next to the fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from fleetmine.core.errors import ContractError

__all__ = ["TrackObservation", "TrackSummary"]


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackObservation:
    """One track in one frame.

    Attributes:
        track_id: per-recording track id (deterministic, starts at 1).
        camera: camera name whose image the box refers to.
        timestamp_ns: the image's log time.
        box: (x1, y1, x2, y2) pixels, origin at the top-left image corner.
        score: objectness / selection score.
        mask_rle: COCO RLE ``{"size": [h, w], "counts": str}`` or None.
        position: (x, y, z) camera frame, metres (KITTI: x right, y down, z forward) or None.
        extent: (width, height, length) metres or None.
        class_posterior: class name -> probability (top-k).
        label: arg-max class, or ``unknown``.
        known: whether ``label`` is a class of the classifier.
        observed: False where the tracker bridged a gap by prediction.
    """

    track_id: int
    camera: str
    timestamp_ns: int
    box: tuple[float, float, float, float]
    score: float
    mask_rle: dict[str, Any] | None = None
    position: tuple[float, float, float] | None = None
    extent: tuple[float, float, float] | None = None
    class_posterior: dict[str, float] = field(default_factory=dict)
    label: str = "unknown"
    known: bool = False
    observed: bool = True

    def to_json(self) -> dict[str, Any]:
        return {
            "track_id": self.track_id, "camera": self.camera, "timestamp_ns": self.timestamp_ns,
            "box": [float(v) for v in self.box], "score": float(self.score), "mask_rle": self.mask_rle,
            "position": None if self.position is None else [float(v) for v in self.position],
            "extent": None if self.extent is None else [float(v) for v in self.extent],
            "class_posterior": {k: float(v) for k, v in self.class_posterior.items()},
            "label": self.label, "known": self.known, "observed": self.observed,
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> TrackObservation:
        try:
            return cls(
                track_id=int(obj["track_id"]), camera=str(obj["camera"]), timestamp_ns=int(obj["timestamp_ns"]),
                box=tuple(float(v) for v in obj["box"]), score=float(obj["score"]),  # type: ignore[arg-type]
                mask_rle=obj.get("mask_rle"),
                position=None if obj.get("position") is None else tuple(obj["position"]),
                extent=None if obj.get("extent") is None else tuple(obj["extent"]),
                class_posterior=dict(obj.get("class_posterior") or {}), label=str(obj.get("label", "unknown")),
                known=bool(obj.get("known", False)), observed=bool(obj.get("observed", True)),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ContractError(f"track observation {obj!r:.200} is malformed: {err}") from err


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackSummary:
    """One whole track: time span ``[start_ns, stop_ns)``, length in frames, class, cluster."""

    track_id: int
    camera: str
    start_ns: int
    stop_ns: int
    length: int
    label: str = "unknown"
    known: bool = False
    score: float = 0.0
    cluster_id: int | None = None

    def to_json(self) -> dict[str, Any]:
        return {"track_id": self.track_id, "camera": self.camera, "start_ns": self.start_ns,
                "stop_ns": self.stop_ns, "length": self.length, "label": self.label, "known": self.known,
                "score": float(self.score), "cluster_id": self.cluster_id}

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> TrackSummary:
        try:
            return cls(track_id=int(obj["track_id"]), camera=str(obj["camera"]), start_ns=int(obj["start_ns"]),
                       stop_ns=int(obj["stop_ns"]), length=int(obj["length"]),
                       label=str(obj.get("label", "unknown")), known=bool(obj.get("known", False)),
                       score=float(obj.get("score", 0.0)),
                       cluster_id=None if obj.get("cluster_id") is None else int(obj["cluster_id"]))
        except (KeyError, TypeError, ValueError) as err:
            raise ContractError(f"track summary {obj!r:.200} is malformed: {err}") from err
