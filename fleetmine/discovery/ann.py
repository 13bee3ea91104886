"""Approximate nearest neighbours for large collections (faiss-cpu), with an exact fallback.

``VectorIndex`` answers k-nearest-neighbour queries over (N, D) float32 vectors, by inner
product (``metric="ip"``, cosine on L2-normalised vectors) or squared L2 (``metric="l2"``):

* below ``ann_min`` rows (20k by default) or without faiss: exact (one matrix product);
* above: a faiss inverted-file index (``IndexIVFFlat``, ``nlist`` ~ 2 sqrt(N) centroids, k-means
  of 10 iterations on 40 points per centroid, ``nprobe`` lists scanned per query, 32 by default). New
  vectors are ``add``-ed without retraining, so the index grows as logs stream in.

``assign_knn`` assigns new points to an existing clustering by their k nearest clustered
neighbours in the embedding space (a weighted vote; noise wins when most neighbours are noise).
It needs no UMAP transform and no HDBSCAN prediction data, so it stays fast at 100k+ tracks.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import DiscoveryError

__all__ = ["ANN_MIN", "VectorIndex", "assign_knn", "core_distances", "faiss_available"]

ANN_MIN = 20_000


def faiss_available() -> bool:
    try:
        import faiss  # noqa: F401 - whether it imports is the question
    except ImportError:
        return False
    return True


def _threads() -> None:
    import faiss

    faiss.omp_set_num_threads(int(os.environ.get("FLEETMINE_ANN_THREADS", "2")))


@dataclass(eq=False)
class VectorIndex:
    """k-NN over vectors; ``kind`` is ``exact`` or ``ivf`` (see the module doc)."""

    metric: str
    kind: str
    vectors: npt.NDArray[np.float32]
    faiss_index: Any = None
    nprobe: int = 32
    seconds: dict[str, float] = field(default_factory=dict)

    @classmethod
    def build(cls, vectors: npt.NDArray[np.floating], *, metric: str = "ip", ann_min: int = ANN_MIN,
              nprobe: int = 32, seed: int = 0) -> VectorIndex:
        import time

        if metric not in ("ip", "l2"):
            raise DiscoveryError(f"unknown index metric {metric!r}; use ip or l2.")
        x = np.ascontiguousarray(vectors, np.float32)
        if x.ndim != 2 or len(x) == 0:
            raise DiscoveryError(f"an index needs (N, D) vectors with N > 0, not shape {x.shape}.")
        if len(x) < ann_min or not faiss_available():
            return cls(metric=metric, kind="exact", vectors=x, nprobe=nprobe)
        import faiss

        _threads()
        t0 = time.perf_counter()
        d = x.shape[1]
        nlist = max(1, int(min(max(2 * math.sqrt(len(x)), 16), len(x) // 39)))
        kind = faiss.METRIC_INNER_PRODUCT if metric == "ip" else faiss.METRIC_L2
        quantizer = faiss.IndexFlatIP(d) if metric == "ip" else faiss.IndexFlatL2(d)
        index = faiss.IndexIVFFlat(quantizer, d, nlist, kind)
        rng = np.random.default_rng(seed)
        train = x[rng.choice(len(x), min(len(x), 40 * nlist), replace=False)]
        index.cp.niter = 10
        index.train(train)
        t1 = time.perf_counter()
        index.add(x)
        return cls(metric=metric, kind="ivf", vectors=x, faiss_index=index, nprobe=nprobe,
                   seconds={"train": t1 - t0, "add": time.perf_counter() - t1})

    def __len__(self) -> int:
        return int(self.faiss_index.ntotal) if self.faiss_index is not None else len(self.vectors)

    def add(self, vectors: npt.NDArray[np.floating]) -> None:
        """Append rows (their indices continue after the existing ones); no retraining."""
        x = np.ascontiguousarray(vectors, np.float32)
        if self.faiss_index is not None:
            self.faiss_index.add(x)
        self.vectors = np.concatenate([self.vectors, x])

    def search(self, queries: npt.NDArray[np.floating], k: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
        """(Q, k) indices and scores, best first: inner products (ip) or squared distances (l2);
        missing neighbours (an IVF probe that found fewer than k) are -1."""
        q = np.ascontiguousarray(np.atleast_2d(queries), np.float32)
        k = min(k, len(self))
        if self.faiss_index is not None:
            _threads()
            self.faiss_index.nprobe = max(1, min(self.nprobe, self.faiss_index.nlist))
            scores, idx = self.faiss_index.search(q, k)
            return idx.astype(np.int64), scores
        if len(q) > 256:  # bounded memory: (256, N) scores at a time
            parts = [self.search(q[i:i + 256], k) for i in range(0, len(q), 256)]
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        if self.metric == "ip":
            s = q @ self.vectors.T
        else:
            s = -((q * q).sum(1)[:, None] - 2 * q @ self.vectors.T + (self.vectors * self.vectors).sum(1)[None])
        top = np.argpartition(-s, k - 1, axis=1)[:, :k]
        part = np.take_along_axis(s, top, 1)
        order = np.argsort(-part, axis=1, kind="stable")
        idx, best = np.take_along_axis(top, order, 1), np.take_along_axis(part, order, 1)
        return idx.astype(np.int64), (best if self.metric == "ip" else -best).astype(np.float32)

    def save(self, path: Path) -> None:
        """The faiss part (``path``), when there is one; the vectors are the caller's to keep."""
        if self.faiss_index is not None:
            import faiss

            tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
            path.parent.mkdir(parents=True, exist_ok=True)
            try:
                faiss.write_index(self.faiss_index, str(tmp))
                os.replace(tmp, path)
            finally:
                tmp.unlink(missing_ok=True)

    @classmethod
    def load(cls, path: Path, vectors: npt.NDArray[np.float32] | None = None, *, metric: str = "ip",
             nprobe: int = 32) -> VectorIndex:
        """A saved faiss index; ``vectors`` (its rows, when the caller has them) are checked against it."""
        import faiss

        try:
            index = faiss.read_index(str(path))
        except RuntimeError as err:
            raise DiscoveryError(f"the index {str(path)!r} cannot be read: {err}") from err
        if vectors is not None and (index.ntotal != len(vectors) or index.d != vectors.shape[1]):
            raise DiscoveryError(f"the index {str(path)!r} holds {index.ntotal} x {index.d} vectors, "
                                 f"not {vectors.shape}.")
        rows = vectors if vectors is not None else np.zeros((0, index.d), np.float32)
        return cls(metric=metric, kind="ivf", vectors=rows, faiss_index=index, nprobe=nprobe)


def core_distances(index: VectorIndex, x: npt.NDArray[np.floating], *, k: int = 15,
                   batch: int = 4096) -> npt.NDArray[np.float64]:
    """(N,) distance of each indexed point to its ``k``-th nearest neighbour (itself included),
    HDBSCAN's core distance with min_samples = k (L2 index)."""
    out = np.empty(len(x))
    for i in range(0, len(x), batch):
        _, d2 = index.search(x[i:i + batch], k)
        out[i:i + batch] = np.sqrt(np.maximum(d2[:, -1], 0.0))
    return out


def assign_knn(index: VectorIndex, labels: npt.NDArray[np.int64], probabilities: npt.NDArray[np.float64],
               x_new: npt.NDArray[np.floating], *, k: int = 15, core: npt.NDArray[np.float64] | None = None
               ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Labels (-1 = noise) and probabilities of new points from their ``k`` nearest clustered
    points (``index`` over those points, L2, rows aligned with ``labels``): each neighbour votes
    for its label with weight 1 / (1 + rank); the probability is the winner's share of the votes
    times its voters' mean membership probability. With ``core`` (the indexed points' core
    distances, ``core_distances``), a new point whose own core distance exceeds every core
    distance of its cluster's members (sparser than any of them) is noise."""
    if len(index) != len(labels):
        raise DiscoveryError(f"the index holds {len(index)} points but {len(labels)} labels were given.")
    idx, d2 = index.search(x_new, k)
    valid = idx >= 0
    nb = np.where(valid, labels[np.maximum(idx, 0)], -2)
    nbp = np.where(valid, probabilities[np.maximum(idx, 0)], 0.0)
    weight = np.where(valid, 1.0 / (1.0 + np.arange(idx.shape[1]))[None, :], 0.0)
    same = nb[:, :, None] == nb[:, None, :]  # (Q, k, k): neighbours j and l carry the same label
    votes = (same * weight[:, None, :]).sum(-1)  # the votes of the label at position j
    votes = np.where(valid, votes + 1e-9 * (nb != -1), -np.inf)  # ties go to a cluster, not to noise
    best = np.argmax(votes, axis=1)
    rows = np.arange(len(idx))
    out = np.where(valid.any(1), nb[rows, best], -1).astype(np.int64)
    members = same[rows, best] & valid
    share = (weight * members).sum(1) / np.maximum(weight.sum(1), 1e-12)
    mean_p = (nbp * members).sum(1) / np.maximum(members.sum(1), 1)
    proba = np.where(out >= 0, share * mean_p, 0.0)
    if core is not None and (labels >= 0).any():
        top = np.full(int(labels.max()) + 1, -np.inf)
        np.maximum.at(top, labels[labels >= 0], core[labels >= 0])
        mine = np.sqrt(np.maximum(d2[:, max(k - 2, 0)], 0.0))  # k - 1 neighbours and the point itself
        sparse = (out >= 0) & (mine > top[np.maximum(out, 0)])
        out, proba = np.where(sparse, -1, out), np.where(sparse, 0.0, proba)
    return out, proba
