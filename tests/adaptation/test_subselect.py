"""Anchor subselection on a hand-built 40 x 80 frame: every anchor's label and the rule behind it.

The frame: ground = rows 30..39 (all columns), a tall building = columns 70..79 of rows 0..29,
far (beyond 30 m) = columns 0..9 of rows 0..29. A known track K = (40, 10, 50, 30), an unknown
track U = (20, 15, 28, 30).
"""

from __future__ import annotations

import numpy as np
import pytest

from fleetmine.adaptation.subselect import Reason, SubselectionRules, mask_fraction, subselect_labels

H, W = 40, 80
NEG = np.zeros((H, W), bool)
NEG[30:, :] = True
NEG[:30, 70:] = True
FAR = np.zeros((H, W), bool)
FAR[:30, :10] = True
UNKNOWN = np.array([[20, 15, 28, 30]], float)

# name: (anchor, stock label)
ANCHORS = {
    "on_known": ((40, 10, 50, 30), 1),          # IoU 1 with K
    "positive_touching_unknown": ((26, 10, 45, 30), 1),  # positives are never demoted
    "on_unknown": ((22, 20, 30, 30), 0),
    "far": ((0, 0, 10, 20), 0),                 # 100 % far (and not on ground: far fires first)
    "ground": ((60, 30, 80, 40), 0),            # 100 % ground
    "building": ((70, 0, 80, 30), 0),           # 100 % tall structure
    "ground_90": ((60, 29, 70, 39), 0),         # 9 of 10 rows ground: exactly 90 % -> negative
    "ground_80": ((60, 28, 70, 38), 0),         # 8 of 10 rows: 80 % -> ignored
    "ground_66": ((60, 25, 70, 40), 0),         # 10 of 15 rows
    "between": ((41, 12, 49, 28), -1),          # the matcher's between-threshold zone stays ignored
    "far_45": ((0, 0, 22, 10), 0),              # 10/22 far columns < 50 %, not on ground -> not background
}
BOXES = np.array([a for a, _ in ANCHORS.values()], float)
STOCK = np.array([lab for _, lab in ANCHORS.values()], float)


def _run(rules: SubselectionRules) -> dict[str, tuple[int, Reason]]:
    labels, reason = subselect_labels(BOXES, STOCK, rules=rules, ignore_boxes=UNKNOWN, neg_mask=NEG, far_mask=FAR)
    return {name: (int(lab), Reason(int(r))) for name, lab, r in zip(ANCHORS, labels, reason)}


def test_full_rules_label_every_anchor_exactly() -> None:
    assert _run(SubselectionRules()) == {
        "on_known": (1, Reason.STOCK),
        "positive_touching_unknown": (1, Reason.STOCK),
        "on_unknown": (-1, Reason.UNKNOWN),
        "far": (-1, Reason.FAR),
        "ground": (0, Reason.STOCK),
        "building": (0, Reason.STOCK),
        "ground_90": (0, Reason.STOCK),
        "ground_80": (-1, Reason.NOT_BACKGROUND),
        "ground_66": (-1, Reason.NOT_BACKGROUND),
        "between": (-1, Reason.STOCK),
        "far_45": (-1, Reason.NOT_BACKGROUND),
    }


def test_negatives1_takes_negatives_from_the_potential_object_region() -> None:
    got = _run(SubselectionRules.named("negatives1"))
    for name in ("ground_80", "ground_66", "far_45"):
        assert got[name] == (0, Reason.STOCK)
    assert got["on_unknown"] == (-1, Reason.UNKNOWN) and got["far"] == (-1, Reason.FAR)


def test_negatives2_lets_unknown_tracks_be_negatives_where_the_mask_allows() -> None:
    got = _run(SubselectionRules.named("negatives2"))
    assert got["on_unknown"] == (-1, Reason.NOT_BACKGROUND)  # no longer the unknown rule; not on ground
    ground_unknown = subselect_labels(np.array([[20, 30, 28, 40.0]]), np.zeros(1), rules=SubselectionRules.named("negatives2"),
                                      ignore_boxes=np.array([[20, 28, 28, 40.0]]), neg_mask=NEG, far_mask=FAR)
    assert ground_unknown[0].tolist() == [0.0]
    full = subselect_labels(np.array([[20, 30, 28, 40.0]]), np.zeros(1), rules=SubselectionRules(),
                            ignore_boxes=np.array([[20, 28, 28, 40.0]]), neg_mask=NEG, far_mask=FAR)
    assert full[0].tolist() == [-1.0] and full[1].tolist() == [Reason.UNKNOWN]


def test_far_rule_off_keeps_far_negatives_to_the_mask_rule() -> None:
    labels, reason = subselect_labels(BOXES, STOCK, rules=SubselectionRules(ignore_far=False), ignore_boxes=UNKNOWN,
                                      neg_mask=NEG, far_mask=FAR)
    assert reason[list(ANCHORS).index("far")] == Reason.NOT_BACKGROUND


def test_stock_counts_change_only_where_a_rule_fires() -> None:
    labels, reason = subselect_labels(BOXES, STOCK, rules=SubselectionRules(), ignore_boxes=UNKNOWN, neg_mask=NEG,
                                      far_mask=FAR)
    changed = labels != STOCK
    assert (changed == (reason != Reason.STOCK)).all()
    assert int((labels == 1).sum()) == 2 and int((labels == 0).sum()) == 3


def test_mask_fraction_clips_to_the_image_and_scales_to_the_mask() -> None:
    assert mask_fraction(NEG, np.array([[60, 30, 90, 50.0]])).tolist() == [1.0]  # outside part not counted
    half = NEG[::2, ::2]
    assert mask_fraction(half, np.array([[60, 30, 80, 40.0]]), scale=(0.5, 0.5)).tolist() == [1.0]
    assert mask_fraction(NEG, np.array([[100, 100, 120, 120.0]])).tolist() == [0.0]


@pytest.fixture(scope="module")
def model():
    from fleetmine.adaptation.model import build_detector

    return build_detector(seed=0).model


def test_rpn_and_box_head_apply_the_rules_after_the_stock_assignment(model) -> None:
    import torch

    from fleetmine.adaptation.subselect import enable_subselection

    anchors = torch.tensor(BOXES, dtype=torch.float32)
    target = {"boxes": torch.tensor([[40, 10, 50, 30.0]]), "labels": torch.tensor([1]),
              "ignore_boxes": torch.tensor(UNKNOWN, dtype=torch.float32), "neg_mask": torch.from_numpy(NEG),
              "far_mask": torch.from_numpy(FAR), "image_size": torch.tensor([H, W])}
    enable_subselection(model, None)
    stock, _ = model.rpn.assign_targets_to_anchors([anchors], [target])
    enable_subselection(model, SubselectionRules())
    model.rpn._fm_sizes = [(H, W)]
    got, _ = model.rpn.assign_targets_to_anchors([anchors], [target])
    expected, _ = subselect_labels(BOXES, stock[0].numpy(), rules=SubselectionRules(), ignore_boxes=UNKNOWN,
                                   neg_mask=NEG, far_mask=FAR)
    assert got[0].tolist() == expected.tolist()
    assert got[0][list(ANCHORS).index("on_unknown")] == -1 and got[0][list(ANCHORS).index("ground")] == 0

    model.roi_heads._fm_targets, model.roi_heads._fm_shapes = [target], [(H, W)]
    _, labels = model.roi_heads.assign_targets_to_proposals([anchors], [target["boxes"]], [target["labels"]])
    assert labels[0][list(ANCHORS).index("on_known")] == 1
    assert labels[0][list(ANCHORS).index("on_unknown")] == -1
    assert labels[0][list(ANCHORS).index("ground")] == 0
    # a labelled image (no subselection keys) keeps the stock labels
    plain = {"boxes": target["boxes"], "labels": target["labels"]}
    got, _ = model.rpn.assign_targets_to_anchors([anchors], [plain])
    assert got[0].tolist() == stock[0].tolist()
    enable_subselection(model, None)


def test_resized_input_maps_anchors_back_to_the_masks(model) -> None:
    """Anchors at twice the original size (the transform upscaled): the masks stay at 40 x 80."""
    import torch

    from fleetmine.adaptation.subselect import enable_subselection

    enable_subselection(model, SubselectionRules())
    target = {"boxes": torch.tensor([[80, 20, 100, 60.0]]), "labels": torch.tensor([1]),
              "ignore_boxes": torch.tensor(UNKNOWN, dtype=torch.float32), "neg_mask": torch.from_numpy(NEG),
              "far_mask": torch.from_numpy(FAR), "image_size": torch.tensor([H, W])}
    model.rpn._fm_sizes = [(2 * H, 2 * W)]
    anchors = torch.tensor(BOXES * 2, dtype=torch.float32)
    got, _ = model.rpn.assign_targets_to_anchors([anchors], [target])
    names = list(ANCHORS)
    assert got[0][names.index("on_unknown")] == -1 and got[0][names.index("ground")] == 0
    assert got[0][names.index("ground_80")] == -1 and got[0][names.index("far")] == -1
    enable_subselection(model, None)
