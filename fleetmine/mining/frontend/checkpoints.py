"""Reading torch checkpoint files: one reader for the classifier, the torchvision plug-ins, the
embedders (discovery) and the detector (adaptation), each raising its own stage's error. A module of
its own so that the classifier registry and its plug-ins do not import each other; in mining, the
first stage that uses torch (core stays torch-free)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from fleetmine.core.errors import FleetmineError, MiningError

__all__ = ["load_checkpoint", "read_checkpoint"]


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A torch checkpoint as a dict; MiningError when missing or unreadable."""
    return read_checkpoint(path, error=MiningError)


def read_checkpoint(path: str | os.PathLike[str], *, error: type[FleetmineError], what: str = "checkpoint file",
                    missing: type[Exception] | None = None) -> dict[str, Any]:
    """The checkpoint at ``path`` as a dict, tensors on the CPU (``weights_only``: no code is run).

    A missing file raises ``missing`` (default: ``error``); a file torch cannot load, or one that holds
    something other than a dict, raises ``error``; every message names the file and ``what`` it is.
    """
    import torch

    p = Path(path)
    if not p.is_file():
        raise (missing or error)(f"the {what} {str(p)!r} does not exist.")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for corrupt files
        raise error(f"the {what} {str(p)!r} could not be read as a torch checkpoint (does not load): {err}") from err
    if not isinstance(data, dict):
        raise error(f"the {what} {str(p)!r} holds a {type(data).__name__}, not a checkpoint dict.")
    return data
