"""What ``drivelab.rl`` optimises (``rl.reward``; docs/think2drive-env.md, docs/extending.md).

``rl.reward`` is None or ``{kind: scenario}`` (the scenario's own reward, summed over the held
control steps) or ``{kind: <name>, ...}``: a factory of the ``drivelab.rewards`` entry-point
group called with the other keys, returning a :class:`Reward` (``think2drive``: Think2Drive's
Eq. 8, plugin drivelab-dreamer). :func:`make_reward` builds it.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any, Protocol

from drivelab import registry
from drivelab.errors import UnknownPluginError
from drivelab.rl.observation import EnvConfigError
from drivelab.runs import to_plain

#: ``rl.reward.kind`` of the scenario's own reward (no ``drivelab.rewards`` plugin)
SCENARIO = "scenario"


class Reward(Protocol):
    """What a ``drivelab.rewards`` factory returns: the reward of each policy step."""

    def reset(self, env: Any) -> None:
        """A new episode of ``env`` starts (after its ``reset``)."""

    def step(
        self, env: Any, action: Any, status: Mapping[str, Any], dt: float
    ) -> tuple[float, bool]:
        """The reward of one policy step of ``dt`` s that applied ``action`` (``status``: its
        last ``info["drivelab"]``) and whether it ends the episode beyond what the scenario
        says."""


def make_reward(config: Mapping[str, Any] | None) -> Reward | None:
    """``rl.reward`` -> None (``kind: scenario``, the scenario's own reward) or the
    ``drivelab.rewards`` factory named by ``kind`` called with the other keys."""
    config = to_plain(config)
    if config is None:
        return None
    if not isinstance(config, Mapping):
        raise EnvConfigError(
            f"rl.reward must be a mapping {{kind: scenario}} or {{kind: <a drivelab.rewards "
            f"name>, ...}}, got {config!r}"
        )
    kwargs = dict(config)
    kind = kwargs.pop("kind", SCENARIO)
    if kind == SCENARIO:
        if kwargs:
            raise EnvConfigError(
                f"rl.reward.kind=scenario takes no arguments, got {sorted(kwargs)}; the "
                f"scenario's reward is configured by the scenario (env.overrides)"
            )
        return None
    try:
        factory = registry.get(registry.REWARDS, str(kind))
    except UnknownPluginError as exc:
        raise EnvConfigError(f"rl.reward.kind={kind!r} (or kind: {SCENARIO}): {exc}") from exc
    valid = list(inspect.signature(factory).parameters)
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise EnvConfigError(f"rl.reward ({kind}) has unknown keys {unknown}; valid keys: {valid}")
    return factory(**kwargs)
