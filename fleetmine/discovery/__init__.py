"""fleetmine.discovery stage."""
