"""STF-SAC's settings as ``drivelab.scenarios`` entry points (this distribution's pyproject).

By name only (``suite=False``: not in the default suite); after the built-in nine in the
suite's listing (``order`` 100-105). Describes them only: :mod:`drivelab_stf.scenarios`
(highway-env) is imported when an env is made.
"""

from __future__ import annotations

from drivelab.sim.spec import ScenarioSpec

_S = "drivelab_stf.scenarios"

STF_HIGHWAY = ScenarioSpec(
    env_id="drivelab/STFHighway-v0",
    entry_point=f"{_S}:STFHighwayEnv",
    ability="overtaking",
    expert="idm",
    suite=False,
    order=100,
)
STF_INTERSECTION = ScenarioSpec(
    env_id="drivelab/STFIntersection-v0",
    entry_point=f"{_S}:STFIntersectionEnv",
    ability="give_way",
    expert="search",
    suite=False,
    order=101,
)
STF_OBSTACLES = ScenarioSpec(
    env_id="drivelab/STFObstacles-v0",
    entry_point=f"{_S}:STFObstaclesEnv",
    ability="overtaking",
    expert="idm",
    suite=False,
    order=102,
)
# the third table's setups under names of their own (per-scenario rows of a report)
STF_OBSTACLES_AC = ScenarioSpec(
    env_id="drivelab/STFObstaclesAC-v0",
    entry_point=f"{_S}:STFObstaclesACEnv",
    ability="overtaking",
    expert="idm",
    suite=False,
    order=103,
)
STF_OBSTACLES_ACD = ScenarioSpec(
    env_id="drivelab/STFObstaclesACD-v0",
    entry_point=f"{_S}:STFObstaclesACDEnv",
    ability="overtaking",
    expert="idm",
    suite=False,
    order=104,
)
STF_OBSTACLES_ABCD = ScenarioSpec(
    env_id="drivelab/STFObstaclesABCD-v0",
    entry_point=f"{_S}:STFObstaclesABCDEnv",
    ability="overtaking",
    expert="idm",
    suite=False,
    order=105,
)
