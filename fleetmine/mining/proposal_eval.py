"""Proposal recall vs budget (4DGVT ``eval_single_image_proposals.py`` style): a ground-truth box
is recalled at budget k if one of the k best-scoring proposals overlaps it with IoU >= 0.5."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fleetmine.core.geometry import box_iou_matrix

__all__ = ["RecallCounter", "box_iou_matrix", "recalled_at"]


def recalled_at(gt_boxes: npt.ArrayLike, proposal_boxes: npt.ArrayLike, budgets: Sequence[int], *,
                iou: float = 0.5) -> npt.NDArray[np.bool_]:
    """(len(budgets), G) flags: GT g is recalled by the first ``budget`` proposals (sorted best first)."""
    m = box_iou_matrix(gt_boxes, proposal_boxes) >= iou
    g = m.shape[0]
    first = np.where(m.any(axis=1), m.argmax(axis=1), np.iinfo(np.int64).max) if m.shape[1] else np.full(g, np.iinfo(np.int64).max)
    return np.stack([first < k for k in budgets]) if budgets else np.zeros((0, g), bool)


@dataclass
class RecallCounter:
    """Accumulates recall per named ground-truth group over frames."""

    budgets: tuple[int, ...] = (10, 25, 50, 100, 150, 300, 1000)
    hits: dict[str, npt.NDArray[np.int64]] = field(default_factory=dict)
    totals: dict[str, int] = field(default_factory=dict)

    def add(self, group: str, gt_boxes: npt.ArrayLike, proposal_boxes: npt.ArrayLike) -> None:
        gt = np.asarray(gt_boxes, float).reshape(-1, 4)
        flags = recalled_at(gt, proposal_boxes, self.budgets)
        self.hits[group] = self.hits.get(group, np.zeros(len(self.budgets), np.int64)) + flags.sum(axis=1)
        self.totals[group] = self.totals.get(group, 0) + len(gt)

    def recall(self, group: str) -> dict[int, float]:
        n = self.totals.get(group, 0)
        hits = self.hits.get(group, np.zeros(len(self.budgets), np.int64))
        return {k: (float(h) / n if n else float("nan")) for k, h in zip(self.budgets, hits)}
