"""Hydra config folders of drivelab-oxav (on the search path via the drivelab.conf entry point)."""
