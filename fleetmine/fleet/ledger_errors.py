"""The ledger's retryable error, shared by the ledger registry and its SQL backends (a module of its
own so that the registry and the backends it loads do not import each other)."""

from __future__ import annotations

from fleetmine.core.errors import FleetError

__all__ = ["LedgerUnavailable"]


class LedgerUnavailable(FleetError):
    """The ledger could not be reached or was busy; the caller should retry with backoff."""
