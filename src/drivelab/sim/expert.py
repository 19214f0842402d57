"""The privileged expert: IDM/MOBIL where it suffices, look-ahead search where it does not.

Each scenario names its expert kind (``ScenarioMixin.expert_kind``, also in
:data:`drivelab.sim.suite.SCENARIOS`); :func:`make_expert` returns an object with
``reset(env)`` and ``act(env) -> [acc, steer]`` (ContinuousAction in [-1, 1]) that reads
the simulator's privileged state. Both kinds are deterministic given the env state.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Expert(Protocol):
    def reset(self, env: Any) -> None: ...

    def act(self, env: Any) -> np.ndarray: ...


def make_expert(env: Any) -> Expert:
    """The expert for ``env``'s scenario (reads ``env.unwrapped.expert_kind``)."""
    scenario = env.unwrapped
    kind = getattr(scenario, "expert_kind", None)
    factory = getattr(scenario, "make_expert", None)
    if callable(factory):  # a scenario may bring a specialised expert of its own
        return factory()
    if kind == "idm":
        from drivelab.sim.expert_idm import IDMExpert

        return IDMExpert()
    if kind == "search":
        from drivelab.sim.expert_search import SearchExpert

        return SearchExpert()
    raise ValueError(f"{type(scenario).__name__} declares no expert_kind ('idm' or 'search')")
