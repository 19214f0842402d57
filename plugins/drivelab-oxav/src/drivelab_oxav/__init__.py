"""Open X-AV (DiffusionLTF, LTF, multi-source heads) as drivelab plugins."""
