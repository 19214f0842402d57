"""drivelab: an experiment framework for end-to-end driving research.

Plugins (encoders, temporal modules, planners, losses) are found through entry points
(`drivelab.registry`), composed from Hydra YAML (`drivelab.compose`) and trained with
Lightning (`drivelab.training`). The data flow is in README.md ("Configs").
"""

__version__ = "0.1.0"
