"""Export one cluster's frames and boxes as a dataset for labelling and training tools.

* ``coco``: ``OUT/images/<recording>_<frame>.png`` and ``OUT/annotations.json`` (COCO detection:
  images, annotations with ``bbox`` = [x, y, w, h] in pixels, one category ``cluster_<N>``; each
  annotation also carries ``track_id`` and ``recording``).
* ``kitti``: ``OUT/image_2/<000000>.png`` and ``OUT/label_2/<000000>.txt`` in the KITTI object
  format (type ``cluster_<N>``, the 2D box; 3D fields unknown: -1 / -1000 / -10), plus
  ``OUT/frames.txt`` mapping each index to its recording and timestamp.

Every frame that holds at least one box of a track of the cluster is written once with all of
that cluster's boxes in it. The folder is built under a temporary name and renamed when complete.
"""

from __future__ import annotations

import json
import os
import shutil
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from fleetmine.core.collection import read_table
from fleetmine.core.contract import image_topic
from fleetmine.core.errors import DiscoveryError
from fleetmine.core.mcapio import RecordingReader, decode_image
from fleetmine.core.time import TimeWindow
from fleetmine.discovery.crops import find_recording

__all__ = ["ExportResult", "export_cluster"]

FORMATS = ("coco", "kitti")


@dataclass(frozen=True, kw_only=True)
class ExportResult:
    out: Path
    images: int
    boxes: int
    tracks: int


def _cluster_rows(root: Path, cluster: int) -> pa.Table:
    tracks = read_table(root, "tracks")
    ids = tracks["cluster_id"].to_pylist()
    if all(v is None for v in ids):
        raise DiscoveryError(f"the collection {str(root)!r} has no clusters; run fleetmine discover first.")
    keys = {(r, t) for r, t, c in zip(tracks["recording"].to_pylist(), tracks["track_id"].to_pylist(), ids,
                                       strict=True) if c == cluster}
    if not keys:
        raise DiscoveryError(f"the collection {str(root)!r} has no cluster {cluster} "
                             f"(clusters: {sorted({c for c in ids if c is not None and c >= 0})}).")
    obs = read_table(root, "observations")
    mask = [(r, t) in keys for r, t in zip(obs["recording"].to_pylist(), obs["track_id"].to_pylist(), strict=True)]
    return obs.filter(pa.array(mask))


def _frames(root: Path, rows: pa.Table, search: tuple[Path, ...]):
    """(recording, timestamp, RGB image, [(track_id, box)]) per frame with boxes, in time order."""
    by_frame: dict[tuple[str, str, int], list[tuple[int, tuple[float, ...]]]] = defaultdict(list)
    for r in rows.to_pylist():
        by_frame[(r["recording"], r["camera"], r["timestamp_ns"])].append(
            (r["track_id"], (r["x1"], r["y1"], r["x2"], r["y2"])))
    for recording in sorted({k[0] for k in by_frame}):
        path = find_recording(root, recording, search)
        with RecordingReader(path) as reader:
            for camera in sorted({k[1] for k in by_frame if k[0] == recording}):
                wanted = sorted(k[2] for k in by_frame if k[0] == recording and k[1] == camera)
                window = TimeWindow(start_ns=wanted[0], stop_ns=wanted[-1] + 1)
                for message in reader.messages([image_topic(camera)], window):
                    key = (recording, camera, message.log_time_ns)
                    if key in by_frame:
                        yield recording, message.log_time_ns, decode_image(message).to_array(), by_frame[key]


def _write_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), rgb[..., ::-1] if rgb.ndim == 3 else rgb):
        raise OSError(f"could not write {str(path)!r}")


def export_cluster(collection: str | os.PathLike[str], cluster: int, out: str | os.PathLike[str], *,
                   fmt: str = "coco", search: tuple[Path, ...] = ()) -> ExportResult:
    """Write cluster ``cluster`` of the collection as a ``coco`` or ``kitti`` dataset folder ``out``."""
    root, out = Path(collection), Path(out)
    if fmt not in FORMATS:
        raise DiscoveryError(f"unknown export format {fmt!r}; choose {' or '.join(FORMATS)}.")
    if out.exists():
        raise FileExistsError(f"{str(out)!r} exists; refusing to overwrite it")
    rows = _cluster_rows(root, cluster)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    name = f"cluster_{cluster}"
    images, annotations, frames_txt = [], [], []
    try:
        (tmp / ("images" if fmt == "coco" else "image_2")).mkdir(parents=True)
        if fmt == "kitti":
            (tmp / "label_2").mkdir()
        for index, (recording, ts, rgb, boxes) in enumerate(_frames(root, rows, search)):
            h, w = rgb.shape[:2]
            if fmt == "coco":
                file = f"{recording}_{ts}.png"
                _write_png(tmp / "images" / file, rgb)
                images.append({"id": index + 1, "file_name": f"images/{file}", "width": w, "height": h,
                               "recording": recording, "timestamp_ns": ts})
                for tid, (x1, y1, x2, y2) in boxes:
                    annotations.append({"id": len(annotations) + 1, "image_id": index + 1, "category_id": 1,
                                        "bbox": [x1, y1, x2 - x1, y2 - y1], "area": (x2 - x1) * (y2 - y1),
                                        "iscrowd": 0, "track_id": tid, "recording": recording})
            else:
                _write_png(tmp / "image_2" / f"{index:06d}.png", rgb)
                lines = [f"{name} 0.00 0 -10 {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} -1 -1 -1 -1000 -1000 -1000 -10"
                         for _, (x1, y1, x2, y2) in boxes]
                (tmp / "label_2" / f"{index:06d}.txt").write_text("\n".join(lines) + "\n")
                frames_txt.append(f"{index:06d} {recording} {ts}")
                annotations.extend(boxes)
        if fmt == "coco":
            data = {"images": images, "annotations": annotations,
                    "categories": [{"id": 1, "name": name, "supercategory": "discovered"}]}
            (tmp / "annotations.json").write_text(json.dumps(data))
        else:
            (tmp / "frames.txt").write_text("\n".join(frames_txt) + "\n")
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    n_images = len(images) if fmt == "coco" else len(frames_txt)
    tracks = len({(r, t) for r, t in zip(rows["recording"].to_pylist(), rows["track_id"].to_pylist(), strict=True)})
    return ExportResult(out=out, images=n_images, boxes=len(annotations), tracks=tracks)
