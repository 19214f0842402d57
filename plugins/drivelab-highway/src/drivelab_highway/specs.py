"""The ``drivelab.scenarios`` entry point of this distribution (its pyproject): what the
suite needs to know about ``highway_fast``; reading it imports neither highway-env nor the
env (:mod:`drivelab_highway.env` is imported when the env is made).

By name only (``suite=False``): the default suite and its tables stay the built-in nine;
``eval.scenarios=[highway_fast]``, ``collect.scenarios=[highway_fast]`` and
``python -m drivelab.rl env=highway_fast`` name it. Ability ``overtaking``: highway-fast-v0
is dense three-lane traffic whose cars start at 23-25 m/s behind and ahead of an ego that
wants 25 m/s, so keeping speed means passing them by lane changes. It has no merge,
junction, sign or scripted hard braking for the other four abilities.
Expert ``idm``: drivelab's IDM/MOBIL expert (:class:`drivelab.sim.expert_idm.IDMExpert`)
needs no hint from the env on a straight highway.
"""

from __future__ import annotations

from drivelab.sim.spec import ScenarioSpec

HIGHWAY_FAST = ScenarioSpec(
    env_id="drivelab_highway/HighwayFast-v0",
    entry_point="drivelab_highway.env:HighwayFastEnv",
    ability="overtaking",
    expert="idm",
    suite=False,
    order=200,  # after the built-in nine (0-8) and STF-SAC's settings (100-105)
)
