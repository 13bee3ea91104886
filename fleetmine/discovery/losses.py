"""Triplet losses with the soft-plus margin (Hermans et al. 2017, "In Defense of the Triplet Loss").

``d(a, b) = sqrt(max(|a|^2 + |b|^2 - 2 a.b, 1e-12))`` (Euclidean, unnormalised embeddings).

* batch-hard: for every anchor, its hardest positive (largest distance, same label, not itself)
  and hardest negative (smallest distance, other label); loss = mean softplus(d_ap - d_an) over
  the anchors that have both.
* batch-all: mean softplus(d_ap - d_an) over every valid triplet (a, p, n) of the batch; used as
  the warm-up, since batch-hard from scratch collapses to one point (loss stuck at ln 2).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = ["COLLAPSE_LOSS", "batch_all_soft", "batch_hard_soft", "pairwise_distances"]

COLLAPSE_LOSS = math.log(2.0)
"""softplus(0): the loss of a collapsed embedding (all distances equal)."""


def pairwise_distances(x: torch.Tensor) -> torch.Tensor:
    """(B, B) Euclidean distances of the rows of ``x`` (B, D)."""
    sq = (x * x).sum(1)
    return torch.sqrt(torch.clamp(sq[:, None] + sq[None, :] - 2.0 * (x @ x.T), min=1e-12))


def _masks(labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    same = labels[:, None] == labels[None, :]
    eye = torch.eye(len(labels), dtype=torch.bool, device=labels.device)
    return same & ~eye, ~same


def batch_hard_soft(embeddings: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Batch-hard soft-margin triplet loss of (B, D) embeddings with (B,) integer labels."""
    d = pairwise_distances(embeddings)
    pos, neg = _masks(labels)
    d_ap = d.masked_fill(~pos, float("-inf")).max(1).values
    d_an = d.masked_fill(~neg, float("inf")).min(1).values
    valid = pos.any(1) & neg.any(1)
    if not valid.any():
        return embeddings.sum() * 0.0
    return F.softplus(d_ap - d_an)[valid].mean()


def batch_all_soft(embeddings: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Batch-all soft-margin triplet loss: mean over all (anchor, positive, negative) triplets."""
    d = pairwise_distances(embeddings)
    pos, neg = _masks(labels)
    triplets = pos[:, :, None] & neg[:, None, :]
    if not triplets.any():
        return embeddings.sum() * 0.0
    return F.softplus(d[:, :, None] - d[:, None, :])[triplets].mean()
