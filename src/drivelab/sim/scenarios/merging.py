"""Merging on the merge-v1 map: the ego merges from the ramp, or yields to a car merging in.

Map (highway-env's ``MergeEnv._make_road``, x east, y down): main road lanes 0 (y=0) and 1
(y=4) over a-b (x 0-230), b-c (230-310), c-d (310-460); the ramp j-k (x 0-150, y=14.5)
bends over k-b (150-230) into lane 2 of b-c (y=8), which ends at an obstacle at x=310. Only
on b-c can one move from lane 2 to lane 1. All lanes get a 30 m/s limit (merge-v1 keeps
StraightLane's 20 m/s default, which caps IDM traffic at 20 m/s). NPCs keep their lanes.
"""

from __future__ import annotations

import copy
from typing import Any, ClassVar

import numpy as np
from highway_env.envs.merge_env import MergeEnv
from highway_env.road.road import LaneIndex
from highway_env.vehicle.kinematics import Vehicle

from drivelab.sim.base import BASE_CONFIG
from drivelab.sim.expert_idm import RampMergeSearchExpert
from drivelab.sim.scenarios.highway import LEFT, NPC_TYPE, STRAIGHT, HighwayScenarioMixin
from drivelab.sim.vehicles import PinnedIDMVehicle, idm, neighbours

RAMP_LANES = (("j", "k", 0), ("k", "b", 0), ("b", "c", 2))
MERGE_LANE: LaneIndex = ("b", "c", 1)  # the main-road lane next to the ramp's parallel part
RAMP_END_X = 310.0  # end of ("b", "c", 2), where the obstacle stands
MERGED_OFFSET = 1.0  # m: |lateral offset| in a main lane under which the ego has merged


class ForcedMergeVehicle(PinnedIDMVehicle):
    """Ramp car that steers into :data:`MERGE_LANE` once past ``merge_x`` whoever is there,
    keeping its speed except for IDM behind cars already in that lane (the ramp's end
    obstacle is ignored: it is always gone from the lane by then)."""

    def __init__(
        self,
        road: Any,
        position: Any,
        heading: float = 0.0,
        speed: float = 0.0,
        merge_x: float = 250.0,
        **kwargs: Any,
    ) -> None:
        super().__init__(road, position, heading, speed, **kwargs)
        self.merge_x = merge_x
        self.merging = False

    def act(self, action: Any = None) -> None:
        if self.crashed:
            return
        self.follow_road()
        if (
            not self.merging
            and self.target_lane_index[:2] == MERGE_LANE[:2]
            and self.position[0] >= self.merge_x
        ):
            self.merging = True
            self.target_lane_index = MERGE_LANE
        steering = np.clip(
            self.steering_control(self.target_lane_index),
            -self.MAX_STEERING_ANGLE,
            self.MAX_STEERING_ANGLE,
        )
        lane = MERGE_LANE if self.target_lane_index[0] != "c" else self.target_lane_index
        front, d, _, _ = neighbours(self.road, self, lane)
        acc = np.clip(idm(self, front, d), -self.ACC_MAX, self.ACC_MAX)
        Vehicle.act(self, {"steering": float(steering), "acceleration": float(acc)})


class MergeScenario(HighwayScenarioMixin, MergeEnv):
    """The merge-v1 map with drivelab's config, a 30 m/s limit and no ``action in [0, 2]``
    reward (which raises under ContinuousAction)."""

    ability: ClassVar[str] = "merging"
    expert_kind: ClassVar[str]

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(copy.deepcopy(BASE_CONFIG))
        cfg.update(
            {
                "neighbour_vehicles_connected_lanes": True,  # the v1 behaviour
                "other_vehicles_type": NPC_TYPE,
                "speed_limit": 30.0,
            }
        )
        return cfg

    def _reset(self) -> None:
        self._make_road()
        self._make_vehicles()

    def _make_road(self) -> None:
        super()._make_road()
        for lane in self.road.network.lanes_list():
            lane.speed_limit = self.config["speed_limit"]

    def _spawn_ego(self, lane_index: LaneIndex, x: float, speed: float) -> Vehicle:
        lane = self.road.network.get_lane(lane_index)
        s = lane.local_coordinates(np.array([x, 0.0]))[0]
        ego = self.action_type.vehicle_class(
            self.road, lane.position(s, 0.0), lane.heading_at(s), speed
        )
        self.road.vehicles.append(ego)
        self.vehicle = ego
        return ego

    def _spawn(
        self, cls: type, lane_index: LaneIndex, x: float, speed: float, **kwargs: Any
    ) -> Vehicle:
        if lane_index[:2] in (("a", "b"), ("b", "c"), ("c", "d")) and lane_index[2] < 2:
            lane_index = self._main_lane(lane_index[2], x)
        lane = self.road.network.get_lane(lane_index)
        s = lane.local_coordinates(np.array([x, 0.0]))[0]
        kwargs = {
            "target_lane_index": lane_index,
            "target_speed": speed,
            "enable_lane_change": False,
            **kwargs,
        }
        v = cls(self.road, lane.position(s, 0.0), lane.heading_at(s), speed, **kwargs)
        self.road.vehicles.append(v)
        return v

    def _traffic(
        self,
        lane_id: int,
        lo: float,
        hi: float,
        count: int,
        gap: tuple[float, float],
        speed: tuple[float, float],
    ) -> list[Vehicle]:
        """``count`` IDM cars on main lane ``lane_id`` of a-b from x=``lo`` on, bumper gaps
        drawn from ``gap``, stopping at ``hi``."""
        out = []
        x = lo + float(self.np_random.uniform(0.0, gap[1]))
        for _ in range(count):
            if x > hi:
                break
            out.append(
                self._spawn(
                    PinnedIDMVehicle, ("a", "b", lane_id), x, float(self.np_random.uniform(*speed))
                )
            )
            x += Vehicle.LENGTH + float(self.np_random.uniform(*gap))
        return out

    @staticmethod
    def _main_lane(lane_id: int, x: float) -> LaneIndex:
        """The main-road lane ``lane_id`` on the segment that contains ``x``."""
        edge = ("a", "b") if x < 230.0 else ("b", "c") if x < 310.0 else ("c", "d")
        return (*edge, lane_id)

    @staticmethod
    def _ramp_lane(x: float) -> LaneIndex:
        return ("j", "k", 0) if x < 150.0 else ("k", "b", 0)

    def merged(self) -> bool:
        """Ego (achieved position, not a command) within MERGED_OFFSET of a main lane centre."""
        ego = self.vehicle
        if ego.lane_index in RAMP_LANES or not ego.on_road:
            return False
        return abs(ego.lane.local_coordinates(ego.position)[1]) <= MERGED_OFFSET

    def expert_target_speed(self) -> float:
        return self._cruise_speed


class RampMergeEnv(MergeScenario):
    """The ego starts on the ramp and must merge into lane 1's traffic before the ramp ends.
    Success: merged (achieved position) and at the finish on c-d, without collision.
    Command: ``left`` until merged, then ``straight``. Expert: :class:`RampMergeSearchExpert`
    (an IDM ego waits at the ramp's end until time runs out, docs/architecture.md
    "highway-env facts")."""

    expert_kind = "search"

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(
            {
                "duration": 25,  # s
                "finish_x": 420.0,  # m, on c-d
                "ego_x": [60.0, 110.0],  # start on j-k (merge zone at 230-310)
                "ego_speed": [18.0, 22.0],
                "lane1_vehicles": [4, 6],
                "lane1_gap": [12.0, 45.0],  # bumper gaps between lane-1 cars (m)
                "lane1_speed": [19.0, 24.0],
                "lane0_vehicles": [2, 3],
                "lane0_speed": [22.0, 28.0],
                "cruise_speed": 25.0,
            }
        )
        return cfg

    def _make_vehicles(self) -> None:
        c, rng = self.config, self.np_random
        self._cruise_speed = c["cruise_speed"]
        x0 = float(rng.uniform(*c["ego_x"]))
        self._spawn_ego(self._ramp_lane(x0), x0, float(rng.uniform(*c["ego_speed"])))
        lo, hi = c["lane1_vehicles"]
        self._traffic(
            1,
            0.0,
            200.0,
            int(rng.integers(lo, hi + 1)),
            tuple(c["lane1_gap"]),
            tuple(c["lane1_speed"]),
        )
        lo, hi = c["lane0_vehicles"]
        self._traffic(
            0, 0.0, 220.0, int(rng.integers(lo, hi + 1)), (25.0, 80.0), tuple(c["lane0_speed"])
        )
        self._merged_once = False
        self._start_tracking([*RAMP_LANES, ("c", "d", 1)], c["finish_x"])

    def _track_scenario(self) -> None:
        self._merged_once = self._merged_once or self.merged()

    def _goal_reached(self) -> bool:
        return (
            super()._goal_reached() and self.merged() and self.vehicle.lane_index[:2] == ("c", "d")
        )

    def _extras(self) -> dict[str, Any]:
        return {"merged": self._merged_once}

    def command(self) -> int:
        return STRAIGHT if self.merged() else LEFT

    def route_lanes(self) -> list[LaneIndex]:
        """Ramp, then both lanes of the parallel part (ramp lane 2 and the lane to merge
        into), then main lane 1: where the ego may drive on its way to the finish."""
        return [*RAMP_LANES, MERGE_LANE, ("c", "d", 1)]

    def on_ramp(self) -> bool:
        return not self.merged()

    def merge_lane(self) -> LaneIndex | None:
        """The lane to merge into when that is possible from here (on b-c), else None."""
        ego = self.vehicle
        return MERGE_LANE if ego.lane_index[:2] == MERGE_LANE[:2] else None

    @staticmethod
    def ramp_end_x() -> float:
        return RAMP_END_X

    def expert_preferred_lane(self) -> int | None:
        lane = self.vehicle.lane_index
        return MERGE_LANE[2] if lane == RAMP_LANES[-1] else lane[2]

    def make_expert(self) -> Any:
        """The scenario's expert (read by :func:`drivelab.sim.expert.make_expert`)."""
        return RampMergeSearchExpert()


class MainRoadMergeEnv(MergeScenario):
    """The ego drives in main lane 1; a slower car comes down the ramp and merges into lane 1
    just ahead of it, whoever is there. A constant-speed ego rear-ends it; success is
    reaching the finish without collision. Command: ``straight`` (stay in lane 1)."""

    expert_kind = "idm"

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(
            {
                "duration": 20,  # s
                "finish_x": 440.0,
                "ego_speed": [22.0, 26.0],
                "merge_time": [3.0, 5.0],  # s until the merger starts its lane change
                "merge_x": [235.0, 265.0],  # where it starts it
                "merge_gap": [8.0, 20.0],  # its bumper gap ahead of the ego then (m)
                "merge_slower": [3.0, 7.0],  # it drives this much slower than the ego (m/s)
                "lane0_vehicles": [2, 3],
            }
        )
        return cfg

    def _make_vehicles(self) -> None:
        c, rng = self.config, self.np_random
        v_e = float(rng.uniform(*c["ego_speed"]))
        t_m, x_m = float(rng.uniform(*c["merge_time"])), float(rng.uniform(*c["merge_x"]))
        gap = float(rng.uniform(*c["merge_gap"]))
        v_m = v_e - float(rng.uniform(*c["merge_slower"]))
        self._cruise_speed = v_e
        # Both drive at constant speed until t_m, so place them backwards from the meeting.
        ego_x = x_m - Vehicle.LENGTH - gap - v_e * t_m
        self._spawn_ego(("a", "b", 1), ego_x, v_e)
        ramp_x = x_m - v_m * t_m
        route = (
            [self._ramp_lane(ramp_x)]
            + ([("k", "b", 0)] if ramp_x < 150.0 else [])
            + [RAMP_LANES[-1]]
        )
        self.merger = self._spawn(
            ForcedMergeVehicle, route[0], ramp_x, v_m, merge_x=x_m, route=route
        )
        v_1 = float(rng.uniform(v_m + 1.0, v_e + 2.0))  # lane-1 car ahead of the merge point
        self._spawn(PinnedIDMVehicle, ("a", "b", 1), x_m + rng.uniform(50.0, 90.0) - v_1 * t_m, v_1)
        lo, hi = c["lane0_vehicles"]
        self._traffic(
            0,
            max(ego_x - 60.0, 0.0),
            ego_x + 150.0,
            int(rng.integers(lo, hi + 1)),
            (25.0, 70.0),
            (v_e - 3.0, v_e + 3.0),
        )
        self._start_tracking([("a", "b", 1), MERGE_LANE, ("c", "d", 1)], c["finish_x"])

    def _extras(self) -> dict[str, Any]:
        return {"merger_merging": self.merger.merging}

    def command(self) -> int:
        return STRAIGHT

    def expert_preferred_lane(self) -> int | None:
        return 1
