"""fleetmine.fleet stage."""
