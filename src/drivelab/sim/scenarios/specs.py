"""The built-in suite as ``drivelab.scenarios`` entry points (drivelab's pyproject.toml).

The nine-scenario suite standing in for Bench2Drive's five abilities (TEX-Drive Table 2)
registers through the same group as any third party's scenario; this module only describes
them (:class:`drivelab.sim.spec.ScenarioSpec`) and imports no env. ``order`` keeps the
suite's order (collection, evaluation and tables run in it).
"""

from __future__ import annotations

from drivelab.sim.spec import ScenarioSpec

_S = "drivelab.sim.scenarios"

RAMP_MERGE = ScenarioSpec(
    env_id="drivelab/RampMerge-v0",
    entry_point=f"{_S}.merging:RampMergeEnv",
    ability="merging",
    expert="search",
    order=0,
)
MAIN_ROAD_MERGE = ScenarioSpec(
    env_id="drivelab/MainRoadMerge-v0",
    entry_point=f"{_S}.merging:MainRoadMergeEnv",
    ability="merging",
    expert="idm",
    order=1,
)
OVERTAKE = ScenarioSpec(
    env_id="drivelab/Overtake-v0",
    entry_point=f"{_S}.overtaking:OvertakeEnv",
    ability="overtaking",
    expert="idm",
    order=2,
)
HARD_BRAKE = ScenarioSpec(
    env_id="drivelab/HardBrake-v0",
    entry_point=f"{_S}.emergency:HardBrakeEnv",
    ability="emergency_brake",
    expert="idm",
    order=3,
)
CUT_IN = ScenarioSpec(
    env_id="drivelab/CutIn-v0",
    entry_point=f"{_S}.emergency:CutInEnv",
    ability="emergency_brake",
    expert="idm",
    order=4,
)
INTERSECTION = ScenarioSpec(
    env_id="drivelab/Intersection-v0",
    entry_point=f"{_S}.intersection:IntersectionEnv",
    ability="give_way",
    expert="search",
    order=5,
)
ROUNDABOUT = ScenarioSpec(
    env_id="drivelab/Roundabout-v0",
    entry_point=f"{_S}.roundabout:RoundaboutEnv",
    ability="give_way",
    expert="search",
    order=6,
)
TRAFFIC_LIGHT = ScenarioSpec(
    env_id="drivelab/TrafficLight-v0",
    entry_point=f"{_S}.traffic_sign:TrafficLightEnv",
    ability="traffic_sign",
    expert="search",
    order=7,
)
SPEED_LIMIT = ScenarioSpec(
    env_id="drivelab/SpeedLimit-v0",
    entry_point=f"{_S}.traffic_sign:SpeedLimitEnv",
    ability="traffic_sign",
    expert="idm",
    order=8,
)
