"""The fleetmine error hierarchy: one root, one subclass per stage.

Messages are full sentences that name the file, line or value at fault; raise them ``from`` the
underlying error so the cause stays visible. OS errors (``FileNotFoundError``...) stay builtin.
"""

from __future__ import annotations

__all__ = [
    "AdaptationError",
    "ContractError",
    "DiscoveryError",
    "FleetError",
    "FleetmineError",
    "IngestError",
    "MiningError",
    "ReportError",
    "SamplesError",
]


class FleetmineError(Exception):
    """Root of every error fleetmine raises on purpose."""


class ContractError(FleetmineError):
    """A file or message does not follow the unified MCAP / collection contract (fleetmine.core)."""


class SamplesError(FleetmineError):
    """The synthetic-world generator was asked for something it cannot make."""


class IngestError(FleetmineError):
    """A source recording cannot be read or converted (fleetmine.ingest)."""


class MiningError(FleetmineError):
    """Track mining failed on a recording (fleetmine.mining)."""


class DiscoveryError(FleetmineError):
    """Category discovery failed (fleetmine.discovery)."""


class AdaptationError(FleetmineError):
    """Detector adaptation failed (fleetmine.adaptation)."""


class FleetError(FleetmineError):
    """The worker pool, ledger, blob store or transport failed (fleetmine.fleet)."""


class ReportError(FleetmineError):
    """A report or viewer layout cannot be made from the given outputs (fleetmine.report)."""
