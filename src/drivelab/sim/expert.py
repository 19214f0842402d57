"""The privileged expert: IDM/MOBIL where it suffices, look-ahead search where it does not.

Each scenario names its expert (:attr:`drivelab.sim.spec.ScenarioSpec.expert`, a name in
the ``drivelab.experts`` entry-point group; ``ScenarioMixin.expert_kind`` for an env made
outside the suite); :func:`make_expert` calls that factory and returns an object with
``reset(env)`` and ``act(env) -> [acc, steer]`` (ContinuousAction in [-1, 1]) that reads
the simulator's privileged state. drivelab's own experts, ``idm``
(:class:`drivelab.sim.expert_idm.IDMExpert`) and ``search``
(:class:`drivelab.sim.expert_search.SearchExpert`), are deterministic given the env state.
:func:`measure` drives the suite with them and prints their success rates.

This module sits above the experts and the suite; they do not import it.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from drivelab import registry
from drivelab.errors import DrivelabError
from drivelab.sim.suite import SCENARIOS, register_envs


class Expert(Protocol):
    def reset(self, env: Any) -> None: ...

    def act(self, env: Any) -> np.ndarray: ...


def expert_name(env: Any) -> str:
    """The ``drivelab.experts`` name that drives ``env``: its scenario spec's ``expert``
    when gymnasium made it from a registered scenario, else the env's ``expert_kind``."""
    env_id = getattr(getattr(env, "spec", None), "id", None)
    for name in SCENARIOS if env_id is not None else ():
        if SCENARIOS[name].env_id == env_id:
            return SCENARIOS[name].expert
    kind = getattr(env.unwrapped, "expert_kind", None)
    if not isinstance(kind, str):
        raise DrivelabError(
            f"{type(env.unwrapped).__name__} is no registered scenario and declares no "
            f"expert_kind; name one of drivelab.experts: "
            f"{', '.join(registry.available(registry.EXPERTS))}."
        )
    return kind


def make_expert(env: Any) -> Expert:
    """The expert for ``env``'s scenario: the scenario's own ``make_expert()`` where it
    brings a specialised one, else the ``drivelab.experts`` factory it names, called with
    no arguments (an unknown name: the registry's error listing the installed experts)."""
    factory = getattr(env.unwrapped, "make_expert", None)
    if callable(factory):
        return factory()
    return registry.get(registry.EXPERTS, expert_name(env))()


def measure(
    names: list[str] | None = None, seeds: range = range(100), policy: str = "expert"
) -> dict[str, dict[str, float]]:
    """Success/crash/timeout rates of the expert (``policy="expert"``) or a zero action
    (``"zero"``) over ``seeds`` per scenario, with wall time per episode; prints a table."""
    register_envs()
    names = names or ["ramp_merge", "main_road_merge", "overtake", "hard_brake", "cut_in"]
    table = {}
    for name in names:
        env = gym.make(SCENARIOS[name].env_id)
        counts = {"success": 0, "crashed": 0, "hit_static": 0, "timed_out": 0, "off_road": 0}
        t0 = time.perf_counter()
        for seed in seeds:
            env.reset(seed=seed)
            expert = make_expert(env) if policy == "expert" else None
            if expert is not None:
                expert.reset(env)
            done = False
            while not done:
                action = expert.act(env) if expert is not None else np.zeros(2, np.float32)
                _, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            st = info["drivelab"]
            for key in ("success", "crashed", "hit_static", "timed_out"):
                counts[key] += int(st[key])
            counts["off_road"] += int(st["off_road_steps"] > 0)
        wall = (time.perf_counter() - t0) / len(seeds)
        env.close()
        table[name] = {k: c / len(seeds) for k, c in counts.items()} | {"wall_s": wall}
        row = table[name]
        print(
            f"{name:16s} {policy:6s} success {row['success']:.2f} crash {row['crashed']:.2f} "
            f"static {row['hit_static']:.2f} timeout {row['timed_out']:.2f} "
            f"offroad {row['off_road']:.2f}  {wall:.2f} s/episode",
            flush=True,
        )
    return table
