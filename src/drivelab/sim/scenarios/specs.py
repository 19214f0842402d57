"""The built-in suite as ``drivelab.scenarios`` entry points (drivelab's pyproject.toml).

The nine-scenario suite standing in for Bench2Drive's five abilities (TEX-Drive Table 2)
registers through the same group as any third party's scenario; this module only describes
them (:class:`drivelab.sim.spec.ScenarioSpec`) and imports no env. ``order`` keeps the
suite's order (collection, evaluation and tables run in it). ``randomize`` is how far
``+collect.randomize`` may widen each one's traffic (:mod:`drivelab.sim.randomize`), sized so
that the privileged expert still solves it (docs/randomize.md has the measured table).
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
    randomize={
        "ego_speed": (16.0, 24.0),
        "lane1_vehicles": (3, 8),  # denser traffic in the lane to merge into
        "lane1_gap": (9.0, 50.0),  # shorter gaps
        "lane1_speed": (16.0, 26.0),
        "lane0_speed": (20.0, 30.0),
    },
)
MAIN_ROAD_MERGE = ScenarioSpec(
    env_id="drivelab/MainRoadMerge-v0",
    entry_point=f"{_S}.merging:MainRoadMergeEnv",
    ability="merging",
    expert="idm",
    order=1,
    randomize={
        "ego_speed": (20.0, 28.0),
        "merge_gap": (6.0, 24.0),  # the merger cuts in closer
        "merge_slower": (2.0, 7.0),
        "merge_time": (2.5, 5.0),
        "lane0_vehicles": (1, 5),
    },
)
OVERTAKE = ScenarioSpec(
    env_id="drivelab/Overtake-v0",
    entry_point=f"{_S}.overtaking:OvertakeEnv",
    ability="overtaking",
    expert="idm",
    order=2,
    randomize={
        "ego_speed": (14.0, 22.0),
        "leader_distance": (55.0, 110.0),
        "leader_speed": (2.0, 10.0),
        "stopped_probability": (0.2, 0.7),
        "left_vehicles": (1, 6),  # busier passing lane
        "left_speed": (18.0, 27.0),
    },
)
HARD_BRAKE = ScenarioSpec(
    env_id="drivelab/HardBrake-v0",
    entry_point=f"{_S}.emergency:HardBrakeEnv",
    ability="emergency_brake",
    expert="idm",
    order=3,
    randomize={
        "ego_speed": (20.0, 29.0),
        "leader_distance": (22.0, 40.0),
        "brake_time": (1.5, 6.0),
        "brake_decel": (4.5, 7.5),  # harder braking
        "brake_to": (0.0, 8.0),
        "hold": (0.5, 3.5),
        "left_vehicles": (0, 4),
    },
)
CUT_IN = ScenarioSpec(
    env_id="drivelab/CutIn-v0",
    entry_point=f"{_S}.emergency:CutInEnv",
    ability="emergency_brake",
    expert="idm",
    order=4,
    randomize={
        "ego_speed": (20.0, 29.0),
        "cut_gap": (3.0, 14.0),  # a closer cut-in
        "cut_time": (0.3, 2.5),
        "slow_down": (3.0, 12.0),
        "cut_decel": (1.5, 4.5),
        "left_vehicles": (0, 3),
    },
)
INTERSECTION = ScenarioSpec(
    env_id="drivelab/Intersection-v0",
    entry_point=f"{_S}.intersection:IntersectionEnv",
    ability="give_way",
    expert="search",
    order=5,
    randomize={
        "initial_vehicle_count": (5, 11),  # a busier junction
        "spawn_probability": (0.3, 0.9),
    },
)
ROUNDABOUT = ScenarioSpec(
    env_id="drivelab/Roundabout-v0",
    entry_point=f"{_S}.roundabout:RoundaboutEnv",
    ability="give_way",
    expert="search",
    order=6,
    randomize={
        "ring_vehicles": (0, 3),  # a busier ring
        "spawn_probability": (0.25, 0.8),
        "max_vehicles": (6, 10),
    },
)
TRAFFIC_LIGHT = ScenarioSpec(
    env_id="drivelab/TrafficLight-v0",
    entry_point=f"{_S}.traffic_sign:TrafficLightEnv",
    ability="traffic_sign",
    expert="search",
    order=7,
    randomize={
        "vehicles_count": (3, 8),
        "green_time": (5.0, 8.0),
        "red_time": (4.0, 7.0),
        "light_distance": (40.0, 100.0),
        "ego_speed": (10.0, 14.0),
    },
)
SPEED_LIMIT = ScenarioSpec(
    env_id="drivelab/SpeedLimit-v0",
    entry_point=f"{_S}.traffic_sign:SpeedLimitEnv",
    ability="traffic_sign",
    expert="idm",
    order=8,
    randomize={
        "vehicles_count": (3, 9),
        "zone_limit": (8.0, 16.0),
        "approach_length": (120.0, 200.0),  # less room to slow down
        "zone_length": (80.0, 180.0),
        "ego_speed": (18.0, 23.0),
    },
)
