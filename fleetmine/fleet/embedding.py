"""The discovery step of the fleet's ``mine`` processor: a unique recording id per log and the
track embeddings computed on the worker that mined the tracks.

``recording_id`` names a log's recording ``<vehicle>-<first 12 hex digits of the log's SHA-256>``:
unique across the fleet (the content hash), meaningful (the vehicle) and stable across re-runs,
so the results of many logs read as one collection (``results/*/mine-*/collection``).

``embed_mined`` embeds every mined track of a result folder with the packaged default embedder
(``fleetmine.discovery``) and stores the ``embedding`` column in the result's tracks table, so
that ``fleetmine discover --store`` only clusters. The pool spreads this work over its workers.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Callable
from pathlib import Path

from fleetmine.core.collection import read_table

__all__ = ["embed_mined", "recording_id"]

Beat = Callable[[float, str], None]


def recording_id(vehicle: str, log_id: str) -> str:
    """``<vehicle>-<log hash[:12]>`` with the vehicle reduced to the collection's id characters."""
    name = re.sub(r"[^A-Za-z0-9_.\-]", "_", vehicle).strip("._-") or "vehicle"
    return f"{name}-{log_id[:12]}"


def embed_mined(out_dir: Path, recording: Path, rec_id: str, beat: Beat, lo: float = 0.9, hi: float = 1.0) -> int:
    """Embed the tracks of ``out_dir/collection`` (crops read from ``recording``); returns how many.

    The crops are not cached (a result folder holds results only); the recording is reached
    through a link named ``<rec_id>.mcap`` in a temporary folder outside ``out_dir``.
    """
    from fleetmine.discovery.crops import CropConfig
    from fleetmine.discovery.pipeline import EmbedConfig, embed_collection

    collection = out_dir / "collection"
    if len(read_table(collection, "tracks")) == 0:
        return 0
    beat(lo, "embed")

    def progress(_step: str, done: int, total: int) -> None:
        beat(lo + (hi - lo) * (done / total if total else 0.0), "embed")

    with tempfile.TemporaryDirectory(prefix="fleetmine-embed-") as links:
        link = Path(links) / f"{rec_id}.mcap"
        link.symlink_to(recording.resolve())
        config = EmbedConfig(crops=CropConfig(search=(Path(links),), cache=False))
        result = embed_collection(collection, config, progress=progress)
    beat(hi, "embedded")
    return len(result.crops)
