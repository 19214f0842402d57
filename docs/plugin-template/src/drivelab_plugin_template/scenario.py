"""Scenarios of the template plugin (their specs, entry-point group ``drivelab.scenarios``,
are in :mod:`.specs`; this module imports highway-env and is loaded only to make an env)."""

from __future__ import annotations

from typing import Any

from highway_env.vehicle.kinematics import Vehicle

from drivelab.sim.scenarios.highway import StraightRoadScenario
from drivelab.sim.vehicles import PinnedIDMVehicle


class TemplateFollowEnv(StraightRoadScenario):
    """Follow a slower car: two lanes, a constant-speed leader ahead in the ego's (right)
    lane, faster traffic on the left. Success: the finish without collision."""

    ability = "emergency_brake"  # one of drivelab.sim.base.ABILITIES
    expert_kind = "template_follower"  # the expert of an env made outside the suite

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(
            {
                "duration": 25,  # s
                "finish_distance": 150.0,  # m of route from the ego's start
                "ego_speed": [14.0, 18.0],  # m/s
                "leader_distance": [35.0, 50.0],  # m ahead of the ego (centres)
                "leader_speed": [9.0, 12.0],  # m/s, constant
                "left_vehicles": [1, 2],
                "cruise_speed": 20.0,  # m/s the expert drives at on a free road
            }
        )
        return cfg

    def _create_vehicles(self) -> None:
        c, rng = self.config, self.np_random
        self._ego_lane, self._cruise_speed = 1, c["cruise_speed"]
        ego = self._spawn_ego(1, 30.0, rng.uniform(*c["ego_speed"]))
        ahead = 30.0 + rng.uniform(*c["leader_distance"])
        self.leader = self._spawn(Vehicle, 1, ahead, rng.uniform(*c["leader_speed"]))
        lo, hi = c["left_vehicles"]
        for s in self._free_positions(0.0, 120.0, int(rng.integers(lo, hi + 1)), [], 25.0):
            self._spawn(PinnedIDMVehicle, 0, s, rng.uniform(20.0, 24.0))
        self._start_tracking([self.lane_index(1)], self.lane_s(ego) + c["finish_distance"])

    def _extras(self) -> dict[str, Any]:
        return {"leader_speed": float(self.leader.speed)}  # in info["drivelab"]["extras"]
