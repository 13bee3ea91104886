"""New-category detectors from discovered clusters (the paper's sec. IV-D).

``with_new_categories`` gives a detector a fresh classification layer (and box regressor) with
one output per discovered cluster, plus the known classes when asked; every other layer keeps
its weights. ``cluster_labeller`` makes the mined samples' positives the boxes of tracks with a
cluster id (``cluster_<id>``), read from the collection's tracks table ``cluster_id`` column
(-1 = noise: an ignore box, like every other track), so the same subselection applies.
"""

from __future__ import annotations

from collections.abc import Sequence

from fleetmine.adaptation.mined import MinedBox, known_class
from fleetmine.adaptation.model import Detector
from fleetmine.core.errors import AdaptationError

__all__ = ["cluster_labeller", "cluster_name", "with_new_categories"]


def cluster_name(cluster_id: int) -> str:
    return f"cluster_{int(cluster_id)}"


def with_new_categories(detector: Detector, clusters: Sequence[int], *, keep_known: bool = False,
                        seed: int = 0) -> Detector:
    """A detector whose classifier outputs background, (the known classes,) one per cluster.

    The known classes' rows are copied from the old layer when kept; cluster rows start fresh.
    """
    import torch
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor

    if not clusters:
        raise AdaptationError("a new-category detector needs at least one discovered cluster.")
    if any(c < 0 for c in clusters) or len(set(clusters)) != len(clusters):
        raise AdaptationError(f"cluster ids must be distinct and >= 0 (noise is -1), not {list(clusters)!r}.")
    old = detector.model.roi_heads.box_predictor
    known = list(detector.classes) if keep_known else []
    names = [*known, *(cluster_name(c) for c in clusters)]
    torch.manual_seed(seed)
    new = FastRCNNPredictor(old.cls_score.in_features, len(names) + 1)
    if keep_known:
        with torch.no_grad():
            rows = [0, *(detector.class_of_output.index(c) for c in known)]
            new.cls_score.weight[: len(rows)] = old.cls_score.weight[rows]
            new.cls_score.bias[: len(rows)] = old.cls_score.bias[rows]
            box_rows = [r * 4 + k for r in rows for k in range(4)]
            new.bbox_pred.weight[: len(box_rows)] = old.bbox_pred.weight[box_rows]
            new.bbox_pred.bias[: len(box_rows)] = old.bbox_pred.bias[box_rows]
    detector.model.roi_heads.box_predictor = new
    return Detector(model=detector.model, arch=detector.arch, categories=("__background__", *names),
                    class_of_output=(None, *names), options=detector.options)


def cluster_labeller(*, keep_known: bool = False):
    """A ``mined_samples`` labeller: observed boxes of clustered tracks -> ``cluster_<id>``
    (with ``keep_known``, known car / person / cyclist tracks keep their class first)."""

    def label(box: MinedBox) -> str | None:
        if keep_known and (name := known_class(box)) is not None:
            return name
        if box.observed and box.cluster_id is not None and box.cluster_id >= 0:
            return cluster_name(box.cluster_id)
        return None

    return label
