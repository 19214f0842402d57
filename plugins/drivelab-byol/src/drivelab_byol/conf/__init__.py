"""Hydra config folders of drivelab-byol (on the search path via the drivelab.conf entry point)."""
