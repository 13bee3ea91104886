"""Ground-truth classes for *mined* tracks: each mined track takes the class of the ground-truth
track it overlaps most, so that discovery can be evaluated on what the mining stage found.

A mined observation matches a ground-truth box of the same recording and timestamp when their
box IoU is at least ``iou`` (0.5); a mined track's ground-truth track is the one it matches in
most of its observed frames, accepted when that is at least ``coverage`` (50 %) of them. Tracks
without such a match (background, fragments, objects too small for the ground truth) are left
out of the evaluation collection and counted.
"""

from __future__ import annotations

import os
import shutil
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from fleetmine.core.collection import read_table
from fleetmine.core.errors import DiscoveryError

__all__ = ["MatchReport", "box_iou", "label_mined_tracks"]


@dataclass(frozen=True, kw_only=True)
class MatchReport:
    mined: int
    matched: int
    by_class: dict[str, int]
    mined_label_agrees: int
    """matched tracks whose mining label (known classes) or 'unknown' agrees with the GT class"""


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) IoU of x1 y1 x2 y2 boxes."""
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def _boxes(t: pa.Table) -> np.ndarray:
    return np.stack([t[c].to_numpy(zero_copy_only=False).astype(np.float64) for c in ("x1", "y1", "x2", "y2")], 1)


def _match_recording(mined: pa.Table, gt: pa.Table, iou: float) -> dict[int, Counter]:
    """mined track id -> Counter of matched GT track ids over its observed frames."""
    votes: dict[int, Counter] = defaultdict(Counter)
    gt_by_ts: dict[int, list[int]] = defaultdict(list)
    for i, ts in enumerate(gt["timestamp_ns"].to_pylist()):
        gt_by_ts[ts].append(i)
    gboxes, gids = _boxes(gt), gt["track_id"].to_numpy()
    mboxes, mids = _boxes(mined), mined["track_id"].to_numpy()
    m_by_ts: dict[int, list[int]] = defaultdict(list)
    for i, ts in enumerate(mined["timestamp_ns"].to_pylist()):
        m_by_ts[ts].append(i)
    for ts, rows in m_by_ts.items():
        for r in rows:
            votes[int(mids[r])]  # every observed mined track gets an entry
        cand = gt_by_ts.get(ts)
        if not cand:
            continue
        m = box_iou(mboxes[rows], gboxes[cand])
        for k, r in enumerate(rows):
            j = int(np.argmax(m[k]))
            if m[k, j] >= iou:
                votes[int(mids[r])][int(gids[cand[j]])] += 1
    return votes


def label_mined_tracks(mined: str | os.PathLike[str], gt: str | os.PathLike[str], out: str | os.PathLike[str], *,
                       iou: float = 0.5, coverage: float = 0.5, known_classes: tuple[str, ...] = ()) -> MatchReport:
    """Write ``out`` (a new collection): the matched mined tracks with ``label`` = their GT class,
    ``known`` = the class is in ``known_classes``; observations as mined."""
    mined, gt, out = Path(mined), Path(gt), Path(out)
    if out.exists():
        raise DiscoveryError(f"the output collection {str(out)!r} exists; remove it first.")
    m_obs, g_obs = read_table(mined, "observations"), read_table(gt, "observations")
    g_tracks = read_table(gt, "tracks")
    gt_class = {(r, int(t)): c for r, t, c in zip(g_tracks["recording"].to_pylist(), g_tracks["track_id"].to_pylist(),
                                                   g_tracks["label"].to_pylist(), strict=True)}
    m_obs = m_obs.filter(pc.fill_null(m_obs["observed"], True))
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    mined_n = matched_n = agrees = 0
    by_class: Counter = Counter()
    try:
        for part in sorted((mined / "tracks").glob("recording=*/part-0.parquet")):
            rec = part.parent.name.split("=", 1)[1]
            tracks = pq.read_table(part)
            mo = m_obs.filter(pc.equal(m_obs["recording"], rec))
            go = g_obs.filter(pc.equal(g_obs["recording"], rec))
            votes = _match_recording(mo, go, iou)
            keep, labels, known = [], [], []
            observed = Counter(mo["track_id"].to_pylist())
            for i, (tid, mlabel) in enumerate(zip(tracks["track_id"].to_pylist(), tracks["label"].to_pylist(),
                                                  strict=True)):
                mined_n += 1
                c = votes.get(int(tid), Counter())
                if not c:
                    continue
                g, hits = c.most_common(1)[0]
                if hits < coverage * observed[tid] or (rec, g) not in gt_class:
                    continue
                cls = gt_class[(rec, g)]
                keep.append(i)
                labels.append(cls)
                known.append(cls in known_classes)
                by_class[cls] += 1
                agrees += int(mlabel == cls or (mlabel == "unknown" and cls not in known_classes))
            matched_n += len(keep)
            if not keep:
                continue
            sel = tracks.take(pa.array(keep, pa.int64()))
            sel = sel.set_column(sel.column_names.index("label"), "label", pa.array(labels, pa.string()))
            sel = sel.set_column(sel.column_names.index("known"), "known", pa.array(known, pa.bool_()))
            for table, src in (("tracks", sel), ("observations", None)):
                dst = tmp / table / f"recording={rec}" / "part-0.parquet"
                dst.parent.mkdir(parents=True)
                if src is None:
                    shutil.copyfile(mined / table / f"recording={rec}" / "part-0.parquet", dst)
                else:
                    pq.write_table(src, dst, compression="zstd")
        if not matched_n:
            raise DiscoveryError(f"no mined track of {str(mined)!r} matches a ground-truth track of {str(gt)!r}.")
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return MatchReport(mined=mined_n, matched=matched_n, by_class=dict(by_class.most_common()), mined_label_agrees=agrees)
