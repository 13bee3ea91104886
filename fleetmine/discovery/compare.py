"""The method comparison of the paper's Fig. 4 on a ground-truth-labelled set of tracks.

Triplet-HDBSCAN, RCNN-feature-HDBSCAN and colour-histogram-HDBSCAN (each feature clustered with
the same HDBSCAN settings: UMAP to 8-d, leaf selection by default), plus k-means and GMM on the
triplet embedding with k = the number of ground-truth classes, and ``triplet-hdbscan-plain``
(HDBSCAN with excess-of-mass selection on the 128-d embedding, the paper's set-up); every method swept over the outlier fractions, on all tracks and on the
tracks of classes the embedding never saw in training (``unseen``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleetmine.discovery.clustering import Clustering, cluster
from fleetmine.discovery.crops import TrackCrops
from fleetmine.discovery.embedders import make_embedder, representative
from fleetmine.discovery.evaluation import FRACTIONS, SweepPoint, outlier_sweep

__all__ = ["Comparison", "compare_methods"]

FEATURES = (("triplet", "triplet-small"), ("rcnn", "rcnn-feature"), ("colour", "colour-histogram"))


@dataclass(frozen=True, kw_only=True, eq=False)
class Comparison:
    points: tuple[SweepPoint, ...]
    clusterings: dict[str, Clustering]
    features: dict[str, npt.NDArray[np.float32]]
    chosen: npt.NDArray[np.int64]
    seconds: dict[str, float]


def compare_methods(crops: TrackCrops, *, unseen: npt.NDArray[np.bool_], weights: Path | None = None,
                    min_cluster_size: int = 14, min_samples: int = 14, method: str = "auto", seed: int = 0,
                    reduce: str = "umap", selection: str = "leaf", fractions: Sequence[float] = FRACTIONS) -> Comparison:
    """Sweep every method over ``fractions`` against ``crops.labels`` (the ground truth)."""
    gt = crops.labels
    k = len(set(gt.tolist()))
    feats: dict[str, npt.NDArray[np.float32]] = {}
    seconds: dict[str, float] = {}
    chosen = np.zeros(0, np.int64)
    for short, name in FEATURES:
        t0 = time.perf_counter()
        embedder = make_embedder(name, weights if short == "triplet" else None)
        rep, picked = representative(embedder.embed(crops.crops), crops.owner, len(crops))
        feats[short] = rep
        if short == "triplet":
            chosen = picked
        seconds[f"embed.{short}"] = time.perf_counter() - t0
    runs = {f"{short}-hdbscan": (short, "hdbscan") for short, _ in FEATURES}
    runs |= {"triplet-kmeans": ("triplet", "kmeans"), "triplet-gmm": ("triplet", "gmm"),
             "triplet-hdbscan-plain": ("triplet", "plain")}
    clusterings: dict[str, Clustering] = {}
    points: list[SweepPoint] = []
    for label, (short, how) in runs.items():
        x = feats[short]
        if how == "plain":  # the paper's set-up: HDBSCAN (excess of mass) on the 128-d embedding itself
            result = cluster(x, method, min_cluster_size=min_cluster_size, min_samples=min_samples, seed=seed,
                             reduce="none", selection="eom")
        else:
            result = cluster(x, method if how == "hdbscan" else how, min_cluster_size=min_cluster_size,
                             min_samples=min_samples, k=k, seed=seed, reduce=reduce, selection=selection)
        clusterings[label] = result
        seconds[f"cluster.{label}"] = result.seconds
        points += outlier_sweep(gt, x, result, method=label, fractions=fractions)
        if unseen.any():
            points += outlier_sweep(gt, x, result, method=label, fractions=fractions, subset=unseen,
                                    subset_name="unseen")
    return Comparison(points=tuple(points), clusterings=clusterings, features=feats, chosen=chosen, seconds=seconds)
