"""drivelab's configuration layer: the Hydra config tree and its composition (:mod:`.tree`),
the typed schemas that carry each key's type, default and range (:mod:`.schema`), the
up-front checks of a composed config (:mod:`.checks`) and the Hydra entry with its error
rewriting (:mod:`.cli`); :func:`read_yaml` reads a config or study file with one error
naming its file and line (:mod:`drivelab.files`). Commands sit above it; the kernel modules
below it never import it.
"""

from drivelab.config.tree import (
    CONF_DIR,
    SWEEPS_DIR,
    calc,
    compose,
    cpu_count,
    plugin_searchpath,
    register_resolvers,
    steps_for,
    with_plugin_searchpath,
)
from drivelab.files import read_yaml

__all__ = [
    "CONF_DIR",
    "SWEEPS_DIR",
    "calc",
    "compose",
    "cpu_count",
    "plugin_searchpath",
    "read_yaml",
    "register_resolvers",
    "steps_for",
    "with_plugin_searchpath",
]
