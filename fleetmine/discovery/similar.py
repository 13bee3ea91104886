"""Similarity search over a collection's track embeddings, with an index kept beside it.

The index (``<collection>/.discovery/index.npz``: the L2-normalised float32 embeddings and the
(recording, track id) keys) is brought up to date incrementally: rows of new tracks are appended,
the rest is reused (a changed or removed embedding rewrites it in table order). Up to 20k tracks,
or without faiss, queries are exact cosine nearest neighbours (one matrix-vector product); above,
a faiss inverted-file index (``.discovery/index.faiss``, ``fleetmine.discovery.ann``) answers
them, and new rows are added to it without retraining.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.core.collection import read_table
from fleetmine.core.errors import DiscoveryError
from fleetmine.discovery.ann import ANN_MIN, VectorIndex, faiss_available

__all__ = ["Neighbour", "TrackIndex", "nearest_tracks", "update_index"]

INDEX = Path(".discovery") / "index.npz"
ANN_INDEX = Path(".discovery") / "index.faiss"


@dataclass(frozen=True, kw_only=True)
class Neighbour:
    recording: str
    track_id: int
    similarity: float
    start_ns: int
    stop_ns: int
    label: str
    cluster_id: int | None


@dataclass(frozen=True, kw_only=True, eq=False)
class TrackIndex:
    recordings: npt.NDArray[np.str_]
    track_ids: npt.NDArray[np.int64]
    vectors: npt.NDArray[np.float32]
    ann: VectorIndex | None = None

    def query(self, vector: npt.NDArray[np.floating], k: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
        """Indices and cosine similarities of the ``k`` rows nearest ``vector``, best first."""
        q = np.asarray(vector, np.float32)
        q = q / max(float(np.linalg.norm(q)), 1e-12)
        if self.ann is not None:
            idx, sims = self.ann.search(q, k)
            keep = idx[0] >= 0
            return idx[0][keep], sims[0][keep]
        sims = self.vectors @ q
        k = min(k, len(sims))
        top = np.argpartition(-sims, k - 1)[:k]
        top = top[np.argsort(-sims[top], kind="stable")]
        return top, sims[top]


def _normalise(x: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    return (x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def update_index(collection: str | os.PathLike[str]) -> tuple[TrackIndex, int]:
    """The collection's index, updated for new or changed embeddings; (index, rows written)."""
    root = Path(collection)
    tracks = read_table(root, "tracks")
    emb = tracks["embedding"].to_pylist()
    keep = [i for i, e in enumerate(emb) if e is not None]
    if not keep:
        raise DiscoveryError(f"the collection {str(root)!r} has no embeddings; run fleetmine embed or discover first.")
    recs = np.asarray(tracks["recording"].to_pylist())[keep]
    tids = tracks["track_id"].to_numpy()[keep].astype(np.int64)
    vectors = _normalise(np.asarray([emb[i] for i in keep], np.float32))
    path = root / INDEX
    old_keys: list[tuple[str, int]] = []
    old_vecs = np.zeros((0, vectors.shape[1]), np.float32)
    if path.is_file():
        with np.load(path) as data:
            if data["vectors"].shape[1] == vectors.shape[1]:
                old_keys = [(str(r), int(t)) for r, t in zip(data["recordings"], data["track_ids"], strict=True)]
                old_vecs = data["vectors"]
    now = {(str(r), int(t)): i for i, (r, t) in enumerate(zip(recs, tids, strict=True))}
    pos = np.asarray([now.get(key, -1) for key in old_keys], np.int64)
    same = bool((pos >= 0).all() and np.allclose(old_vecs, vectors[pos], atol=1e-6)) if len(pos) else True
    if same:  # append-only: old rows keep their places, new tracks go to the end
        known = set(old_keys)
        new_rows = [i for i, key in enumerate(now) if key not in known]
        order = np.asarray([now[key] for key in old_keys] + new_rows, np.int64)
        appended = len(new_rows)
    else:
        order, appended = np.arange(len(recs)), -1
    recs, tids, vectors = recs[order], tids[order], vectors[order]
    changed = len(recs) if appended < 0 else appended
    if changed:
        _save_npz(path, recs, tids, vectors)
    ann = _ann_index(root / ANN_INDEX, vectors, appended if len(old_keys) else -1)
    return TrackIndex(recordings=recs, track_ids=tids, vectors=vectors, ann=ann), changed


def _save_npz(path: Path, recs: npt.NDArray[np.str_], tids: npt.NDArray[np.int64],
              vectors: npt.NDArray[np.float32]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}.npz")
    try:
        np.savez(tmp, recordings=recs, track_ids=tids, vectors=vectors)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _ann_index(path: Path, vectors: npt.NDArray[np.float32], appended: int) -> VectorIndex | None:
    """The faiss index of ``vectors`` (None below ANN_MIN rows or without faiss): loaded, with the
    ``appended`` last rows added when it holds the rest, else built afresh."""
    if len(vectors) < ANN_MIN or not faiss_available():
        path.unlink(missing_ok=True)
        return None
    if appended >= 0 and path.is_file():
        try:
            ann = VectorIndex.load(path, vectors[: len(vectors) - appended])
            if appended:
                ann.add(vectors[len(vectors) - appended:])
                ann.save(path)
            return ann
        except (DiscoveryError, RuntimeError):
            pass  # a stale or unreadable index is rebuilt
    ann = VectorIndex.build(vectors, metric="ip", ann_min=0)
    ann.save(path)
    return ann


def nearest_tracks(collection: str | os.PathLike[str], track_id: int, *, recording: str | None = None,
                   k: int = 10) -> list[Neighbour]:
    """The ``k`` tracks most similar to ``track_id`` (of ``recording``; needed when ids repeat)."""
    root = Path(collection)
    index, _ = update_index(root)
    hits = np.flatnonzero((index.track_ids == track_id) & ((index.recordings == recording) if recording else True))
    if len(hits) == 0:
        raise DiscoveryError(f"track {track_id} is not an embedded track of {str(root)!r}"
                             + (f" (recording {recording!r})." if recording else "."))
    if len(hits) > 1:
        raise DiscoveryError(f"track id {track_id} exists in several recordings "
                             f"({', '.join(sorted(set(index.recordings[hits].tolist())))}); pass --recording.")
    me = int(hits[0])
    top, sims = index.query(index.vectors[me], k + 1)
    tracks = read_table(root, "tracks")
    meta = {(r, t): (s, e, lab, c) for r, t, s, e, lab, c in zip(
        tracks["recording"].to_pylist(), tracks["track_id"].to_pylist(), tracks["start_ns"].to_pylist(),
        tracks["stop_ns"].to_pylist(), tracks["label"].to_pylist(), tracks["cluster_id"].to_pylist(), strict=True)}
    out = []
    for i, s in zip(top, sims, strict=True):
        if i == me:
            continue
        key = (str(index.recordings[i]), int(index.track_ids[i]))
        start, stop, label, cid = meta[key]
        out.append(Neighbour(recording=key[0], track_id=key[1], similarity=float(s), start_ns=start, stop_ns=stop,
                             label=label, cluster_id=cid))
    return out[:k]
