"""The soft-margin triplet losses against a hand-computed batch, and the representative rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fleetmine.discovery.embedders import representative  # noqa: E402
from fleetmine.discovery.losses import COLLAPSE_LOSS, batch_all_soft, batch_hard_soft  # noqa: E402


def sp(x: float) -> float:
    return math.log1p(math.exp(x))


# Four 2-D points: d01 = 3, d02 = 4, d03 = 1, d12 = 5, d13 = sqrt(10), d23 = 3.
POINTS = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0], [0.0, 1.0]], requires_grad=True)
LABELS = torch.tensor([0, 0, 1, 1])
R10 = math.sqrt(10.0)


def test_batch_hard_matches_the_hand_computed_batch() -> None:
    # anchor 0: pos 3, hardest neg 1; anchor 1: pos 3, neg sqrt(10); anchor 2: pos 3, neg 4; anchor 3: pos 3, neg 1
    expected = (sp(3 - 1) + sp(3 - R10) + sp(3 - 4) + sp(3 - 1)) / 4
    loss = batch_hard_soft(POINTS, LABELS)
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    loss.backward()
    assert torch.isfinite(POINTS.grad).all()
    POINTS.grad = None


def test_batch_all_matches_the_hand_computed_batch() -> None:
    expected = (sp(3 - 4) + sp(3 - 1) + sp(3 - 5) + sp(3 - R10)
                + sp(3 - 4) + sp(3 - 5) + sp(3 - 1) + sp(3 - R10)) / 8
    assert batch_all_soft(POINTS, LABELS).item() == pytest.approx(expected, rel=1e-5)


def test_a_collapsed_embedding_gives_ln2() -> None:
    same = torch.zeros(8, 4, requires_grad=True)
    labels = torch.tensor([0, 0, 1, 1, 2, 2, 3, 3])
    assert float(batch_hard_soft(same, labels)) == pytest.approx(COLLAPSE_LOSS, abs=1e-5)
    assert float(batch_all_soft(same, labels)) == pytest.approx(COLLAPSE_LOSS, abs=1e-5)


def test_no_valid_anchor_gives_zero() -> None:
    assert float(batch_hard_soft(POINTS, torch.tensor([0, 1, 2, 3]))) == 0.0


def test_representative_is_the_crop_nearest_the_track_mean() -> None:
    # track 0: crops at 0, 10, 4 (mean 4.67 -> the crop at 4); track 1: crops at 1, 2 (tie -> first); track 2: none
    emb = np.array([[0.0, 0], [1, 0], [10, 0], [2, 0], [4, 0]], np.float32)
    owner = np.array([0, 1, 0, 1, 0])
    rep, chosen = representative(emb, owner, 3)
    assert chosen.tolist() == [4, 1, -1]
    assert rep[0].tolist() == [4.0, 0.0] and rep[1].tolist() == [1.0, 0.0]
    assert np.isnan(rep[2]).all()
