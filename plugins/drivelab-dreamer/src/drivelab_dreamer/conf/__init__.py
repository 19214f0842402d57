"""Hydra config folders of drivelab-dreamer (the drivelab.conf entry point adds them)."""
