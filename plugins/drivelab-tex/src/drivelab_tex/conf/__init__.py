"""Hydra config folders of drivelab-tex (on the search path via the drivelab.conf entry point)."""
