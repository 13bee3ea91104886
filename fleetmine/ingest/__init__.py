"""fleetmine.ingest stage."""
