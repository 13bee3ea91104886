"""Cluster galleries: one PNG row of sample crops per cluster (members sorted by membership
probability, most typical first, like the paper's figures), an overview PNG of all rows, and an
HTML page listing every cluster with its size and, where ground truth is known, its majority label.
"""

from __future__ import annotations

import html
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.core.atomic import replaced_when_done

__all__ = ["ClusterInfo", "cluster_infos", "write_galleries"]


@dataclass(frozen=True, kw_only=True)
class ClusterInfo:
    """One cluster: id, size, majority ground-truth label and its share (None without GT)."""

    cluster_id: int
    size: int
    label: str | None = None
    share: float | None = None


def cluster_infos(labels: npt.NDArray[np.int64], gt: npt.NDArray[np.str_] | None = None) -> list[ClusterInfo]:
    """Clusters by decreasing size (noise, -1, excluded)."""
    out = []
    for cid in sorted(set(labels.tolist()) - {-1}):
        members = labels == cid
        label = share = None
        if gt is not None:
            (label, count), = Counter(gt[members].tolist()).most_common(1)
            share = count / int(members.sum())
        out.append(ClusterInfo(cluster_id=int(cid), size=int(members.sum()), label=label, share=share))
    return sorted(out, key=lambda c: (-c.size, c.cluster_id))


def _save_png(image: npt.NDArray[np.uint8], path: Path) -> None:
    import cv2

    tmp = path.with_name(f".{path.stem}.partial-{os.getpid()}.png")
    try:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(image[..., ::-1])):
            raise OSError(f"could not write {str(path)!r}")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _row(crops: npt.NDArray[np.uint8], count: int, tile: int) -> npt.NDArray[np.uint8]:
    import cv2

    row = np.full((tile, count * (tile + 2), 3), 255, np.uint8)
    for i, crop in enumerate(crops[:count]):
        row[:, i * (tile + 2):i * (tile + 2) + tile] = cv2.resize(crop, (tile, tile), interpolation=cv2.INTER_AREA)
    return row


def _caption(row: npt.NDArray[np.uint8], text: str) -> npt.NDArray[np.uint8]:
    import cv2

    band = np.full((16, row.shape[1], 3), 255, np.uint8)
    cv2.putText(band, text, (2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([band, row])


def write_galleries(out: str | os.PathLike[str], track_crops: npt.NDArray[np.uint8], labels: npt.NDArray[np.int64],
                    probabilities: npt.NDArray[np.float64], gt: npt.NDArray[np.str_] | None = None, *,
                    per_row: int = 12, tile: int = 64, max_overview: int = 40) -> dict[int, str]:
    """Write ``out/galleries/cluster_NNN.png`` per cluster, ``out/galleries/overview.png`` and
    ``out/galleries/index.html``; ``track_crops`` (T, S, S, 3) is one representative crop per
    track. Returns cluster id -> PNG path relative to ``out``."""
    out = Path(out)
    folder = out / "galleries"
    folder.mkdir(parents=True, exist_ok=True)
    infos = cluster_infos(labels, gt)
    paths: dict[int, str] = {}
    overview = []
    for info in infos:
        members = np.flatnonzero(labels == info.cluster_id)
        members = members[np.argsort(-probabilities[members], kind="stable")]
        row = _row(track_crops[members], per_row, tile)
        name = f"cluster_{info.cluster_id:03d}.png"
        _save_png(row, folder / name)
        paths[info.cluster_id] = f"galleries/{name}"
        if len(overview) < max_overview:
            text = f"cluster {info.cluster_id}: {info.size} tracks"
            if info.label is not None:
                text += f", {info.label} {info.share:.0%}"
            overview.append(_caption(row, text))
    if overview:
        _save_png(np.concatenate(overview), folder / "overview.png")
    _write_html(folder / "index.html", infos, labels)
    return paths


def _write_html(path: Path, infos: list[ClusterInfo], labels: npt.NDArray[np.int64]) -> None:
    noise = int((labels < 0).sum())
    rows = []
    for info in infos:
        gt = "" if info.label is None else f"<td>{html.escape(info.label)}</td><td>{info.share:.0%}</td>"
        rows.append(f"<tr><td>{info.cluster_id}</td><td>{info.size}</td>{gt}"
                    f"<td><img src='cluster_{info.cluster_id:03d}.png'></td></tr>")
    head = "<th>majority label</th><th>share</th>" if infos and infos[0].label is not None else ""
    text = (f"<!doctype html><html><head><meta charset='utf-8'><title>fleetmine discovery clusters</title>"
            f"<style>body{{font-family:sans-serif}} td,th{{padding:2px 8px;text-align:left}}</style></head><body>"
            f"<h1>{len(infos)} clusters, {len(labels)} tracks, {noise} noise</h1>"
            f"<table><tr><th>cluster</th><th>tracks</th>{head}<th>members, most typical first</th></tr>"
            + "\n".join(rows) + "</table></body></html>")
    with replaced_when_done(path) as tmp:
        tmp.write_text(text)
