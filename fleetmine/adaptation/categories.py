"""New-category detectors from discovered clusters (the paper's sec. IV-D).

``with_new_categories`` gives a detector a fresh classification layer (and box regressor) with
one output per discovered cluster, plus the known classes when asked; every other layer keeps
its weights. ``cluster_labeller`` makes the mined samples' positives the boxes of tracks with a
cluster id (``cluster_<id>``), read from the collection's tracks table ``cluster_id`` column
(-1 = noise: an ignore box, like every other track), so the same subselection applies.
Both take ``names``, cluster id -> class name (``3=traffic_cone``; several clusters may share a
name, HDBSCAN's leaf clusters often split one category); without it a cluster is ``cluster_<id>``.

``parse_cluster_names`` reads ``ID=NAME`` options and ``read_discovery`` the discovery summary
(``discovery.json``: its collection, the cluster sizes and majority labels) that they refer to.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from fleetmine.adaptation.mined import MinedBox, known_class
from fleetmine.adaptation.model import Detector
from fleetmine.core.errors import AdaptationError
from fleetmine.core.jsonfile import read_json_object

__all__ = ["Discovery", "cluster_labeller", "cluster_name", "parse_cluster_names", "read_discovery", "with_new_categories"]


def cluster_name(cluster_id: int) -> str:
    return f"cluster_{int(cluster_id)}"


def _names(clusters: Sequence[int], names: Mapping[int, str] | None) -> dict[int, str]:
    if any(c < 0 for c in clusters) or len(set(clusters)) != len(clusters):
        raise AdaptationError(f"cluster ids must be distinct and >= 0 (noise is -1), not {list(clusters)!r}.")
    out = {int(c): (names or {}).get(int(c), cluster_name(c)) for c in clusters}
    if any(not n or n == "__background__" for n in out.values()):
        raise AdaptationError(f"new class names must be non-empty and not __background__: {out!r}.")
    return out


def with_new_categories(detector: Detector, clusters: Sequence[int], *, names: Mapping[int, str] | None = None,
                        keep_known: bool = False, seed: int = 0) -> Detector:
    """A detector whose classifier outputs background, (the known classes,) one per new class.

    ``names`` maps cluster ids to class names (default ``cluster_<id>``); clusters sharing a name
    share an output. The known classes' rows are copied from the old layer when kept; the new
    rows start fresh.
    """
    import torch
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor

    if not clusters:
        raise AdaptationError("a new-category detector needs at least one discovered cluster.")
    mapping = _names(clusters, names)
    old = detector.model.roi_heads.box_predictor
    known = list(detector.classes) if keep_known else []
    new_names = [n for n in dict.fromkeys(mapping.values()) if n not in known]
    names_out = [*known, *new_names]
    torch.manual_seed(seed)
    new = FastRCNNPredictor(old.cls_score.in_features, len(names_out) + 1)
    if keep_known:
        with torch.no_grad():
            rows = [0, *(detector.class_of_output.index(c) for c in known)]
            new.cls_score.weight[: len(rows)] = old.cls_score.weight[rows]
            new.cls_score.bias[: len(rows)] = old.cls_score.bias[rows]
            box_rows = [r * 4 + k for r in rows for k in range(4)]
            new.bbox_pred.weight[: len(box_rows)] = old.bbox_pred.weight[box_rows]
            new.bbox_pred.bias[: len(box_rows)] = old.bbox_pred.bias[box_rows]
    detector.model.roi_heads.box_predictor = new
    return Detector(model=detector.model, arch=detector.arch, categories=("__background__", *names_out),
                    class_of_output=(None, *names_out), options=detector.options)


def cluster_labeller(*, names: Mapping[int, str] | None = None, keep_known: bool = False):
    """A ``mined_samples`` labeller: observed boxes of clustered tracks -> their class name
    (``names[cluster_id]``; without ``names`` every cluster is ``cluster_<id>``, with it clusters
    not named are ignore boxes). With ``keep_known``, known car / person / cyclist tracks keep
    their class first."""

    def label(box: MinedBox) -> str | None:
        if keep_known and (name := known_class(box)) is not None:
            return name
        if box.observed and box.cluster_id is not None and box.cluster_id >= 0:
            return cluster_name(box.cluster_id) if names is None else names.get(int(box.cluster_id))
        return None

    return label


def parse_cluster_names(specs: Sequence[str]) -> dict[int, str]:
    """``["3=traffic_cone", "7=traffic_cone", "5"]`` -> {3: "traffic_cone", 7: "traffic_cone", 5: "cluster_5"}."""
    out: dict[int, str] = {}
    for spec in specs:
        key, sep, value = spec.partition("=")
        try:
            cid = int(key.strip())
        except ValueError:
            raise AdaptationError(f"--cluster {spec!r} is not ID=NAME (ID the cluster id of discovery.json).") from None
        name = value.strip() if sep else cluster_name(cid)
        if cid < 0 or not name or cid in out:
            raise AdaptationError(f"--cluster {spec!r}: the id must be >= 0, given once, and the name non-empty.")
        out[cid] = name
    return out


@dataclass(frozen=True, kw_only=True)
class Discovery:
    """What a discovery run wrote: its collection, cluster sizes and (with --gt-labels) labels."""

    path: Path
    collection: Path
    sizes: Mapping[int, int]
    labels: Mapping[int, tuple[str, float]]


def read_discovery(folder: str | os.PathLike[str]) -> Discovery:
    """The ``discovery.json`` of ``fleetmine discover -o FOLDER`` (or the file itself)."""
    path = Path(folder)
    path = path / "discovery.json" if path.is_dir() else path
    data = read_json_object(path, AdaptationError, "a discovery summary (fleetmine discover -o DIR)")
    if data.get("fleetmine") != "discovery" or "collection" not in data:
        raise AdaptationError(f"{str(path)!r} is not a discovery summary (no fleetmine = 'discovery' / collection).")
    collection = Path(data["collection"])
    if not (collection / "tracks").is_dir():
        raise AdaptationError(f"the collection {str(collection)!r} named by {str(path)!r} is not there.")
    labels = {int(k): (str(v["label"]), float(v["share"])) for k, v in (data.get("cluster_labels") or {}).items()}
    return Discovery(path=path, collection=collection, sizes={int(k): int(v) for k, v in data["cluster_sizes"].items()},
                     labels=labels)
