"""What a ``drivelab.scenarios`` entry point resolves to: one scenario, described, not built.

A scenario is its gymnasium env class, the ability it tests (TEX-Drive Table 2's five,
:data:`drivelab.sim.base.ABILITIES`), the expert that drives it (a name in
``drivelab.experts``) and whether the default suite runs it. The env class is named as a
``"module:Class"`` string, so reading a spec (listing the suite, checking a config) does not
import highway-env or the scenario; only making the env does.

``randomize`` declares how far collection may widen the scenario's traffic
(``+collect.randomize``, :mod:`drivelab.sim.randomize`): config key of the env's
``default_config()`` -> the widest ``(lo, hi)`` allowed. Its form is checked here; that each
key exists and each range contains the default is checked against the env class when the
declarations are first used (:func:`drivelab.sim.randomize.declarations`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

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
    #: config key of the env's ``default_config()`` -> the widest ``(lo, hi)`` collection may
    #: randomise it over (``+collect.randomize``, :mod:`drivelab.sim.randomize`); empty: none.
    #: A ``[lo, hi]`` default widens to a range inside it, a number is drawn from it per episode
    randomize: Mapping[str, tuple[float, float]] = field(default_factory=dict, hash=False)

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
        object.__setattr__(self, "randomize", self._check_randomize(self.randomize))

    def _check_randomize(self, value: object) -> dict[str, tuple[float, float]]:
        """``randomize`` as a plain dict of ``key -> (lo, hi)``: finite numbers, lo <= hi."""
        where = f"ScenarioSpec({self.env_id!r}): randomize"
        if not isinstance(value, Mapping):
            raise DrivelabError(
                f"{where} must map config keys to (lo, hi) limits, e.g. "
                f"{{'vehicles_count': (4, 10)}}; got {value!r}."
            )
        out: dict[str, tuple[float, float]] = {}
        for key, limits in value.items():
            pair = tuple(limits) if isinstance(limits, (list, tuple)) else ()
            numbers = len(pair) == 2 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in pair
            )
            if not isinstance(key, str) or not numbers or pair[0] > pair[1]:
                raise DrivelabError(
                    f"{where}[{key!r}]={limits!r}: give the widest range as (lo, hi), two "
                    f"finite numbers with lo <= hi."
                )
            out[key] = (pair[0], pair[1])
        return out

    @property
    def summary(self) -> str:
        """One line for ``python -m drivelab.plugins``."""
        where = "default suite" if self.suite else "by name only"
        return f"{self.ability}, expert {self.expert}, {where}: {self.env_id}"
