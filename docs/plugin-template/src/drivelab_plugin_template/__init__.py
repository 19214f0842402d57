"""Template drivelab plugin: a GRU waypoint planner (``template_gru``) and its Hydra config.

Keep this module light: drivelab imports it (as the parent of ``.conf``) only to locate the
config folder, so heavy imports (torch) belong in the modules the entry points name.
"""

__version__ = "0.1.0"
