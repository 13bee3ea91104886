"""The synthetic world as the stages' experiments and training scripts take it in.

The product does not import its test bed: a training routine or an experiment that needs drives
with ground truth takes a ``world`` argument with ``generate`` and ``record`` (see
``fleetmine.mining.train_classifier.DriveWorld``, ``fleetmine.adaptation.experiment``), and the
command line, the benchmarks and the tests hand in ``WORLD``, the synthetic world.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from fleetmine.samples.domain import Domain
from fleetmine.samples.drive import Drive, generate
from fleetmine.samples.writers.common import feed
from fleetmine.samples.writers.ground_truth import GroundTruthSink
from fleetmine.samples.writers.mcap import McapSink

__all__ = ["WORLD", "SyntheticWorld"]


@dataclass(frozen=True)
class SyntheticWorld:
    """Seeded drives (``generate``) and their unified MCAP + ground-truth folder (``record``)."""

    def generate(self, *, kind: str, frames: int, seed: int, size: str, domain: Domain | str = "default") -> Drive:
        return generate(kind=kind, frames=frames, seed=seed, size=size, domain=domain)

    def record(self, drive: Drive, mcap: str | Path, gt_dir: str | Path) -> None:
        """Render ``drive`` once into the MCAP ``mcap`` and the ground-truth folder ``gt_dir``."""
        feed(drive, [McapSink(drive, mcap), GroundTruthSink(drive, gt_dir)])

    def gt_collection(self, out: str | Path, *, seeds: Sequence[int], frames: int, frame_stride: int = 1,
                      size: str = "small", domain: str = "default") -> Path:
        """Seeded drives rendered into ``out`` with their ground-truth objects as a track collection
        (``fleetmine.samples.collection.make_gt_collection``); the collection folder."""
        from fleetmine.samples.collection import SyntheticCollectionConfig, make_gt_collection

        return make_gt_collection(out, SyntheticCollectionConfig(seeds=tuple(seeds), frames=frames,
                                                                 frame_stride=frame_stride, size=size, domain=domain))


WORLD = SyntheticWorld()
