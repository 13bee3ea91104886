"""Selection: the multi-branch search against brute force, and the CAMOT potentials."""

from __future__ import annotations

import numpy as np
import pytest

from fleetmine.core.errors import MiningError
from fleetmine.mining.backend.selection import brute_force, camot_branching, energy, multi_branch_search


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


def _sym(diag: list[float], pairs: dict[tuple[int, int], float]) -> np.ndarray:
    q = np.diag(np.asarray(diag, dtype=np.float64))
    for (i, j), v in pairs.items():
        q[i, j] = q[j, i] = v
    return q


def test_selections_are_boolean_masks_even_when_nothing_is_selected() -> None:
    for m, _ in (multi_branch_search(-np.eye(3), (3,)), brute_force(-np.eye(3))):
        assert m.dtype == np.bool_ and m.shape == (3,) and not m.any()


def test_an_integer_matrix_is_searched_like_its_float_copy() -> None:
    # integer potentials are legal input: the search works in float (an int array cannot hold -inf)
    q = np.array([[3, -5, -5], [-5, 2, 0], [-5, 0, 2]])
    m, e = multi_branch_search(q, (3, 3))
    assert m.tolist() == [False, True, True] and e == 4.0


def test_the_error_names_the_bad_shape() -> None:
    with pytest.raises(MiningError, match=r"square.*\(2, 3\)"):
        multi_branch_search(np.zeros((2, 3)), (1,))


def test_beyond_the_branching_list_the_search_is_greedy() -> None:
    # diag 3, 2, 2; 0 excludes 1 and 2 (-2 each): {0} = 3, {1, 2} = 4. With no branching listed every
    # depth takes its single best gain: 0 first, then 1 and 2 have gain 2 - 4 < 0: {0}.
    q = _sym([3.0, 2.0, 2.0], {(0, 1): -2.0, (0, 2): -2.0})
    m, e = multi_branch_search(q, ())
    assert m.tolist() == [True, False, False] and e == 3.0
    # two branches at the first depth (and none listed after it) reach {1, 2}
    m, e = multi_branch_search(q, (2,))
    assert m.tolist() == [False, True, True] and e == 4.0


def test_the_second_entry_branches_the_second_depth() -> None:
    # diag 5, 3, 2, 2; 1 excludes 2 and 3 (-3 each); 0 is neutral. Greedy: 0, then 1 (gain 3), then 2 and 3
    # have gain 2 - 6 < 0: {0, 1} = 8. Two branches at depth 1 also try 2 after 0, then 3 (gain 2): {0, 2, 3} = 9.
    q = _sym([5.0, 3.0, 2.0, 2.0], {(1, 2): -3.0, (1, 3): -3.0})
    assert multi_branch_search(q, (1,))[1] == 8.0
    m, e = multi_branch_search(q, (1, 2))
    assert m.tolist() == [True, False, True, True] and e == 9.0


def test_a_path_already_explored_does_not_end_the_siblings_after_it() -> None:
    # diag 3, 2.9, 1, 0.5; q01 = 0.05, q02 = -5, q03 = -5, q12 = 1, q23 = 3 (q13 = 0). Branching (2, 2, 1):
    # the top tries 0 and 1. Below 0: 1 (gain 3.0) -> {0, 1} = 6.0, nothing more is positive.
    # Below 1 the gains are 0: 3.1, 2: 3.0 -> {0, 1} is seen already and skipped, then 2 -> {1, 2} = 5.9,
    # then 3 (gain 0.5 + 2 * 3 = 6.5) -> {1, 2, 3} = 12.4, the result.
    q = _sym([3.0, 2.9, 1.0, 0.5], {(0, 1): 0.05, (0, 2): -5.0, (0, 3): -5.0, (1, 2): 1.0, (2, 3): 3.0})
    m, e = multi_branch_search(q, (2, 2, 1))
    assert m.tolist() == [False, True, True, True] and e == pytest.approx(12.4)
    assert energy(q, m) == pytest.approx(e)


def test_only_strictly_positive_gains_are_taken() -> None:
    # diag 0, -1 and q01 = 1: {0, 1} = 0 - 1 + 2 = 1, but the search never adds a candidate whose gain is 0
    q = _sym([0.0, -1.0], {(0, 1): 1.0})
    m, e = multi_branch_search(q, (2, 2))
    assert not m.any() and e == 0.0


def test_ties_keep_the_first_selection_found() -> None:
    # 0 and 1 exclude each other and are worth 1 each: the stable order tries 0 first and a later
    # selection must be strictly better to replace it
    q = _sym([1.0, 1.0], {(0, 1): -1.0})
    assert multi_branch_search(q, (2,))[0].tolist() == [True, False]
    assert brute_force(q)[0].tolist() == [False, True]  # enumeration order: (F, T) comes before (T, F)
    # 40 mutually exclusive candidates of equal worth: the first one wins
    many = np.full((40, 40), -1.0)
    np.fill_diagonal(many, 1.0)
    assert np.flatnonzero(multi_branch_search(many, (1,))[0]).tolist() == [0]


def test_improvements_within_the_tolerance_are_not_taken() -> None:
    # an energy of 1e-12 is not better than the empty selection's 0 (the 1e-12 tolerance)
    q = np.array([[1e-12]])
    assert not multi_branch_search(q, (1,))[0].any()
    assert not brute_force(q)[0].any()
    assert multi_branch_search(np.array([[1e-11]]), (1,))[0].tolist() == [True]


def test_among_equal_best_gains_the_lowest_index_is_taken() -> None:
    # mutually exclusive candidates (pairwise -10) worth 1, 2 or 3: the greedy search takes one of the
    # best, and among equal gains the one listed first (a stable order, whatever the array size)
    rng = np.random.default_rng(3)
    for n in (40, 300, 1000):
        worth = rng.integers(1, 4, n).astype(np.float64)
        q = np.full((n, n), -10.0)
        np.fill_diagonal(q, worth)
        m, e = multi_branch_search(q, (1,))
        assert np.flatnonzero(m).tolist() == [int(np.flatnonzero(worth == worth.max())[0])] and e == worth.max()


def _glued_scene(glued_frames: set[int], frames: range = range(10)):
    """One tracklet with inliers in ``frames`` whose observation is a glued proposal in ``glued_frames``
    (duck-typed: ``glued_factors`` reads ``frames[s].obs`` and ``contexts[s].observations[k].glued``)."""
    from types import SimpleNamespace as NS

    tracklet = NS(frames={s: NS(obs=0) for s in frames})
    tracker = NS(contexts={s: NS(observations=[NS(glued=s in glued_frames)]) for s in frames})
    return tracklet, tracker


def test_a_mostly_glued_tracklet_has_its_unary_lowered() -> None:
    from fleetmine.mining.backend.selection import glued_factors
    from fleetmine.mining.config import load_config

    shipped = load_config().selection
    assert (shipped.glued_unary, shipped.glued_fraction) == (0.7, 0.5)
    t = 5  # window [0, 10]
    mostly, tracker = _glued_scene({0, 1, 2, 3, 4, 5})
    assert glued_factors([mostly], t, tracker, shipped).tolist() == [0.7]
    half, tracker = _glued_scene({0, 1, 2, 3, 4})  # 5 of 10: a step now and then, not two objects
    assert glued_factors([half], t, tracker, shipped).tolist() == [1.0]
    # only inliers inside the window count: glued frames far before t do not
    late, tracker = _glued_scene({0, 1, 2, 3, 4, 5}, range(10))
    assert glued_factors([late], 14, tracker, shipped).tolist() == [1.0]  # window [9, 19]: frame 9 only, not glued


def test_glued_factors_are_one_when_off_or_never_split() -> None:
    import dataclasses

    from fleetmine.mining.backend.selection import glued_factors
    from fleetmine.mining.config import load_config

    shipped = load_config().selection
    glued, tracker = _glued_scene(set(range(10)))
    assert glued_factors([glued], 5, tracker, dataclasses.replace(shipped, glued_unary=1.0)).tolist() == [1.0]
    plain, tracker = _glued_scene(set())
    assert glued_factors([plain, plain], 5, tracker, shipped).tolist() == [1.0, 1.0]
    assert glued_factors([], 5, tracker, shipped).shape == (0,)


@pytest.mark.parametrize("bad", ["glued_unary = 0.0", "glued_unary = 1.5", "glued_fraction = 1.0"])
def test_bad_glued_settings_are_refused(tmp_path, bad: str) -> None:
    from fleetmine.mining.config import load_config

    path = tmp_path / "c.toml"
    path.write_text(f"[selection]\n{bad}\n")
    with pytest.raises(MiningError, match="glued"):
        load_config(path)


def test_two_sides_win_over_their_glued_tracklet() -> None:
    """A glued tracklet (0) overlapping both of its sides (1, 2; which do not overlap each other)
    outscores each side; without the glued factor it is selected alone, with it the two sides are."""
    import dataclasses
    from types import SimpleNamespace as NS

    from fleetmine.mining.backend.selection import select_frame
    from fleetmine.mining.config import load_config

    iou = np.array([[1.0, 0.5, 0.5], [0.5, 1.0, 0.0], [0.5, 0.0, 1.0]])
    frames = range(11)
    contexts = {s: NS(observations=[NS(glued=True), NS(glued=False), NS(glued=False)],
                      iou_submatrix=lambda sub: iou[np.ix_(sub, sub)]) for s in frames}
    candidates = [NS(id=k, frames={s: NS(obs=k) for s in frames}, u=u) for k, u in enumerate((3.5, 2.6, 2.6))]
    tracker = NS(contexts=contexts, unary=lambda c, t: c.u)
    shipped = load_config().selection
    chosen, unary = select_frame(candidates, 5, tracker, shipped)
    assert sorted(c.id for c in chosen) == [1, 2]
    assert unary.tolist() == pytest.approx([3.5 * 0.7 - 2.0, 0.6, 0.6])
    chosen, _ = select_frame(candidates, 5, tracker, dataclasses.replace(shipped, glued_unary=1.0))
    assert [c.id for c in chosen] == [0]


def _glued_car_and_van(unrelated: int = 12) -> np.ndarray:
    """RobotCar tuning seed 9, frame 5: a glued car-and-van tracklet (0, unary 3.92) overlaps the van's
    own (1, 3.23) and the car's (2, 1.03), which barely overlap each other; ``unrelated`` other
    objects' tracklets (unary 4-5, no overlap) come first by gain."""
    n = 3 + unrelated
    q = np.zeros((n, n))
    q[0, 1] = q[1, 0] = -1.85
    q[0, 2] = q[2, 0] = -0.73
    q[1, 2] = q[2, 1] = -0.01
    q[np.diag_indices(n)] = [3.92, 3.23, 1.03, *np.linspace(4.0, 5.0, unrelated)]
    return q


def test_overlap_components_are_the_connected_sets() -> None:
    from fleetmine.mining.backend.selection import overlap_components

    q = _glued_car_and_van(2)
    q[3, 4] = q[4, 3] = -0.5
    assert [c.tolist() for c in overlap_components(q)] == [[0, 1, 2], [3, 4]]
    assert [c.tolist() for c in overlap_components(np.diag([1.0, 2.0]))] == [[0], [1]]
    assert overlap_components(np.zeros((0, 0))) == []


def test_component_search_finds_the_two_objects_a_joint_search_misses() -> None:
    """Searched together, the branching goes to the unrelated tracklets and the choice between the
    glued tracklet and its sides is greedy (the glued one, 3.92); per component the two sides (4.24) win."""
    from fleetmine.mining.backend.selection import component_search
    from fleetmine.mining.config import SelectionConfig

    q = _glued_car_and_van()
    joint, joint_energy = multi_branch_search(q, (10, 5, 2))
    assert joint[0] and not joint[1] and not joint[2]
    m = component_search(q, SelectionConfig())
    assert m[1] and m[2] and not m[0] and m[3:].all()
    assert energy(q, m) == pytest.approx(joint_energy - 3.92 + 3.23 + 1.03 - 0.02)
    assert energy(q, m) == pytest.approx(brute_force(q[:3, :3])[1] + q[np.arange(3, 15), np.arange(3, 15)].sum())


@pytest.mark.parametrize("seed", range(3))
def test_component_search_is_never_worse_than_the_joint_search(seed: int) -> None:
    from fleetmine.mining.backend.selection import component_search
    from fleetmine.mining.config import SelectionConfig

    rng = np.random.default_rng(seed)
    for _ in range(40):
        n = int(rng.integers(1, 14))
        q = random_problem(rng, n) * (rng.random((n, n)) < 0.3)  # sparser: several components
        q = np.minimum(q, q.T)
        q[np.diag_indices(n)] = rng.uniform(-2.0, 4.0, n)
        sub = np.flatnonzero(np.diag(q) > 0)
        q = q[np.ix_(sub, sub)]
        m = component_search(q, SelectionConfig())
        assert energy(q, m) >= multi_branch_search(q, (10, 5, 2))[1] - 1e-9
        assert energy(q, m) <= brute_force(q)[1] + 1e-9


def test_component_search_runs_only_on_the_gated_rigs() -> None:
    """select_frame searches per component only when asked (the session's rig gate) and configured;
    the session asks on rigs with f b <= components_max_focal_baseline (RobotCar 236, not KITTI 390)."""
    import dataclasses
    from types import SimpleNamespace as NS

    from fleetmine.mining.backend.selection import select_frame
    from fleetmine.mining.backend.session import MiningSession
    from fleetmine.mining.config import MiningConfig, load_config

    q = _glued_car_and_van()
    frames = range(11)
    candidates = [NS(id=k, frames={s: NS(obs=k) for s in frames}, u=q[k, k] + 2.0) for k in range(len(q))]
    off = q.copy()
    np.fill_diagonal(off, 0.0)
    pair = -off / (0.5 * 0.5 * len(frames))  # pairwise_matrix: -0.5 e2 sum over the window's 11 frames
    contexts = {s: NS(observations=[NS(glued=False)] * len(q), iou_submatrix=lambda sub: pair[np.ix_(sub, sub)])
                for s in frames}
    tracker = NS(contexts=contexts, unary=lambda c, t: c.u)
    shipped = load_config().selection
    assert shipped.components and shipped.components_max_focal_baseline == 300.0
    ids = lambda chosen: sorted(c.id for c in chosen)  # noqa: E731
    assert ids(select_frame(candidates, 5, tracker, shipped, components=True)[0]) == [1, 2, *range(3, 15)]
    assert ids(select_frame(candidates, 5, tracker, shipped)[0]) == [0, *range(3, 15)]
    assert ids(select_frame(candidates, 5, tracker, dataclasses.replace(shipped, components=False),
                            components=True)[0]) == [0, *range(3, 15)]

    def gate(fx: float, baseline: float, limit: float = 300.0) -> bool:
        session = MiningSession(dataclasses.replace(MiningConfig(), selection=dataclasses.replace(
            shipped, components_max_focal_baseline=limit)))
        calibration = NS(fx=fx, width=1280, height=960)
        frame = NS(index=0, timestamp_ns=0, camera="c", calibration=calibration, pose=np.eye(4), baseline=baseline,
                   depth_border=(0, 0, 0, 0))
        session.tracker.update = lambda frame, observations: []
        session.update(frame, [])
        return session._components_rig

    assert gate(983.5, 0.24) and not gate(721.5, 0.54) and not gate(525.0, 0.0)
    assert gate(721.5, 0.54, limit=0.0) and gate(525.0, 0.0, limit=0.0)
