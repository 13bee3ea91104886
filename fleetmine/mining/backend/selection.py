"""Near-online per-frame selection of tracklets (tracking.md 2.7).

For frame t the candidates are the tracklets with a state at t. The selection maximises
``m^T Q m`` over ``m in {0, 1}^n`` with CAMOT's potentials over the window ``[t - W/2, t + W/2]``:

* ``Q_ii = sum_i exp(-|t - t_i| / tau) (w1 objectness_i + w2 association_i) - e1`` over inliers;
* ``Q_ij = -0.5 e2 sum_s maskIoU(i@s, j@s)`` over the common inlier frames s in the window.

The solver is CAMOT's greedy multi-branch search: at depth k rank the remaining candidates by
their marginal gain ``Q_jj + 2 sum_{selected s} Q_js``, recurse into the best ``b_k`` positive
ones and keep the best energy seen. ``brute_force`` is the exact reference for small problems.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from fleetmine.core.errors import MiningError
from fleetmine.mining.config import SelectionConfig
from fleetmine.mining.backend.tracklets import Tracklet, TrackletTracker

__all__ = ["brute_force", "camot_branching", "component_search", "energy", "glued_factors", "multi_branch_search", "overlap_components",
           "pairwise_matrix", "select_frame"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def energy(q: FloatArray, m: BoolArray) -> float:
    """``m^T Q m``."""
    x = np.asarray(m, dtype=np.float64)
    return float(x @ q @ x)


def camot_branching(n: int) -> tuple[int, ...]:
    """CAMOT's size-dependent branching factors (then 1 at every further depth)."""
    if n < 50:
        return (50, 50, 5, 2, 1, 1)
    if n < 70:
        return (70, 25, 5, 2, 1, 1)
    if n < 100:
        return (50, 20, 5, 2, 1, 1)
    if n < 250:
        return (50, 10, 5, 2, 1, 1)
    return (50, 5, 5, 2, 1, 1)


def multi_branch_search(q: FloatArray, branching: Sequence[int]) -> tuple[BoolArray, float]:
    """Greedy multi-branch maximisation of ``m^T Q m`` for a symmetric Q.

    Returns the best selection found and its energy (0 for the empty selection).
    """
    q = np.asarray(q, dtype=np.float64)
    n = q.shape[0]
    if q.shape != (n, n):
        raise MiningError(f"selection matrix must be square, not of shape {q.shape}.")
    best: list = [np.zeros(n, bool), 0.0]
    if n == 0:
        return best[0], best[1]
    seen: set[frozenset[int]] = set()
    columns = np.ascontiguousarray((2.0 * q).T)  # columns[j] = 2 q[:, j], one contiguous row per candidate

    def expand(chosen: list[int], gains: FloatArray, value: float, depth: int) -> None:
        if value > best[1] + 1e-12:
            selected = np.zeros(n, bool)
            selected[chosen] = True
            best[0], best[1] = selected, value
        width = branching[depth] if depth < len(branching) else 1
        masked = gains.copy()
        masked[chosen] = -np.inf
        # the best ``width`` by gain, ties by index (argmax: the first maximum, as the stable sort gives it)
        order = [int(np.argmax(masked))] if width == 1 else np.argsort(-masked, kind="stable")[:width].tolist()
        for j, gain in zip(order, masked[order].tolist(), strict=True):
            if gain <= 0:
                break
            key = frozenset([*chosen, j])
            if key in seen:
                continue
            seen.add(key)
            expand([*chosen, j], gains + columns[j], value + gain, depth + 1)

    expand([], np.diag(q).copy(), 0.0, 0)
    return best[0], best[1]


def brute_force(q: FloatArray) -> tuple[BoolArray, float]:
    """Exact maximum of ``m^T Q m`` by enumeration (n <= 16)."""
    n = q.shape[0]
    if n > 16:
        raise MiningError(f"brute force selection is limited to 16 candidates, not {n}.")
    best_m, best_e = np.zeros(n, bool), 0.0
    for bits in itertools.product((False, True), repeat=n):
        m = np.array(bits, bool)
        e = energy(q, m)
        if e > best_e + 1e-12:
            best_m, best_e = m, e
    return best_m, best_e


def pairwise_matrix(candidates: Sequence[Tracklet], t: int, tracker: TrackletTracker,
                    config: SelectionConfig) -> FloatArray:
    """(n, n) ``-0.5 e2 sum_s maskIoU`` over the common inlier frames in the window, zero diagonal."""
    n, half = len(candidates), config.window // 2
    q = np.zeros((n, n))
    for s in range(t - half, t + half + 1):
        ctx = tracker.contexts.get(s)
        if ctx is None:
            continue
        idx = np.array([c.frames[s].obs if s in c.frames else -1 for c in candidates])
        present = np.flatnonzero(idx >= 0)
        if len(present) < 2:
            continue
        sub = idx[present]
        q[np.ix_(present, present)] += ctx.iou_submatrix(sub)
    np.fill_diagonal(q, 0.0)
    return -0.5 * config.e2 * q


def glued_factors(candidates: Sequence[Tracklet], t: int, tracker: TrackletTracker,
                  config: SelectionConfig) -> FloatArray:
    """(n,) unary factors: ``glued_unary`` for a tracklet whose inliers in the window were glued
    proposals (split into two neighbours, ``frontend/glued.py``) in more than ``glued_fraction`` of
    their frames, else 1. Such a tracklet follows two objects; its sides' tracklets take native,
    lower-scoring proposals where the split did not fire, so its unary tops theirs, and the overlap
    term lets only one win. A tracklet split only now and then (a spurious step) keeps its unary."""
    factors = np.ones(len(candidates))
    if config.glued_unary == 1.0:
        return factors
    half = config.window // 2
    for k, c in enumerate(candidates):
        glued = total = 0
        for s, f in c.frames.items():
            ctx = tracker.contexts.get(s)
            if f.obs < 0 or abs(s - t) > half or ctx is None:
                continue
            total += 1
            glued += ctx.observations[f.obs].glued
        if total and glued > config.glued_fraction * total:
            factors[k] = config.glued_unary
    return factors


def select_frame(candidates: Sequence[Tracklet], t: int, tracker: TrackletTracker,
                 config: SelectionConfig, *, components: bool = False) -> tuple[list[Tracklet], FloatArray]:
    """The tracklets selected at frame t and the unary (with offset) of every candidate; with
    ``components`` (and ``config.components``), each connected component of the overlap graph is
    searched on its own (``component_search``)."""
    if not candidates:
        return [], np.zeros(0)
    unary = np.array([tracker.unary(c, t) for c in candidates]) * glued_factors(candidates, t, tracker, config) - config.e1
    q = pairwise_matrix(candidates, t, tracker, config)
    q[np.diag_indices_from(q)] = unary
    positive = np.flatnonzero(unary > 0)
    if len(positive) == 0:
        return [], unary
    sub = q[np.ix_(positive, positive)]  # a negative unary never helps: pairwise terms are <= 0
    if components and config.components:
        m = component_search(sub, config)
    else:
        branching = camot_branching(len(positive)) if config.full_camot_branching else config.branching
        m, _ = multi_branch_search(sub, branching)
    return [candidates[i] for i in positive[m]], unary


def overlap_components(q: FloatArray) -> list[npt.NDArray[np.intp]]:
    """The index sets of the connected components of the graph with an edge where ``q[i, j] != 0`` (i != j),
    in order of their first member."""
    from scipy.sparse.csgraph import connected_components

    if q.shape[0] == 0:
        return []
    linked = q != 0
    np.fill_diagonal(linked, False)
    count, label = connected_components(linked, directed=False)
    return [np.flatnonzero(label == k) for k in range(count)]


def component_search(q: FloatArray, config: SelectionConfig) -> BoolArray:
    """``multi_branch_search`` on each connected component of the overlap graph (``overlap_components``)
    on its own. ``m^T Q m`` is the sum of the components' energies, so their maxima add up; searched
    together, the branching (10, 5, 2, then 1) is spent on the first candidates by gain whatever
    component they lie in, and a choice between two overlapping tracklets deeper down is greedy
    (RobotCar: a glued car-and-van tracklet taken over the van's and the car's own, which together
    score more)."""
    m = np.zeros(q.shape[0], bool)
    for members in overlap_components(q):
        if len(members) == 1:
            m[members] = q[members[0], members[0]] > 0
            continue
        sub = q[np.ix_(members, members)]
        branching = camot_branching(len(members)) if config.full_camot_branching else config.branching
        chosen, _ = multi_branch_search(sub, branching)
        m[members[chosen]] = True
    return m
