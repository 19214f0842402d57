"""drivelab: an experiment framework for end-to-end driving research.

Plugins (encoders, temporal modules, planners, losses) are found through entry points
(`drivelab.registry`), composed from Hydra YAML (`drivelab.compose`) and trained with
Lightning (`drivelab.training`). The data flow is in README.md ("Configs").

Importing drivelab turns on transparent huge pages for torch's large CPU tensors
(`drivelab.hugepages`), before torch is imported through it.
"""

from drivelab.hugepages import enable_huge_pages

enable_huge_pages()

__version__ = "0.1.0"
