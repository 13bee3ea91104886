"""The outlier-sweep metric on hand-built cases (expected values written as arithmetic)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleetmine.discovery.clustering import Clustering
from fleetmine.discovery.evaluation import force_assign, outlier_order, outlier_sweep, sweep_table


def _c(method: str, labels: list[int], scores: list[float]) -> Clustering:
    return Clustering(method=method, labels=np.array(labels), probabilities=np.ones(len(labels)),
                      outlier_scores=np.array(scores, float), seconds=0.0)


def ent(*p: float) -> float:
    return -sum(q * math.log(q) for q in p if q > 0)


def test_sweep_drops_the_most_outlying_points_first() -> None:
    # 3 a's and 3 b's; the b at index 3 sits in cluster 0 and is the most outlying point.
    y = np.array(["a", "a", "a", "b", "b", "b"])
    x = np.array([[0.0], [0.1], [0.2], [0.3], [10.0], [10.1]])
    result = _c("kmeans", [0, 0, 0, 0, 1, 1], [0.1, 0.2, 0.1, 5.0, 0.1, 0.3])
    points = outlier_sweep(y, x, result, fractions=(0.0, 1 / 6, 0.5))
    p0, p1, p5 = points
    h_c, h_k = ent(1 / 2, 1 / 2), ent(4 / 6, 2 / 6)
    assert p0.homogeneity == pytest.approx(1 - (4 / 6) * ent(3 / 4, 1 / 4) / h_c)
    assert p0.completeness == pytest.approx(1 - (3 / 6) * ent(1 / 3, 2 / 3) / h_k)
    assert p0.points == 6
    assert (p1.points, p1.homogeneity, p1.completeness, p1.ami) == (5, pytest.approx(1), pytest.approx(1), pytest.approx(1))
    # 50 %: the three most outlying (indices 3, 5, then the first of the 0.2 ties, index 1) leave 0, 2, 4
    assert p5.points == 3 and p5.homogeneity == pytest.approx(1)


def test_surviving_noise_is_assigned_to_the_nearest_cluster() -> None:
    x = np.array([[0.0], [0.1], [0.2], [9.0], [10.0], [10.1], [10.2]])
    labels = np.array([0, 0, 0, -1, 1, 1, 1])
    assert force_assign(x, labels).tolist() == [0, 0, 0, 1, 1, 1, 1]
    assert force_assign(x, np.full(7, -1)).tolist() == [0] * 7


def test_hdbscan_ranks_noise_before_glosh() -> None:
    # the noise point (index 3) has a low GLOSH score but is left out first
    result = _c("hdbscan", [0, 0, 0, -1, 1, 1, 1], [0.9, 0.1, 0.2, 0.05, 0.3, 0.1, 0.1])
    assert outlier_order(result).tolist()[-2:] == [0, 3]
    y = np.array(["a", "a", "a", "b", "b", "b", "b"])
    x = np.array([[0.0], [0.1], [0.2], [0.3], [10.0], [10.1], [10.2]])
    at0, at1 = outlier_sweep(y, x, result, fractions=(0.0, 1 / 7))
    assert at0.homogeneity < 1.0  # the noise b is forced into cluster 0 (nearest)
    assert at1.points == 6 and at1.homogeneity == pytest.approx(1.0)


def test_subset_sweep_and_table() -> None:
    y = np.array(["a", "a", "u", "u", "u", "a"])
    x = np.arange(6, dtype=float)[:, None]
    result = _c("gmm", [0, 0, 1, 1, 1, 0], [0, 0, 0, 0, 0, 0])
    pts = outlier_sweep(y, x, result, subset=y == "u", subset_name="unseen", fractions=(0.0,))
    assert pts[0].points == 3 and pts[0].subset == "unseen"
    assert sweep_table(pts, "homogeneity", "unseen") == [["method", "0%"], ["gmm", "1.000"]]
