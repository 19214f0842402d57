"""Overtaking: pass a slow or stopped leader while traffic flows in the neighbouring lane.

This module also holds what drivelab's highway-family scenarios share (the emergency and
merging modules import it): :class:`TrackedScenarioMixin` (route, status, reward and
termination bookkeeping on top of any highway-env ``AbstractEnv``) and
:class:`StraightRoadScenario` (a straight multi-lane road on ``HighwayEnv``).
"""

from __future__ import annotations

import copy
from typing import Any, ClassVar

import numpy as np
from highway_env.envs.highway_env import HighwayEnv
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from drivelab.sim.base import BASE_CONFIG, ScenarioMixin, ScenarioStatus
from drivelab.sim.expert_idm import PinnedIDMVehicle

LEFT, STRAIGHT, RIGHT = 0, 1, 2  # indices in drivelab.sim.base.COMMANDS
NPC_TYPE = "drivelab.sim.expert_idm.PinnedIDMVehicle"


class TrackedScenarioMixin(ScenarioMixin):
    """Route progress, outcome flags, reward, termination and ``info["drivelab"]`` for a
    highway-env scenario. Put it before the highway-env env class in the bases.

    A subclass builds road and vehicles in ``_reset``, then calls :meth:`_start_tracking`
    with its route (lane indices, consecutive) and the finish as an arc length along it. It
    implements :meth:`_goal_reached` from *achieved* positions (never from commanded lanes,
    cf. exit-v0's pitfall) and :meth:`command`; :meth:`_track_scenario` is a per-step hook.
    Bookkeeping runs after every simulated step, so env copies used by a look-ahead search
    keep correct statuses too.
    """

    BLOCKED_SPEED = 0.1  # m/s: below this a step counts as blocked

    _route: list[LaneIndex]
    _route_offsets: np.ndarray

    # --- set-up ----------------------------------------------------------------------
    def _start_tracking(self, route: list[LaneIndex], finish_s: float) -> None:
        net = self.road.network
        self._route = list(route)
        lengths = [net.get_lane(li).length for li in route]
        self._route_offsets = np.concatenate([[0.0], np.cumsum(lengths[:-1])])
        self._route_start = self._route_s(self.vehicle.position, self.vehicle.lane_index)
        self._finish_s = float(finish_s)
        self._progress = self._progress_prev = 0.0
        self._off_road = not self.vehicle.on_road
        self._off_road_steps = 0
        self._blocked_steps = 0
        self._crashed = self._hit_static = self._success = False

    def _route_s(self, position: np.ndarray, lane_index: LaneIndex | None = None) -> float:
        """Arc length along the route of ``position``: on a route road, the local coordinate
        on the (parallel) lane it is on; elsewhere, on the closest route lane."""
        net = self.road.network
        for k, li in enumerate(self._route):
            if lane_index is not None and lane_index[:2] == li[:2]:
                return float(self._route_offsets[k] + net.get_lane(lane_index)
                             .local_coordinates(position)[0])
        dists = [net.get_lane(li).distance(position) for li in self._route]
        k = int(np.argmin(dists))
        lane = net.get_lane(self._route[k])
        s = np.clip(lane.local_coordinates(position)[0], 0.0, lane.length)
        return float(self._route_offsets[k] + s)

    # --- ScenarioMixin ---------------------------------------------------------------
    def route_lanes(self) -> list[LaneIndex]:
        """The route's lanes (the optional hook drivelab's BEV and recorder read)."""
        return list(self._route)

    def route_length(self) -> float:
        return self._finish_s - self._route_start

    def route_progress(self) -> float:
        return self._progress

    def goal_position(self) -> np.ndarray:
        k = int(np.searchsorted(self._route_offsets, self._finish_s, side="right") - 1)
        lane = self.road.network.get_lane(self._route[k])
        return np.asarray(lane.position(self._finish_s - self._route_offsets[k], 0.0))

    def status(self) -> ScenarioStatus:
        collided = self._crashed or self._hit_static
        return ScenarioStatus(
            route_completion=float(np.clip(self._progress / max(self.route_length(), 1e-6),
                                           0.0, 1.0)),
            success=self._success,
            crashed=self._crashed,
            hit_static=self._hit_static,
            off_road=self._off_road,
            off_road_steps=self._off_road_steps,
            timed_out=bool(self._time_up() and not self._success and not collided),
            blocked_steps=self._blocked_steps,
            speed_limit=None,  # these scenarios post no speed limit to obey
            signal_state=None,
            extras=self._extras(),
        )

    # --- per-step bookkeeping --------------------------------------------------------
    def _simulate(self, action: Any = None) -> None:
        super()._simulate(action)
        self._track()

    def _track(self) -> None:
        ego = self.vehicle
        self._progress_prev = self._progress
        self._off_road = not ego.on_road
        if self._off_road:
            self._off_road_steps += 1  # off-road driving earns no route progress
        else:
            s = self._route_s(ego.position, ego.lane_index) - self._route_start
            self._progress = max(self._progress, float(np.clip(s, 0.0, self.route_length())))
        self._blocked_steps = self._blocked_steps + 1 if abs(ego.speed) < self.BLOCKED_SPEED \
            else 0
        if ego.crashed and not (self._crashed or self._hit_static):
            self._classify_collision()
        self._track_scenario()
        if not (self._crashed or self._hit_static or self._success) and self._goal_reached():
            self._success = True

    def _classify_collision(self) -> None:
        """highway-env only flags ``crashed``: the nearest crashed/hit object tells whether
        the ego hit a vehicle (``crashed``) or a static obstacle (``hit_static``)."""
        ego = self.vehicle
        others = [o for o in self.road.vehicles + self.road.objects
                  if o is not ego and (o.crashed or getattr(o, "hit", False))]
        if others:
            nearest = min(others, key=lambda o: float(np.linalg.norm(o.position - ego.position)))
            if not isinstance(nearest, Vehicle):
                self._hit_static = True
                return
        self._crashed = True

    def _time_up(self) -> bool:
        return self.time >= self.config["duration"] - 1e-6

    def _is_terminated(self) -> bool:
        return bool(self._crashed or self._hit_static or self._success or self.vehicle.crashed)

    def _is_truncated(self) -> bool:
        return bool(self._time_up())

    def _rewards(self, action: Any) -> dict[str, float]:
        # Overrides merge's `action in [0, 2]`, which raises under ContinuousAction.
        return {
            "progress": (self._progress - self._progress_prev) / max(self.route_length(), 1e-6),
            "collision": float(self._crashed or self._hit_static),
            "success": float(self._success),
        }

    def _reward(self, action: Any) -> float:
        """Route progress (1 in total over the route) and -1 on a collision."""
        r = self._rewards(action)
        return float(r["progress"] - r["collision"])

    def _info(self, obs: Any, action: Any = None) -> dict:
        info = super()._info(obs, action)
        info["drivelab"] = self.status().as_info()
        info["is_success"] = self._success
        return info

    # --- scenario hooks ----------------------------------------------------------------
    def _goal_reached(self) -> bool:
        """Default: at the finish, on the road."""
        return self._progress >= self.route_length() - 1e-6 and not self._off_road

    def _track_scenario(self) -> None:
        """Per-step scenario bookkeeping (latched flags); runs before :meth:`_goal_reached`."""

    def _extras(self) -> dict[str, Any]:
        return {}


class StraightRoadScenario(TrackedScenarioMixin, HighwayEnv):
    """A straight road of ``lanes_count`` lanes (lane 0 leftmost, ids grow to the right) with
    IDM traffic that keeps its lane; subclasses place the ego and NPCs in
    :meth:`_create_vehicles` and call :meth:`_start_tracking`."""

    ability: ClassVar[str]
    expert_kind: ClassVar[str] = "idm"

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(copy.deepcopy(BASE_CONFIG))
        cfg.update({
            "lanes_count": 2,
            "road_length": 1000.0,  # m; far past every finish line
            "other_vehicles_type": NPC_TYPE,
            "neighbour_vehicles_connected_lanes": True,
        })
        return cfg

    def _reset(self) -> None:
        self._create_road()
        self._create_vehicles()

    def _create_road(self) -> None:
        net = RoadNetwork.straight_road_network(self.config["lanes_count"],
                                                length=self.config["road_length"],
                                                speed_limit=30, nodes_str=("0", "1"))
        self.road = Road(network=net, np_random=self.np_random,
                         record_history=self.config["show_trajectories"],
                         neighbour_vehicles_connected_lanes=self.config[
                             "neighbour_vehicles_connected_lanes"])

    @staticmethod
    def lane_index(lane_id: int) -> LaneIndex:
        return ("0", "1", int(lane_id))

    def lane_s(self, vehicle: Vehicle) -> float:
        """Longitudinal coordinate of ``vehicle`` along the road (all lanes share it)."""
        return float(self.road.network.get_lane(self.lane_index(0))
                     .local_coordinates(vehicle.position)[0])

    def _spawn_ego(self, lane_id: int, s: float, speed: float) -> Vehicle:
        lane = self.road.network.get_lane(self.lane_index(lane_id))
        ego = self.action_type.vehicle_class(self.road, lane.position(s, 0.0),
                                             lane.heading_at(s), speed)
        self.road.vehicles.append(ego)
        self.vehicle = ego
        return ego

    def _spawn_cruising_ego(self, lane_id: int, s: float, speed: float) -> Vehicle:
        """The ego on ``lane_id`` at ``s``, with that lane and ``speed`` as its route lane and
        cruise speed (what the expert and the command keep unless the scenario says otherwise)."""
        self._ego_lane, self._cruise_speed = lane_id, speed
        return self._spawn_ego(lane_id, s, speed)

    def _spawn(self, cls: type, lane_id: int, s: float, speed: float, **kwargs: Any) -> Vehicle:
        """An NPC of ``cls`` on ``lane_id`` at ``s``; IDM types keep their lane and speed."""
        lane_index = self.lane_index(lane_id)
        lane = self.road.network.get_lane(lane_index)
        if issubclass(cls, PinnedIDMVehicle):
            kwargs = {"target_lane_index": lane_index, "target_speed": speed,
                      "enable_lane_change": False, **kwargs}
        v = cls(self.road, lane.position(s, 0.0), lane.heading_at(s), speed, **kwargs)
        self.road.vehicles.append(v)
        return v

    def _free_positions(self, lo: float, hi: float, count: int, taken: list[float],
                        min_gap: float) -> list[float]:
        """Up to ``count`` random positions in [lo, hi] at least ``min_gap`` from each other and
        from ``taken`` (same lane), drawn from the env's seeded RNG."""
        out: list[float] = []
        for _ in range(count):
            for _ in range(20):
                s = float(self.np_random.uniform(lo, hi))
                if all(abs(s - t) >= min_gap for t in taken + out):
                    out.append(s)
                    break
        return out

    def expert_target_speed(self) -> float:
        return self._cruise_speed

    def expert_preferred_lane(self) -> int | None:
        return self._ego_lane  # keep the lane unless a scenario says otherwise

    def command(self) -> int:
        """Left/right while the ego is not in the lane the scenario wants it in, else straight."""
        pref = self.expert_preferred_lane()
        lane = self.vehicle.lane_index[2]
        if pref is None or pref == lane:
            return STRAIGHT
        return LEFT if pref < lane else RIGHT


class OvertakeEnv(StraightRoadScenario):
    """A slow or stopped leader blocks the ego's (right) lane; traffic in the left lane is
    faster. Success: the ego got past the leader (its rear ahead of the leader's front) and
    reached the finish, without collision. Command: ``left`` until the ego is clear of the
    leader by ``return_margin``, then ``right`` back into its lane (keep right), then
    ``straight``."""

    ability = "overtaking"
    expert_kind = "idm"

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update({
            "duration": 30,  # s
            "finish_distance": 300.0,  # m of route from the ego's start
            "ego_speed": [16.0, 20.0],
            # centre distance ahead of the ego (m): far enough to stop behind a stopped leader
            # at the ego's 5 m/s^2 (40 m from 20 m/s) with room left to pull out
            "leader_distance": [60.0, 95.0],
            "leader_speed": [3.0, 8.0],  # m/s when moving
            "stopped_probability": 0.4,  # chance that the leader stands still
            "left_vehicles": [2, 4],  # count range of left-lane cars (inclusive)
            "left_speed": [20.0, 25.0],
            "cruise_speed": 25.0,
            "return_margin": 20.0,  # m ahead of the leader before moving back right
        })
        return cfg

    def _create_vehicles(self) -> None:
        c, rng = self.config, self.np_random
        self._ego_lane = 1
        s0 = 30.0
        self._cruise_speed = c["cruise_speed"]
        ego = self._spawn_ego(1, s0, rng.uniform(*c["ego_speed"]))
        stopped = rng.uniform() < c["stopped_probability"]
        speed = 0.0 if stopped else rng.uniform(*c["leader_speed"])
        # A plain kinematic Vehicle: constant speed, zero steering, never changes lane.
        self.leader = self._spawn(Vehicle, 1, s0 + rng.uniform(*c["leader_distance"]), speed)
        lo, hi = c["left_vehicles"]
        count = int(rng.integers(lo, hi + 1))
        for s in self._free_positions(s0 - 60.0, s0 + 90.0, count, [], 25.0):
            self._spawn(PinnedIDMVehicle, 0, s, rng.uniform(*c["left_speed"]))
        self._passed = False
        self._start_tracking([self.lane_index(1)], self.lane_s(ego) + c["finish_distance"])

    def _lead(self) -> float:
        """How far the ego's centre is ahead of the leader's (m, along the road)."""
        return self.lane_s(self.vehicle) - self.lane_s(self.leader)

    def _track_scenario(self) -> None:
        if not self._passed and self._lead() > Vehicle.LENGTH and self.vehicle.on_road:
            self._passed = True

    def _goal_reached(self) -> bool:
        return self._passed and super()._goal_reached()

    def _extras(self) -> dict[str, Any]:
        return {"passed_leader": self._passed, "leader_speed": float(self.leader.speed)}

    def expert_preferred_lane(self) -> int | None:
        return self._ego_lane if self._lead() > self.config["return_margin"] else 0
