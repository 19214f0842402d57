"""drivelab's configuration layer: the Hydra config tree and its composition (:mod:`.tree`),
the typed schemas that carry each key's type, default and range (:mod:`.schema`), the
up-front checks of a composed config (:mod:`.checks`) and the Hydra entry with its error
rewriting (:mod:`.cli`). Commands sit above it; the kernel modules below it never import it.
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

__all__ = [
    "CONF_DIR",
    "SWEEPS_DIR",
    "calc",
    "compose",
    "cpu_count",
    "plugin_searchpath",
    "register_resolvers",
    "steps_for",
    "with_plugin_searchpath",
]
