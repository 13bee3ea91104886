"""Clusters next to the recording in Foxglove: one ``<recording>.clusters.mcap`` sidecar per recording.

The recording and its mining sidecar stay as they are; Foxglove opens the cluster sidecar beside
them (several files at once) and shows, on the camera image, every track's box labelled with its
cluster. Channels, one message per frame that has an observed box, at the box's time:

* ``/<cam>/clusters`` ``foxglove.ImageAnnotations``: the box (LINE_LOOP, one colour per cluster,
  grey for noise) and the text ``c<cluster> #<track>`` (``noise #<track>``);
* ``/clusters/summary`` ``fleetmine.TrackCluster`` (JSON): one message per track at its first frame
  with its cluster id, membership probability and outlier score.

A ``fleetmine.discovery`` metadata record names the collection. Files are written under a
temporary name and renamed (``RecordingWriter``), so a failed run leaves no partial sidecar.
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from fleetmine import __version__
from fleetmine.core import contract as c
from fleetmine.core.collection import read_table
from fleetmine.core.errors import DiscoveryError
from fleetmine.core.mcapio import RecordingWriter

__all__ = ["DISCOVERY_METADATA", "NOISE_RGB", "cluster_color", "write_cluster_sidecars"]

DISCOVERY_METADATA = "fleetmine.discovery"
NOISE_RGB = (0.6, 0.6, 0.6)


def cluster_color(cluster_id: int) -> tuple[float, float, float]:
    """A distinct, deterministic RGB colour (0..1) per cluster; grey for noise (-1)."""
    import colorsys

    if cluster_id < 0:
        return NOISE_RGB
    return colorsys.hsv_to_rgb((cluster_id * 0.618033988749895 + 0.1) % 1.0, 0.9, 1.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class _Track:
    track_id: int
    camera: str
    start_ns: int
    stop_ns: int
    cluster_id: int
    probability: float | None
    outlier: float | None
    label: str


def _clustered_tracks(table: pa.Table, collection: Path) -> dict[str, dict[int, _Track]]:
    cols = table.to_pydict()
    if all(v is None for v in cols["cluster_id"]):
        raise DiscoveryError(f"the collection {str(collection)!r} has no cluster columns yet; run "
                             "`fleetmine discover` on it first.")
    out: dict[str, dict[int, _Track]] = defaultdict(dict)
    for i, rec in enumerate(cols["recording"]):
        cid = cols["cluster_id"][i]
        out[rec][int(cols["track_id"][i])] = _Track(
            track_id=int(cols["track_id"][i]), camera=cols["camera"][i], start_ns=int(cols["start_ns"][i]),
            stop_ns=int(cols["stop_ns"][i]), cluster_id=-1 if cid is None else int(cid),
            probability=cols["cluster_probability"][i], outlier=cols["outlier_score"][i], label=cols["label"][i] or "")
    return out


def _frames(observations: pa.Table) -> dict[tuple[str, int], list[tuple[int, tuple[float, float, float, float]]]]:
    """(camera, time) -> [(track id, box)] of the observed boxes."""
    cols = observations.select(["track_id", "camera", "timestamp_ns", "x1", "y1", "x2", "y2", "observed"]).to_pydict()
    frames: dict[tuple[str, int], list] = defaultdict(list)
    for i, observed in enumerate(cols["observed"]):
        if not observed:
            continue
        box = (float(cols["x1"][i]), float(cols["y1"][i]), float(cols["x2"][i]), float(cols["y2"][i]))
        frames[(cols["camera"][i], int(cols["timestamp_ns"][i]))].append((int(cols["track_id"][i]), box))
    return frames


def _annotations(boxes: Iterable[tuple[int, tuple[float, float, float, float]]], tracks: Mapping[int, _Track],
                 timestamp_ns: int):
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

    msg = ImageAnnotations()
    for track_id, (x1, y1, x2, y2) in boxes:
        track = tracks.get(track_id)
        if track is None:
            continue
        r, g, b = cluster_color(track.cluster_id)
        pts = msg.points.add(type=PointsAnnotation.Type.LINE_LOOP, thickness=2.0)
        pts.timestamp.FromNanoseconds(timestamp_ns)
        for x, y in ((x1, y1), (x2, y1), (x2, y2), (x1, y2)):
            pts.points.add(x=x, y=y)
        pts.outline_color.r, pts.outline_color.g, pts.outline_color.b, pts.outline_color.a = r, g, b, 1.0
        name = "noise" if track.cluster_id < 0 else f"c{track.cluster_id}"
        text = msg.texts.add(text=f"{name} #{track_id}", font_size=12.0)
        text.timestamp.FromNanoseconds(timestamp_ns)
        text.position.x, text.position.y = x1, y2 + 12.0
        text.text_color.r = text.text_color.g = text.text_color.b = text.text_color.a = 1.0
        text.background_color.r, text.background_color.g, text.background_color.b = r, g, b
        text.background_color.a = 0.7
    return msg


def _track_json(track: _Track) -> dict[str, object]:
    return {"track_id": track.track_id, "camera": track.camera, "start_ns": track.start_ns,
            "stop_ns": track.stop_ns, "cluster_id": track.cluster_id,
            "cluster_probability": None if track.probability is None else round(float(track.probability), 4),
            "outlier_score": None if track.outlier is None else round(float(track.outlier), 4),
            "label": track.label}


def _write_one(path: Path, recording: str, tracks: Mapping[int, _Track], observations: pa.Table,
               collection: Path) -> Path:
    frames = _frames(observations)
    starts: dict[int, list[_Track]] = defaultdict(list)
    for track in tracks.values():
        starts[track.start_ns].append(track)
    times = sorted({t for _, t in frames} | set(starts))
    by_time: dict[int, list[str]] = defaultdict(list)
    for camera, t in frames:
        by_time[t].append(camera)
    with RecordingWriter(path, overwrite=True, profile="fleetmine-clusters") as writer:
        writer.add_metadata(DISCOVERY_METADATA, {
            "recording": recording, "collection": str(collection.resolve()), "tool_version": __version__,
            "tracks": str(len(tracks)), "clusters": str(len({t.cluster_id for t in tracks.values()} - {-1}))})
        for t in times:
            for camera in sorted(by_time.get(t, ())):
                writer.write_protobuf(c.clusters_topic(camera), _annotations(frames[(camera, t)], tracks, t), t)
            for track in sorted(starts.get(t, ()), key=lambda tr: tr.track_id):
                writer.write_json(c.CLUSTERS_SUMMARY, c.SCHEMA_TRACK_CLUSTER, _track_json(track), t)
    return path


def write_cluster_sidecars(collection: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
                           recordings: Iterable[str] | None = None) -> list[Path]:
    """Write ``out_dir/<recording>.clusters.mcap`` for every clustered recording of ``collection``
    (or the named ``recordings``); the paths written."""
    root, out = Path(collection), Path(out_dir)
    wanted = None if recordings is None else sorted(set(recordings))
    tracks = _clustered_tracks(read_table(root, "tracks", recordings=wanted), root)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for recording in sorted(tracks):
        observations = read_table(root, "observations", recordings=[recording])
        written.append(_write_one(out / f"{recording}.clusters.mcap", recording, tracks[recording], observations,
                                  root))
    return written
