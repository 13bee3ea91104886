"""fleetmine.mining stage."""
