"""Crop arrays to network input tensors, shared by training and the embedders (a module of its own
so that the two do not import each other)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["to_tensor"]


def to_tensor(crops: npt.NDArray[np.uint8], size: int):
    """(N, S, S, 3) uint8 -> (N, 3, size, size) float in [0, 1] (area-resized when S != size)."""
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float().div_(255.0)
    if x.shape[-1] != size:
        x = F.interpolate(x, size=(size, size), mode="area" if x.shape[-1] > size else "bilinear")
    return x
