"""What a ``drivelab.scenarios`` entry point resolves to: one scenario, described, not built.

A scenario is its gymnasium env class, the ability it tests (TEX-Drive Table 2's five,
:data:`drivelab.sim.base.ABILITIES`), the expert that drives it (a name in
``drivelab.experts``) and whether the default suite runs it. The env class is named as a
``"module:Class"`` string, so reading a spec (listing the suite, checking a config) does not
import highway-env or the scenario; only making the env does.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from drivelab.errors import DrivelabError
from drivelab.sim.base import ABILITIES

_ENV_ID = re.compile(r"^[\w.-]+/[\w.-]+-v\d+$")
_ENTRY = re.compile(r"^[\w.]+:[\w.]+$")


@dataclass(frozen=True)
class ScenarioSpec:
    """One scenario of the ``drivelab.scenarios`` group (its name is the entry point's)."""

    #: gymnasium id, ``namespace/Name-vN`` (``gym.make(env_id)`` works once registered)
    env_id: str
    #: the env class, ``"module:Class"`` (imported only when the env is made)
    entry_point: str
    #: which of :data:`drivelab.sim.base.ABILITIES` it tests (the per-ability tables)
    ability: str
    #: the expert factory that drives it: a name in the ``drivelab.experts`` group
    expert: str
    #: part of the default suite (``eval.scenarios: null``, ``collect``'s default, the
    #: ability tables); False: valid by name only
    suite: bool = True
    #: where the suite lists it: scenarios run in (order, name) order (collection,
    #: evaluation, tables), so an installed plugin never reorders the others; the built-in
    #: nine are 0-8, a plugin's default comes after them
    order: int = 1000

    def __post_init__(self) -> None:
        if self.ability not in ABILITIES:
            raise DrivelabError(
                f"ScenarioSpec({self.env_id!r}): ability={self.ability!r} is not one of "
                f"drivelab's abilities {list(ABILITIES)}."
            )
        if not _ENV_ID.match(self.env_id):
            raise DrivelabError(
                f"ScenarioSpec: env_id={self.env_id!r} is not a gymnasium id "
                f"'namespace/Name-vN' (e.g. 'myplugin/StopAndGo-v0')."
            )
        if not _ENTRY.match(self.entry_point):
            raise DrivelabError(
                f"ScenarioSpec({self.env_id!r}): entry_point={self.entry_point!r} must name "
                f"the env class as 'package.module:Class'."
            )

    @property
    def summary(self) -> str:
        """One line for ``python -m drivelab.plugins``."""
        where = "default suite" if self.suite else "by name only"
        return f"{self.ability}, expert {self.expert}, {where}: {self.env_id}"
