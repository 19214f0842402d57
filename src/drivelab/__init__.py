"""drivelab: an experiment framework for end-to-end driving research.

Plugins (encoders, temporal modules, planners, losses) are found through entry points
(`drivelab.registry`), composed from Hydra YAML (`drivelab.compose`) and trained with
Lightning (`drivelab.training`). The data flow is in README.md ("Configs").

With `THP_MEM_ALLOC_ENABLE=1` in the environment (torch's huge pages for large CPU tensors),
importing drivelab keeps glibc's heap for the smaller ones (`drivelab.hugepages`).
"""

from drivelab.hugepages import enable_huge_pages

enable_huge_pages()

__version__ = "0.1.0"
