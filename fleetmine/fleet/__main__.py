"""``python -m fleetmine.fleet``: the fleet commands alone (same as ``fleetmine upload|worker|status|pool``)."""

from __future__ import annotations

from fleetmine.fleet.cli import standalone

if __name__ == "__main__":
    standalone()()
