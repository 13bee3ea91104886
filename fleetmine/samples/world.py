"""The synthetic world as the stages' experiments and training scripts take it in.

The product does not import its test bed: a training routine or an experiment that needs drives
with ground truth takes a ``world`` argument with ``generate`` and ``record`` (see
``fleetmine.mining.train_classifier.DriveWorld``, ``fleetmine.adaptation.experiment``), and the
command line, the benchmarks and the tests hand in ``WORLD``, the synthetic world.
"""

from __future__ import annotations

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


WORLD = SyntheticWorld()
