"""Template drivelab plugin: a GRU waypoint planner (``template_gru``) and its Hydra config;
a scenario (``template_follow``), its expert, a reward and a metric.

Keep this module light: drivelab imports it (as the parent of ``.conf``) only to locate the
config folder, so heavy imports (torch) belong in the modules the entry points name.
"""

__version__ = "0.1.0"
