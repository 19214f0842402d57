"""Give Way: entering roundabout-v1 and leaving by one of its exits.

Traffic on the ring has priority and does not yield to the ego. What the urban scenarios
share is in :mod:`drivelab.sim.scenarios.urban`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from highway_env import utils
from highway_env.envs.roundabout_env import ConnectedLaneRoundaboutEnv
from highway_env.vehicle.kinematics import Vehicle

from drivelab.sim.base import COMMANDS, plan_route_lanes
from drivelab.sim.scenarios.fast_road import FastRoad, FastRoadNetwork
from drivelab.sim.scenarios.urban import UrbanScenarioMixin
from drivelab.sim.vehicles import NoReverseIDMVehicle


class RoundaboutEnv(UrbanScenarioMixin, ConnectedLaneRoundaboutEnv):
    """Entering roundabout-v1 from the south and leaving by the east (right), north
    (straight) or west (left) exit, by seed or ``config["exit"]``.

    Traffic on the ring has priority; NPCs (IDM) do not yield to an entering ego, so the ego
    must find a gap. v1's scene (an incoming car timed to meet the ego at the entry, two ring
    cars, one entering from the east) is kept; on top, NPCs keep arriving on the other three
    entries at ``spawn_probability`` per second, and ``ring_vehicles`` more NPCs start on the ring
    (0 by default: v1's scene; ``+collect.randomize`` widens it for a busier ring).
    Success: ``exit_distance`` m down the exit road without collision.
    """

    ability = "give_way"
    expert_kind = "search"
    cruise_speed = 8.0  # v1's ego speed (the naive baseline keeps it)
    search_speeds = (0.0, 4.0, 8.0, 12.0)  # ring NPCs drive 14-16 m/s

    EXITS: ClassVar[dict[str, str]] = {"right": "exr", "straight": "nxr", "left": "wxr"}

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(
            {
                "duration": 25.0,  # the left exit is 140 m of route
                "exit": None,  # "right" | "straight" | "left"; None: by seed (see _choose)
                "other_vehicles_type": f"{NoReverseIDMVehicle.__module__}.NoReverseIDMVehicle",
                "spawn_probability": 0.5,  # per second
                "exit_distance": 10.0,  # goal: m down the exit road (after the exit curve)
                "max_vehicles": 8,  # NPC cap, for speed
                "ring_vehicles": 0,  # extra NPCs on the ring at reset (0: v1's scene only)
            }
        )
        return config

    def _make_road(self) -> None:
        super()._make_road()
        base = self.road
        self.road = FastRoad(
            network=FastRoadNetwork.from_network(base.network),
            np_random=self.np_random,
            record_history=base.record_history,
            neighbour_vehicles_connected_lanes=base.neighbour_vehicles_connected_lanes,
        )

    def _reset(self) -> None:
        self._make_road()
        exit_ = self._choose("exit", ("right", "straight", "left"))
        self._make_vehicles()
        route = plan_route_lanes(self.road.network, ("ser", "ses", 0), self.EXITS[exit_])
        on_ring = [k for k, li in enumerate(route) if li[0] in self._RING]
        self._start_route(
            route,
            goal_s=self.config["exit_distance"],
            turn=COMMANDS.index(exit_),
            junction_index=on_ring[-1] + 1,
        )

    def _make_vehicles(self) -> None:
        super()._make_vehicles()
        self._add_ring_vehicles(int(self.config["ring_vehicles"]))

    def _add_ring_vehicles(self, count: int) -> None:
        """``count`` more NPCs at random places on the ring (>= 15 m from any vehicle, up to
        10 tries each), heading for a random exit; no draw at all for ``count=0``."""
        npc_type = utils.class_from_path(self.config["other_vehicles_type"])
        edges = list(zip(self._RING, self._RING[1:] + self._RING[:1], strict=True))
        for _ in range(count):
            for _try in range(10):
                a, b = edges[int(self.np_random.integers(len(edges)))]
                lane_index = (a, b, int(self.np_random.integers(2)))
                lane = self.road.network.get_lane(lane_index)
                npc = npc_type.make_on_lane(
                    self.road,
                    lane_index,
                    longitudinal=float(self.np_random.uniform(0.0, lane.length)),
                    speed=14.0 + 2.0 * self.np_random.normal(),
                )
                if all(np.linalg.norm(v.position - npc.position) >= 15 for v in self.road.vehicles):
                    break
            else:
                continue
            npc.plan_route_to(("exr", "sxr", "nxr", "wxr")[int(self.np_random.integers(4))])
            npc.randomize_behavior()
            self.road.vehicles.append(npc)

    _RING = ("se", "ex", "ee", "nx", "ne", "wx", "we", "sx")
    #: NPCs arrive on the other three entries, 60 m before their entry curve (out of view)
    _SPAWNS = (("eer", "ees", 0), ("ner", "nes", 0), ("wer", "wes", 0))

    def _after_simulate(self) -> None:
        self._clear_vehicles()
        p = self.config["spawn_probability"] / self.config["policy_frequency"]
        if self.np_random.uniform() > p:
            return
        lane_index = self._SPAWNS[int(self.np_random.integers(len(self._SPAWNS)))]
        if len(self.road.vehicles) - 1 >= self.config["max_vehicles"]:
            return
        lane = self.road.network.get_lane(lane_index)
        s = lane.length - 60.0 + self.np_random.normal()
        speed = 14.0 + 2.0 * self.np_random.normal()
        npc_type = utils.class_from_path(self.config["other_vehicles_type"])
        npc = npc_type.make_on_lane(self.road, lane_index, longitudinal=s, speed=speed)
        if any(np.linalg.norm(v.position - npc.position) < 15 for v in self.road.vehicles):
            return
        npc.plan_route_to(("exr", "sxr", "nxr", "wxr")[int(self.np_random.integers(4))])
        npc.randomize_behavior()
        self.road.vehicles.append(npc)

    def _clear_vehicles(self) -> None:
        """Drop NPCs that left the ring 20 m ago (they no longer interact with the ego)."""

        def leaving(v: Vehicle) -> bool:
            return v.lane_index[1].endswith("xr") and v.lane.local_coordinates(v.position)[0] > 20.0

        self.road.vehicles = [
            v for v in self.road.vehicles if v in self.controlled_vehicles or not leaving(v)
        ]

    def _status_extras(self) -> dict[str, Any]:
        extras = super()._status_extras()
        extras["exit"] = COMMANDS[self._turn]
        return extras
