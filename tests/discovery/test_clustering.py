"""HDBSCAN / k-means / GMM on seeded blobs; new points assigned without re-clustering agree
with a full re-clustering."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.datasets import make_blobs
from sklearn.metrics import adjusted_rand_score

from fleetmine.core.errors import DiscoveryError
from fleetmine.discovery.clustering import assign_new, cluster, cluster_hdbscan


def _blobs(n: int = 1200, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    x, y = make_blobs(n_samples=n, n_features=32, centers=8, cluster_std=1.0, center_box=(-8, 8), random_state=seed)
    return x.astype(np.float32), y


def test_exact_hdbscan_finds_the_blobs_with_glosh_scores() -> None:
    x, y = _blobs()
    r = cluster_hdbscan(x, min_cluster_size=14, min_samples=14, method="auto", reduce="none", selection="eom")
    assert r.method == "hdbscan" and r.n_clusters == 8
    core = r.labels >= 0
    assert adjusted_rand_score(y[core], r.labels[core]) > 0.99
    assert r.outlier_scores.shape == (len(x),) and np.isfinite(r.outlier_scores).all()
    assert ((r.probabilities >= 0) & (r.probabilities <= 1)).all()
    far = np.vstack([x, np.full((1, 32), 60.0, np.float32)])
    r2 = cluster_hdbscan(far, reduce="none", selection="eom")
    assert r2.outlier_scores[-1] == r2.outlier_scores.max()


@pytest.mark.parametrize("method", ["kmeans", "gmm"])
def test_baselines_label_every_point(method: str) -> None:
    x, y = _blobs()
    r = cluster(x, method, k=8, seed=0)
    assert r.noise == 0 and adjusted_rand_score(y, r.labels) > 0.95
    with pytest.raises(DiscoveryError, match="needs the number of clusters"):
        cluster(x, method)


def test_new_tracks_are_assigned_like_a_full_reclustering() -> None:
    x, _ = _blobs(1500, seed=11)
    rng = np.random.default_rng(0)
    order = rng.permutation(len(x))
    old, new = order[:1400], order[1400:]
    base = cluster_hdbscan(x[old], reduce="none", selection="eom")
    labels, proba = assign_new(base, x[new])
    full = cluster_hdbscan(x, reduce="none", selection="eom").labels
    # map the base clusters onto the full clustering through the 1400 shared points
    mapping = {c: np.bincount(full[old][base.labels == c] + 1).argmax() - 1 for c in set(base.labels.tolist()) - {-1}}
    mapped = np.array([mapping.get(c, -1) for c in labels])
    assigned = labels >= 0
    assert assigned.mean() > 0.9
    assert (mapped[assigned] == full[new][assigned]).mean() > 0.97
    assert ((proba >= 0) & (proba <= 1)).all()


def test_bad_input_is_refused() -> None:
    with pytest.raises(DiscoveryError, match="too few"):
        cluster_hdbscan(np.zeros((5, 3)))
    with pytest.raises(DiscoveryError, match="not finite"):
        cluster_hdbscan(np.full((50, 3), np.nan))
    with pytest.raises(DiscoveryError, match="cannot assign"):
        assign_new(cluster(np.random.default_rng(0).normal(size=(40, 3)), "kmeans", k=2), np.zeros((1, 3)))


@pytest.mark.slow
def test_fast_path_agrees_with_exact_and_assigns() -> None:
    x, _ = _blobs(3000, seed=5)
    exact = cluster_hdbscan(x, method="hdbscan", reduce="none", selection="eom")
    fast = cluster_hdbscan(x, method="fast-hdbscan", reduce="none", selection="eom")
    assert fast.method == "fast-hdbscan" and fast.n_clusters == exact.n_clusters
    assert adjusted_rand_score(exact.labels, fast.labels) > 0.95
    assert np.corrcoef(exact.outlier_scores, fast.outlier_scores)[0, 1] > 0.8
    labels, _ = assign_new(fast, x[:50])
    assert (labels == fast.labels[:50]).mean() > 0.9


@pytest.mark.slow  # UMAP's numba JIT: ~20-90 s in a fresh process
def test_umap_leaf_path_assigns_through_the_reducer() -> None:
    x, y = _blobs(600, seed=2)
    r = cluster_hdbscan(x, reduce="umap", selection="leaf")
    assert r.space is not None and r.space.shape == (600, 8)
    core = r.labels >= 0
    assert adjusted_rand_score(y[core], r.labels[core]) > 0.9
    labels, _ = assign_new(r, x[:40])
    assert (labels == r.labels[:40]).mean() > 0.9
