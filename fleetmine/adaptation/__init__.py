"""fleetmine.adaptation stage."""
