"""Crop embedders: an ``Embedder`` protocol and a registry (``EMBEDDERS``), plus the per-track
representative embedding.

* ``triplet-small`` (default): the project's triplet-trained small CNN; its weights ship with the
  package (``fleetmine/discovery/weights/triplet_small.pt``, trained on the synthetic world's
  known classes only; ``fleetmine embed train`` makes new ones).
* ``triplet-resnet18``: the same loss on a ResNet-18 backbone (for GPU users; needs a checkpoint).
* ``rcnn-feature``: the mining classifier's penultimate layer (128-d, the paper's "RCNN" baseline).
* ``colour-histogram``: a joint 8x8x8 RGB histogram (512-d, L2-normalised), a weight-free baseline.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from fleetmine.core.atomic import replaced_when_done
from fleetmine.core.errors import DiscoveryError
from fleetmine.mining.frontend.checkpoints import read_checkpoint

__all__ = ["DEFAULT_EMBEDDER", "DEFAULT_WEIGHTS", "EMBEDDERS", "ColourHistogramEmbedder", "Embedder",
           "RCNNFeatureEmbedder", "TripletEmbedder", "load_checkpoint", "make_embedder", "representative",
           "save_checkpoint"]

DEFAULT_EMBEDDER = "triplet-small"
DEFAULT_WEIGHTS = Path(__file__).with_name("weights") / "triplet_small.pt"
CHECKPOINT_FORMAT = "fleetmine-embedder"


class Embedder(Protocol):
    """Maps (N, S, S, 3) uint8 RGB crops to (N, dim) float32 embeddings."""

    name: str
    dim: int

    def embed(self, crops: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]: ...


def save_checkpoint(path: str | os.PathLike[str], net: Any, *, backbone: str, dim: int, input_size: int,
                    mean: Sequence[float], std: Sequence[float], classes: Sequence[str],
                    extra: Mapping[str, Any] | None = None) -> Path:
    """Write an embedder checkpoint (temp file, then rename)."""
    import torch

    path = Path(path)
    data = {"format": CHECKPOINT_FORMAT, "version": 1, "backbone": backbone, "dim": dim, "input_size": input_size,
            "mean": list(mean), "std": list(std), "classes": list(classes),
            "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}, **(extra or {})}
    with replaced_when_done(path) as tmp:
        torch.save(data, tmp)
    return path


def load_checkpoint(path: str | os.PathLike[str]) -> tuple[Any, dict[str, Any]]:
    """(eval-mode network, checkpoint dict); DiscoveryError when missing, unreadable or of the wrong shape."""
    from fleetmine.discovery.network import build_network

    p = Path(path)
    data = read_checkpoint(p, error=DiscoveryError, what="embedder checkpoint")
    if data.get("format") != CHECKPOINT_FORMAT or "state_dict" not in data:
        raise DiscoveryError(f"{str(p)!r} is not a fleetmine embedder checkpoint (no format/state_dict).")
    try:
        net = build_network(str(data["backbone"]), int(data["dim"]))
        net.load_state_dict(data["state_dict"])
    except (RuntimeError, ValueError, KeyError) as err:
        raise DiscoveryError(f"the embedder checkpoint {str(p)!r} does not match its network "
                             f"({data.get('backbone')!r}, {data.get('dim')}-d): {err}") from err
    return net.eval(), data


class TripletEmbedder:
    """A triplet-trained network from a checkpoint (default: the packaged ``triplet_small.pt``)."""

    def __init__(self, weights: str | os.PathLike[str] | None = None, *, name: str = DEFAULT_EMBEDDER,
                 batch_size: int = 256, threads: int = 1) -> None:
        import torch

        self.path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
        self.net, data = load_checkpoint(self.path)
        self.name = name
        self.dim = int(data["dim"])
        self.input_size = int(data["input_size"])
        self.classes = tuple(data.get("classes", ()))
        self.mean = torch.tensor(data["mean"], dtype=torch.float32).view(1, 3, 1, 1)
        self.std = torch.tensor(data["std"], dtype=torch.float32).view(1, 3, 1, 1)
        self.batch_size, self.threads = batch_size, threads

    def embed(self, crops: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        import torch

        from fleetmine.discovery.tensors import to_tensor

        if len(crops) == 0:
            return np.zeros((0, self.dim), np.float32)
        previous = torch.get_num_threads()
        torch.set_num_threads(self.threads)
        try:
            out = []
            with torch.inference_mode():
                for i in range(0, len(crops), self.batch_size):
                    x = to_tensor(crops[i:i + self.batch_size], self.input_size)
                    out.append(self.net((x - self.mean) / self.std).numpy())
        finally:
            torch.set_num_threads(previous)
        return np.concatenate(out).astype(np.float32)


class ColourHistogramEmbedder:
    """Joint RGB histogram with ``bins`` per channel (bins**3-d), L2-normalised; no weights."""

    def __init__(self, weights: object = None, *, bins: int = 8) -> None:
        self.name, self.bins, self.dim = "colour-histogram", bins, bins ** 3

    def embed(self, crops: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        q = (crops.astype(np.int64) * self.bins) // 256
        code = (q[..., 0] * self.bins + q[..., 1]) * self.bins + q[..., 2]
        flat = code.reshape(len(crops), -1)
        hist = np.zeros((len(crops), self.dim), np.float32)
        np.add.at(hist, (np.repeat(np.arange(len(crops)), flat.shape[1]), flat.ravel()), 1.0)
        return hist / np.maximum(np.linalg.norm(hist, axis=1, keepdims=True), 1e-12)


class RCNNFeatureEmbedder:
    """The mining crop classifier's penultimate layer (global-pooled 128-d), the paper's RCNN feature."""

    def __init__(self, weights: str | os.PathLike[str] | None = None, *, batch_size: int = 256) -> None:
        from fleetmine.core.errors import MiningError
        from fleetmine.mining.frontend.classify import CROP_SIZE, CropCNNClassifier

        try:
            classifier = CropCNNClassifier(weights, fuse=False)
        except MiningError as err:
            raise DiscoveryError(f"the rcnn-feature embedder cannot load the mining classifier: {err}") from err
        self.features = classifier.model[:-2].eval()  # drop dropout + the class layer
        self.mean, self.std = classifier.mean, classifier.std
        self.name, self.dim, self.input_size, self.batch_size = "rcnn-feature", 128, CROP_SIZE, batch_size

    def embed(self, crops: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        import torch

        from fleetmine.discovery.tensors import to_tensor

        out = [np.zeros((0, self.dim), np.float32)]
        with torch.inference_mode():
            for i in range(0, len(crops), self.batch_size):
                x = to_tensor(crops[i:i + self.batch_size], self.input_size)
                out.append(self.features((x - self.mean) / self.std).numpy())
        return np.concatenate(out).astype(np.float32)


EMBEDDERS: dict[str, Callable[..., Embedder]] = {
    "triplet-small": lambda weights=None, **kw: TripletEmbedder(weights, name="triplet-small", **kw),
    "triplet-resnet18": lambda weights=None, **kw: _resnet18(weights, **kw),
    "rcnn-feature": lambda weights=None, **kw: RCNNFeatureEmbedder(weights, **kw),
    "colour-histogram": lambda weights=None, **kw: ColourHistogramEmbedder(weights, **kw),
}


def _resnet18(weights: str | os.PathLike[str] | None, **kw: Any) -> Embedder:
    if weights is None:
        raise DiscoveryError("the triplet-resnet18 embedder needs a checkpoint (fleetmine embed train --backbone "
                             "resnet18); no weights ship with the package.")
    return TripletEmbedder(weights, name="triplet-resnet18", **kw)


def make_embedder(name: str = DEFAULT_EMBEDDER, weights: str | os.PathLike[str] | None = None, **options: Any) -> Embedder:
    """An embedder from the registry."""
    if name not in EMBEDDERS:
        raise DiscoveryError(f"embedder {name!r} is unknown; available: {', '.join(sorted(EMBEDDERS))}.")
    return EMBEDDERS[name](weights, **options)


def representative(embeddings: npt.NDArray[np.float32], owner: npt.NDArray[np.int64], n_tracks: int
                   ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """Per track, the crop embedding closest (Euclidean) to the mean of the track's crop embeddings.

    Returns (n_tracks, D) embeddings and (n_tracks,) the chosen crop index (-1 and NaN rows for
    tracks without crops).
    """
    d = embeddings.shape[1]
    out = np.full((n_tracks, d), np.nan, np.float32)
    chosen = np.full(n_tracks, -1, np.int64)
    order = np.argsort(owner, kind="stable")
    sorted_owner = owner[order]
    starts = np.flatnonzero(np.r_[True, sorted_owner[1:] != sorted_owner[:-1]]) if len(owner) else np.zeros(0, int)
    for s, e in zip(starts, np.r_[starts[1:], len(owner)], strict=True):
        idx = order[s:e]
        e_i = embeddings[idx]
        best = idx[int(np.argmin(np.linalg.norm(e_i - e_i.mean(0), axis=1)))]
        out[sorted_owner[s]] = embeddings[best]
        chosen[sorted_owner[s]] = best
    return out, chosen
