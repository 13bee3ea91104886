"""Anchor subselection (Osep et al. 2019, sec. IV-C) in torchvision's RPN and box head.

Training targets of a mined frame carry, besides ``boxes`` / ``labels`` (the tracks classified
known), ``ignore_boxes`` (the unknown tracks), ``neg_mask`` (H, W bool: pixels on the ground or on
tall structure > 2.5 m above it, where nothing of interest stands) and ``far_mask`` (H, W bool:
pixels beyond the depth threshold), all at the original image size given by ``image_size``.

After the stock assignment (1 positive / 0 negative / -1 ignored; the RPN's positive rule is
IoU > 0.5 with a known track, see ``model.py``), every *non-positive* anchor or proposal is checked
in this order and the first rule that fires makes it ignored (-1):

1. ``unknown``: it overlaps an unknown track (intersection > 0); off in the ``negatives2`` ablation;
2. ``far``: >= 50 % of its pixels are beyond the depth threshold (30 m);
3. ``not_background``: it is a negative with < 90 % of its area in ``neg_mask``; off in the
   ``negatives1`` ablation (negatives are then also taken from the potential-object region).

Positives are kept: an anchor with IoU > 0.5 to a known track is a positive whatever it touches.
Targets without the extra keys (labelled data in joint training) keep the stock labels.
Areas are measured on the anchor clipped to the image, with summed-area tables (O(1) per box).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["Reason", "SubselectionRules", "enable_subselection", "subselect_labels"]


class Reason(IntEnum):
    """Why an anchor has the label it has after subselection."""

    STOCK = 0  # positive / negative / ignored as torchvision's matcher decided
    UNKNOWN = 1  # ignored: overlaps an unknown track
    FAR = 2  # ignored: mostly beyond the depth threshold
    NOT_BACKGROUND = 3  # ignored: a negative not (mostly) on ground / tall structure


@dataclass(frozen=True, kw_only=True)
class SubselectionRules:
    """Which rules act and their thresholds (the paper's values by default).

    ``negatives1`` = ``negatives_from_mask=False``; ``negatives2`` = ``ignore_unknown=False``.
    """

    ignore_unknown: bool = True
    negatives_from_mask: bool = True
    mask_fraction: float = 0.9
    ignore_far: bool = True
    far_fraction: float = 0.5

    @classmethod
    def named(cls, name: str) -> SubselectionRules:
        """``full``, ``negatives1`` or ``negatives2``."""
        table = {"full": cls(), "negatives1": cls(negatives_from_mask=False), "negatives2": cls(ignore_unknown=False)}
        if name not in table:
            from fleetmine.core.errors import AdaptationError

            raise AdaptationError(f"unknown subselection variant {name!r}; use one of {', '.join(table)}.")
        return table[name]


def _integral(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.float64]:
    out = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1))
    out[1:, 1:] = np.cumsum(np.cumsum(mask, axis=0, dtype=np.float64), axis=1)
    return out


def _pixel_boxes(boxes: npt.NDArray[np.float64], scale: tuple[float, float], shape: tuple[int, int]) -> npt.NDArray[np.int64]:
    """Boxes (x1, y1, x2, y2, continuous coordinates of the model input) as pixel index ranges
    [c0, c1) x [r0, r1) of a mask of ``shape``; ``scale`` = (mask rows / input rows, cols / cols)."""
    sy, sx = scale
    h, w = shape
    c0 = np.clip(np.floor(boxes[:, 0] * sx + 0.5), 0, w)
    c1 = np.clip(np.floor(boxes[:, 2] * sx + 0.5), 0, w)
    r0 = np.clip(np.floor(boxes[:, 1] * sy + 0.5), 0, h)
    r1 = np.clip(np.floor(boxes[:, 3] * sy + 0.5), 0, h)
    return np.stack([c0, r0, np.maximum(c1, c0), np.maximum(r1, r0)], axis=1).astype(np.int64)


def mask_fraction(mask: npt.NDArray[np.bool_], boxes: npt.NDArray[np.float64], scale: tuple[float, float] = (1.0, 1.0)
                  ) -> npt.NDArray[np.float64]:
    """Fraction of each box's in-image pixels that are set in ``mask`` (0 for a box outside)."""
    table = _integral(np.asarray(mask, bool))
    px = _pixel_boxes(np.asarray(boxes, np.float64).reshape(-1, 4), scale, mask.shape)
    c0, r0, c1, r1 = px.T
    inside = table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]
    area = (c1 - c0) * (r1 - r0)
    return np.divide(inside, area, out=np.zeros(len(px)), where=area > 0)


def _overlaps_any(boxes: npt.NDArray[np.float64], others: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    if len(others) == 0 or len(boxes) == 0:
        return np.zeros(len(boxes), bool)
    ix = np.minimum(boxes[:, None, 2], others[None, :, 2]) - np.maximum(boxes[:, None, 0], others[None, :, 0])
    iy = np.minimum(boxes[:, None, 3], others[None, :, 3]) - np.maximum(boxes[:, None, 1], others[None, :, 1])
    return ((ix > 0) & (iy > 0)).any(axis=1)


def subselect_labels(boxes: npt.NDArray[np.float64], labels: npt.NDArray[np.float64], *, rules: SubselectionRules,
                     ignore_boxes: npt.NDArray[np.float64] | None = None, neg_mask: npt.NDArray[np.bool_] | None = None,
                     far_mask: npt.NDArray[np.bool_] | None = None, scale: tuple[float, float] = (1.0, 1.0)
                     ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int8]]:
    """(new labels, Reason per box) for anchors / proposals ``boxes`` (N, 4) in model-input
    coordinates with stock ``labels`` (N,) (>= 1 positive, 0 negative, -1 ignored).

    ``ignore_boxes`` are in model-input coordinates; the masks are at their own resolution,
    ``scale`` = (mask rows / input rows, mask cols / input cols).
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    out = np.asarray(labels, np.float64).copy()
    reason = np.full(len(out), Reason.STOCK, np.int8)
    open_ = out < 1  # negatives and between-threshold anchors; positives are never demoted
    if rules.ignore_unknown and ignore_boxes is not None:
        hit = open_ & _overlaps_any(boxes, np.asarray(ignore_boxes, np.float64).reshape(-1, 4))
        out[hit], reason[hit], open_ = -1, Reason.UNKNOWN, open_ & ~hit
    if rules.ignore_far and far_mask is not None:
        hit = open_ & (mask_fraction(far_mask, boxes, scale) >= rules.far_fraction)
        out[hit], reason[hit], open_ = -1, Reason.FAR, open_ & ~hit
    if rules.negatives_from_mask and neg_mask is not None:
        hit = open_ & (out == 0) & (mask_fraction(neg_mask, boxes, scale) < rules.mask_fraction)
        out[hit], reason[hit] = -1, Reason.NOT_BACKGROUND
    return out, reason


def _apply(boxes: Any, labels: Any, target: dict[str, Any], input_hw: tuple[int, int], rules: SubselectionRules) -> Any:
    """Subselection of one image's torch labels (returns a new tensor), or the labels unchanged."""
    import torch

    if not any(k in target for k in ("ignore_boxes", "neg_mask", "far_mask")):
        return labels
    size = target.get("image_size")
    orig_h, orig_w = (int(size[0]), int(size[1])) if size is not None else input_hw
    to_orig = (orig_h / input_hw[0], orig_w / input_hw[1])
    ignore = target.get("ignore_boxes")
    ignore_np = None
    if ignore is not None:
        ignore_np = ignore.detach().cpu().numpy().astype(np.float64).reshape(-1, 4)
        ignore_np = ignore_np / np.array([to_orig[1], to_orig[0], to_orig[1], to_orig[0]])
    masks = {k: (target[k].detach().cpu().numpy().astype(bool) if k in target else None) for k in ("neg_mask", "far_mask")}
    new, _ = subselect_labels(boxes.detach().cpu().numpy(), labels.detach().cpu().numpy(), rules=rules,
                              ignore_boxes=ignore_np, neg_mask=masks["neg_mask"], far_mask=masks["far_mask"],
                              scale=to_orig)
    return torch.as_tensor(new, dtype=labels.dtype, device=labels.device)


def _rpn_class() -> type:
    from torchvision.models.detection.rpn import RegionProposalNetwork

    class SubselectRPN(RegionProposalNetwork):
        """RPN whose anchor targets follow ``self.subselection`` (a SubselectionRules)."""

        def forward(self, images, features, targets=None):  # type: ignore[override]
            self._fm_sizes = list(images.image_sizes)
            return super().forward(images, features, targets)

        def assign_targets_to_anchors(self, anchors, targets):  # type: ignore[override]
            labels, matched = super().assign_targets_to_anchors(anchors, targets)
            labels = [_apply(a, lab, t, tuple(hw), self.subselection)
                      for a, lab, t, hw in zip(anchors, labels, targets, self._fm_sizes, strict=True)]
            return labels, matched

    return SubselectRPN


def _roi_class() -> type:
    from torchvision.models.detection.roi_heads import RoIHeads

    class SubselectRoIHeads(RoIHeads):
        """Box head whose proposal targets follow ``self.subselection``."""

        def forward(self, features, proposals, image_shapes, targets=None):  # type: ignore[override]
            self._fm_targets, self._fm_shapes = targets, list(image_shapes)
            return super().forward(features, proposals, image_shapes, targets)

        def assign_targets_to_proposals(self, proposals, gt_boxes, gt_labels):  # type: ignore[override]
            matched, labels = super().assign_targets_to_proposals(proposals, gt_boxes, gt_labels)
            targets = self._fm_targets or [{} for _ in proposals]
            labels = [_apply(p, lab, t, tuple(hw), self.subselection)
                      for p, lab, t, hw in zip(proposals, labels, targets, self._fm_shapes, strict=True)]
            return matched, labels

    return SubselectRoIHeads


_CLASSES: dict[str, type] = {}


def enable_subselection(model: Any, rules: SubselectionRules | None) -> Any:
    """Switch a FasterRCNN's RPN and box head to subselection with ``rules`` in place (weights kept);
    ``None`` switches back to torchvision's stock classes. Returns the model."""
    from torchvision.models.detection.roi_heads import RoIHeads
    from torchvision.models.detection.rpn import RegionProposalNetwork

    if not _CLASSES:
        _CLASSES.update(rpn=_rpn_class(), roi=_roi_class())
    if rules is None:
        model.rpn.__class__, model.roi_heads.__class__ = RegionProposalNetwork, RoIHeads
        return model
    model.rpn.__class__, model.roi_heads.__class__ = _CLASSES["rpn"], _CLASSES["roi"]
    model.rpn.subselection = model.roi_heads.subselection = rules
    return model
