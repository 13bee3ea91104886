"""Selection: the multi-branch search against brute force, and the CAMOT potentials."""

from __future__ import annotations

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.mining.selection import brute_force, camot_branching, energy, multi_branch_search


def random_problem(rng: np.random.Generator, n: int) -> np.ndarray:
    """CAMOT-shaped: unary in [-2, 4], sparse non-positive symmetric pairwise."""
    q = -rng.random((n, n)) * 3.0 * (rng.random((n, n)) < 0.4)
    q = (q + q.T) / 2.0
    q[np.diag_indices(n)] = rng.uniform(-2.0, 4.0, n)
    return q


def test_energy_is_mtqm() -> None:
    q = np.array([[2.0, -0.5], [-0.5, 1.0]])
    assert energy(q, np.array([True, True])) == 2.0 + 1.0 - 1.0
    assert energy(q, np.array([True, False])) == 2.0


@pytest.mark.parametrize("seed", range(4))
def test_full_branching_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(50):
        n = int(rng.integers(1, 11))
        q = random_problem(rng, n)
        _, exact = brute_force(q)
        m, found = multi_branch_search(q, camot_branching(n))
        assert found == pytest.approx(exact)
        assert energy(q, m) == pytest.approx(found)


def test_default_branching_is_near_exact() -> None:
    rng = np.random.default_rng(7)
    gaps = []
    for _ in range(100):
        q = random_problem(rng, 10)
        _, exact = brute_force(q)
        m, found = multi_branch_search(q, (10, 5, 2))
        assert energy(q, m) == pytest.approx(found)
        assert found <= exact + 1e-9
        gaps.append(exact - found)
    assert np.mean(np.array(gaps) < 1e-9) >= 0.95


def test_greedy_alone_can_be_beaten_by_branching() -> None:
    # 0 is the best single choice but excludes 1 and 2, which together are better
    q = np.array([[3.0, -5.0, -5.0], [-5.0, 2.0, 0.0], [-5.0, 0.0, 2.0]])
    _, greedy = multi_branch_search(q, (1,))
    m, branched = multi_branch_search(q, (3, 3))
    assert greedy == 3.0
    assert branched == 4.0 and m.tolist() == [False, True, True]


def test_empty_and_all_negative() -> None:
    m, e = multi_branch_search(np.zeros((0, 0)), (10,))
    assert len(m) == 0 and e == 0.0
    m, e = multi_branch_search(-np.eye(3), (10,))
    assert not m.any() and e == 0.0


def test_rejects_bad_input() -> None:
    with pytest.raises(MiningError):
        multi_branch_search(np.zeros((2, 3)), (1,))
    with pytest.raises(MiningError):
        brute_force(np.zeros((17, 17)))


@pytest.mark.parametrize(("n", "branching"), [
    (1, (50, 50, 5, 2, 1, 1)), (49, (50, 50, 5, 2, 1, 1)), (50, (70, 25, 5, 2, 1, 1)), (69, (70, 25, 5, 2, 1, 1)),
    (70, (50, 20, 5, 2, 1, 1)), (99, (50, 20, 5, 2, 1, 1)), (100, (50, 10, 5, 2, 1, 1)), (249, (50, 10, 5, 2, 1, 1)),
    (250, (50, 5, 5, 2, 1, 1)), (900, (50, 5, 5, 2, 1, 1)),
])
def test_camot_branching_table(n: int, branching: tuple[int, ...]) -> None:
    # CAMOT's size-dependent branching factors (tracking.md 2.7)
    assert camot_branching(n) == branching
