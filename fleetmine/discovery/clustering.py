"""Clustering the tracks' representative embeddings: HDBSCAN (exact or fast), k-means and GMM.

* ``hdbscan`` (exact, ``hdbscan.HDBSCAN`` with prediction data): GLOSH outlier scores and
  membership probabilities natively; O(N^2) in 128-d (10k points ~12 s on 2 cores).
* ``fast-hdbscan`` (``fast_hdbscan`` with a pynndescent kNN graph for d > 30; 100k x 128-d in
  ~10 s): approximate; GLOSH is computed from its condensed tree with ``hdbscan``'s tree code.
  Its first call in a fresh environment JIT-compiles for ~100 s (``warm_fast_path``).
* ``auto`` picks exact up to ``exact_limit`` points, fast above.
* ``reduce="umap"`` (default) first maps the embeddings to 8-d with UMAP (30 neighbours,
  min_dist 0), and ``selection="leaf"`` (default) takes the leaves of the condensed tree instead of
  the excess-of-mass selection. Measured on the tuning collection (synthetic seeds 0-23): plain
  128-d HDBSCAN (eom) found 2 clusters for 14 classes (homogeneity 0.05 at 30 % outliers), UMAP +
  leaf 15 (0.86). ``reduce="none", selection="eom"`` is the paper's plain set-up.
* ``kmeans`` / ``gmm`` (scikit-learn, k given): baselines; their outlier score is the distance
  to the centroid / the negative log-likelihood. Every point is in a cluster (no noise).

Outlier scores are "higher = more outlying"; noise points have label -1.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from types import SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import DiscoveryError

__all__ = ["CLUSTERERS", "Clustering", "assign_new", "cluster", "cluster_gmm", "cluster_hdbscan", "cluster_kmeans",
           "warm_fast_path"]

EXACT_LIMIT = 20_000


@dataclass(frozen=True, kw_only=True, eq=False)
class Clustering:
    """A hard labelling of N points (-1 = noise), (N,) probabilities in [0, 1], (N,) outlier scores
    (higher = more outlying); ``model`` keeps what ``assign_new`` needs (HDBSCAN only)."""

    method: str
    labels: npt.NDArray[np.int64]
    probabilities: npt.NDArray[np.float64]
    outlier_scores: npt.NDArray[np.float64]
    seconds: float
    model: Any = None
    space: npt.NDArray[np.float64] | None = None
    """the coordinates that were clustered (the UMAP space when reduced), for nearest-neighbour steps"""

    @property
    def n_clusters(self) -> int:
        return int(len(set(self.labels.tolist()) - {-1}))

    @property
    def noise(self) -> int:
        return int((self.labels < 0).sum())


def _check(x: npt.NDArray[np.floating]) -> npt.NDArray[np.float64]:
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise DiscoveryError(f"clustering needs an (N, D) array of embeddings with N > 0, not shape {x.shape}.")
    if not np.isfinite(x).all():
        raise DiscoveryError("some embeddings are not finite (NaN or inf); embed the tracks again.")
    return x


def _exact(x: npt.NDArray[np.float64], min_cluster_size: int, min_samples: int, selection: str) -> Clustering:
    import hdbscan

    t0 = time.perf_counter()
    model = hdbscan.HDBSCAN(min_cluster_size=min_cluster_size, min_samples=min_samples, prediction_data=True,
                            cluster_selection_method=selection, core_dist_n_jobs=1).fit(x)
    scores = np.nan_to_num(np.asarray(model.outlier_scores_, np.float64), nan=1.0)
    return Clustering(method="hdbscan", labels=model.labels_.astype(np.int64),
                      probabilities=model.probabilities_.astype(np.float64), outlier_scores=scores,
                      seconds=time.perf_counter() - t0, model=model)


def _fast(x: npt.NDArray[np.float64], min_cluster_size: int, min_samples: int, selection: str) -> Clustering:
    import fast_hdbscan
    from hdbscan._hdbscan_tree import outlier_scores

    t0 = time.perf_counter()
    model = fast_hdbscan.HDBSCAN(min_cluster_size=min_cluster_size, min_samples=min_samples,
                                 cluster_selection_method=selection).fit(x.astype(np.float32))
    scores = np.nan_to_num(np.asarray(outlier_scores(model.condensed_tree_._raw_tree), np.float64), nan=1.0)
    return Clustering(method="fast-hdbscan", labels=model.labels_.astype(np.int64),
                      probabilities=np.asarray(model.probabilities_, np.float64), outlier_scores=scores,
                      seconds=time.perf_counter() - t0, model=SimpleNamespace(fast=model, data=x.astype(np.float32),
                                                                                min_samples=min_samples,
                                                                                min_cluster_size=min_cluster_size))


REDUCE_DIM, REDUCE_NEIGHBOURS = 8, 30


def _reduce(x: npt.NDArray[np.float64], seed: int) -> tuple[npt.NDArray[np.float64], Any]:
    import umap

    n_neighbors = min(REDUCE_NEIGHBOURS, len(x) - 1)
    model = umap.UMAP(n_components=min(REDUCE_DIM, len(x) - 2), n_neighbors=n_neighbors, min_dist=0.0,
                      random_state=seed, n_jobs=1, compatibility_layout=True)
    return model.fit_transform(x).astype(np.float64), model


def cluster_hdbscan(x: npt.NDArray[np.floating], *, min_cluster_size: int = 14, min_samples: int | None = 14,
                    method: str = "auto", exact_limit: int = EXACT_LIMIT, reduce: str = "umap",
                    selection: str = "leaf", seed: int = 0) -> Clustering:
    """HDBSCAN of (N, D) points; ``method`` is ``auto``, ``hdbscan`` (exact) or ``fast-hdbscan``;
    ``reduce`` ``umap`` or ``none``; ``selection`` ``leaf`` or ``eom``."""
    x = _check(x)
    samples = min_cluster_size if min_samples is None else min_samples
    if len(x) <= max(min_cluster_size, samples):
        raise DiscoveryError(f"{len(x)} tracks are too few for HDBSCAN with min_cluster_size={min_cluster_size}.")
    if method == "auto":
        method = "hdbscan" if len(x) <= exact_limit else "fast-hdbscan"
    if method not in ("hdbscan", "fast-hdbscan"):
        raise DiscoveryError(f"unknown HDBSCAN method {method!r}; choose auto, hdbscan or fast-hdbscan.")
    if reduce not in ("umap", "none") or selection not in ("leaf", "eom"):
        raise DiscoveryError(f"reduce must be umap or none and selection leaf or eom, not {reduce!r} / {selection!r}.")
    t0 = time.perf_counter()
    space, reducer = _reduce(x, seed) if reduce == "umap" else (x, None)
    result = (_exact if method == "hdbscan" else _fast)(space, min_cluster_size, samples, selection)
    model = SimpleNamespace(hdbscan=result.model, reducer=reducer)
    return replace(result, seconds=time.perf_counter() - t0, model=model, space=space)


def cluster_kmeans(x: npt.NDArray[np.floating], k: int, *, seed: int = 0) -> Clustering:
    from sklearn.cluster import KMeans

    x = _check(x)
    t0 = time.perf_counter()
    model = KMeans(n_clusters=k, n_init=4, random_state=seed).fit(x)
    dist = np.linalg.norm(x - model.cluster_centers_[model.labels_], axis=1)
    return Clustering(method="kmeans", labels=model.labels_.astype(np.int64), probabilities=np.ones(len(x)),
                      outlier_scores=dist, seconds=time.perf_counter() - t0)


def cluster_gmm(x: npt.NDArray[np.floating], k: int, *, seed: int = 0) -> Clustering:
    from sklearn.mixture import GaussianMixture

    x = _check(x)
    t0 = time.perf_counter()
    model = GaussianMixture(n_components=k, covariance_type="diag", reg_covar=1e-4, random_state=seed).fit(x)
    proba = model.predict_proba(x)
    return Clustering(method="gmm", labels=proba.argmax(1).astype(np.int64), probabilities=proba.max(1),
                      outlier_scores=-model.score_samples(x), seconds=time.perf_counter() - t0)


CLUSTERERS = ("auto", "hdbscan", "fast-hdbscan", "kmeans", "gmm")


def cluster(x: npt.NDArray[np.floating], method: str = "auto", *, min_cluster_size: int = 14,
            min_samples: int | None = 14, k: int | None = None, seed: int = 0, reduce: str = "umap",
            selection: str = "leaf") -> Clustering:
    """One entry point for every method of CLUSTERERS (``k`` for kmeans / gmm)."""
    if method in ("kmeans", "gmm"):
        if not k or k < 1:
            raise DiscoveryError(f"{method} needs the number of clusters k.")
        return (cluster_kmeans if method == "kmeans" else cluster_gmm)(x, k, seed=seed)
    return cluster_hdbscan(x, min_cluster_size=min_cluster_size, min_samples=min_samples, method=method,
                           reduce=reduce, selection=selection, seed=seed)


def assign_new(result: Clustering, x_new: npt.NDArray[np.floating]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Labels (-1 = noise) and probabilities of new points in an existing HDBSCAN clustering,
    without re-clustering (``hdbscan.approximate_predict``; for the fast path through a shim
    carrying its condensed tree, as research/discovery.md 1.2 describes)."""
    import hdbscan
    from hdbscan.prediction import PredictionData

    x_new = _check(x_new)
    if result.model is None:
        raise DiscoveryError(f"a {result.method} clustering cannot assign new points; use HDBSCAN.")
    if result.model.reducer is not None:
        x_new = result.model.reducer.transform(x_new).astype(np.float64)
    model = result.model.hdbscan
    if isinstance(model, SimpleNamespace):
        if not hasattr(model, "prediction_data_"):
            model.prediction_data_ = PredictionData(model.data.astype(np.float64), model.fast.condensed_tree_,
                                                    model.min_samples, tree_type="kdtree")
            model.condensed_tree_ = model.fast.condensed_tree_
        labels, proba = hdbscan.approximate_predict(model, x_new)
    else:
        labels, proba = hdbscan.approximate_predict(model, x_new)
    return np.asarray(labels, np.int64), np.asarray(proba, np.float64)


def warm_fast_path() -> float:
    """Run the fast path once on a small random set (compiles numba code); returns seconds."""
    t0 = time.perf_counter()
    x = np.random.default_rng(0).normal(size=(300, 64)).astype(np.float32)
    cluster_hdbscan(x, method="fast-hdbscan", reduce="none")
    return time.perf_counter() - t0
