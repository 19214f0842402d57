"""Give Way scenarios: an unprotected turn at an intersection and entering a roundabout.

Both are highway-env geometries (intersection-v2, roundabout-v1) driven by a ContinuousAction
ego that must yield to priority traffic. The module also holds :class:`RouteScenarioMixin`,
the route tracking / infraction bookkeeping / step loop shared with
:mod:`drivelab.sim.scenarios.traffic_sign` (it implements the :class:`ScenarioMixin` contract
once, so each scenario only states its map, traffic, route and success rule).
"""

from __future__ import annotations

import copy
import math
from typing import Any, ClassVar

import numpy as np
from highway_env import utils
from highway_env.envs.intersection_env import ConnectedLaneIntersectionEnv
from highway_env.envs.roundabout_env import ConnectedLaneRoundaboutEnv
from highway_env.road.lane import CircularLane, SineLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from drivelab.sim.base import BASE_CONFIG, COMMANDS, ScenarioMixin, ScenarioStatus

STRAIGHT = COMMANDS.index("straight")
#: consecutive steps below this speed (m/s) count as blocked
BLOCKED_SPEED = 0.1


def plan_route_lanes(network: RoadNetwork, start: LaneIndex, destination: str) -> list[LaneIndex]:
    """Lane indices (ids resolved) from lane ``start`` to node ``destination``.

    The lane id on each next road is picked as highway-env's ``next_lane`` does for a vehicle
    following the route (same id when the lane counts match, else the lane closest to the end
    of the previous one), so the route is the one an NPC would drive.
    """
    path = network.shortest_path(start[1], destination)
    route = [tuple(start)]
    for a, b in zip(path[:-1], path[1:], strict=False):
        prev = route[-1]
        prev_lane = network.get_lane(prev)
        end = prev_lane.position(prev_lane.length, 0.0)
        next_id, _ = network.next_lane_given_next_road(prev[0], prev[1], prev[2], b, None, end)
        route.append((a, b, int(next_id)))
    return route


def locate_on_route(network: RoadNetwork, route: list[LaneIndex], position: np.ndarray,
                    start: int = 0, lookahead: int = 2) -> tuple[int, float]:
    """(index into ``route``, longitudinal s on that lane) of ``position``.

    Searches ``route[start : start + lookahead + 1]`` only (the ego moves forward along its
    route), for the lane at the smallest L1 distance (lateral offset plus distance beyond
    the lane's ends); ties go to the later lane, so a position at a lane's end belongs to the
    next lane.
    """
    best_i, best_d, best_s = start, np.inf, 0.0
    for i in range(start, min(start + lookahead + 1, len(route))):
        lane = network.get_lane(route[i])
        s, r = lane.local_coordinates(position)
        d = abs(r) + max(s - lane.length, 0.0) + max(-s, 0.0)
        if d <= best_d + 1e-6:
            best_i, best_d, best_s = i, d, float(s)
    return best_i, best_s


class RouteScenarioMixin(ScenarioMixin):
    """The :class:`ScenarioMixin` contract on a highway-env env with a fixed ego route.

    A scenario builds its road and vehicles in ``_reset`` and then calls
    :meth:`_start_route` with the ego's route (lane indices) and where on the last lane the
    goal lies. The mixin then tracks route progress (arc length over the route lanes, via
    ``lane.local_coordinates``; monotone), counts infractions every step (off-road, speeding
    above ``lane.speed_limit + speeding_tolerance``, red lights through the
    :meth:`_check_signals` hook), decides success (goal reached, no collision, and
    :meth:`_infraction_free`), terminates on crash or on reaching the goal, truncates at
    ``config["duration"]``, and returns ``info["drivelab"] = status().as_info()``.

    ``step`` is highway-env's ``AbstractEnv.step`` restated (same order of simulate /
    observe / reward / terminal checks) with two hooks: :meth:`_after_simulate` (NPC
    spawning and clearing) and the bookkeeping. :meth:`rollout_step` runs the same dynamics
    without observation, reward and info, for look-ahead copies (drivelab.sim.expert_search).
    """

    #: cruise speed (m/s) of the scenario's experts and naive baseline
    cruise_speed: ClassVar[float] = 10.0
    #: speeding counts when speed > lane.speed_limit + this (m/s)
    speeding_tolerance: ClassVar[float] = 1.0
    #: whether the scenario enforces speed limits (else ``speed_limit`` is reported only)
    enforces_speed_limit: ClassVar[bool] = False
    #: target speeds (m/s) the look-ahead expert chooses from; None = derived from cruise
    search_speeds: ClassVar[tuple[float, ...] | None] = None

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(copy.deepcopy(BASE_CONFIG))  # whole entries: observation/action replaced
        config.update({
            "duration": 20.0,  # s; time limit -> truncation, status().timed_out
            "collision_reward": -1.0,  # reward terms, see _rewards
            "progress_reward": 1.0,  # per unit of route completion
            "success_reward": 1.0,
            "infraction_reward": -0.5,  # per red light run, and per second of speeding
            # NPCs that crashed (into each other: highway-env NPCs do) are towed away after
            # this many seconds, so a wreck does not block the ego's route for the rest of
            # the episode; None keeps them
            "clear_crashed_after": 2.0,
        })
        return config

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        self._reset_seed = seed
        return super().reset(seed=seed, options=options)

    def _choose(self, key: str, options: tuple[str, ...]) -> str:
        """``config[key]`` if set, else a choice among ``options`` by seed: ``seed % n`` when
        reset got a seed (balanced over consecutive seeds), else drawn from ``np_random``."""
        value = self.config.get(key)
        if value is None:
            seed = getattr(self, "_reset_seed", None)
            if isinstance(seed, (int, np.integer)):
                value = options[int(seed) % len(options)]
            else:
                value = options[int(self.np_random.integers(len(options)))]
        if value not in options:
            raise ValueError(f"config {key} must be one of {list(options)} or None, "
                             f"got {value!r}")
        return value

    def _clear_crashed_npcs(self) -> None:
        after = self.config.get("clear_crashed_after")
        if after is None:
            return
        keep = []
        for v in self.road.vehicles:
            if v.crashed and v not in self.controlled_vehicles:
                since = v.__dict__.setdefault("_crashed_at", self.time)
                if self.time - since >= after - 1e-9:
                    continue
            keep.append(v)
        self.road.vehicles = keep

    # ---------------------------------------------------------------- route bookkeeping
    def _start_route(self, route: list[LaneIndex], goal_s: float | None = None,
                     turn: int = STRAIGHT, junction_index: int | None = None) -> None:
        """Set the ego's route and reset the counters; call at the end of ``_reset``.

        ``goal_s``: arc length on the last route lane where the goal lies (default its end);
        ``turn``: the command (index in COMMANDS) until the ego has left route lane
        ``junction_index`` (the junction's turn lane), straight afterwards.
        """
        net = self.road.network
        self._route = [tuple(li) for li in route]
        lengths = [float(net.get_lane(li).length) for li in self._route]
        self._route_offsets = np.concatenate([[0.0], np.cumsum(lengths[:-1])])
        self._route_lengths = lengths
        self._goal_s = lengths[-1] if goal_s is None else float(goal_s)
        self._turn = int(turn)
        self._junction_index = junction_index
        self._route_index, s0 = locate_on_route(net, self._route, self.vehicle.position, 0,
                                                len(self._route))
        self._route_start = self._arc(self._route_index, s0)
        self._progress = 0.0
        self._last_progress_delta = 0.0
        self._reached_goal = False
        self._off_road_steps = 0
        self._speeding_steps = 0
        self._red_light = 0
        self._new_infractions = 0
        self._blocked_steps = 0
        self._hit_static = False

    def _arc(self, index: int, s: float) -> float:
        return float(self._route_offsets[index] + np.clip(s, 0.0, self._route_lengths[index]))

    def _track_route(self) -> None:
        net = self.road.network
        self._route_index, s = locate_on_route(net, self._route, self.vehicle.position,
                                               self._route_index)
        progress = self._arc(self._route_index, s) - self._route_start
        progress = min(progress, self.route_length())
        self._last_progress_delta = max(progress - self._progress, 0.0)
        self._progress = max(self._progress, progress)
        last = len(self._route) - 1
        if self._route_index == last and s >= self._goal_s:
            self._reached_goal = True

    def _bookkeep(self) -> None:
        """Per-step facts for :meth:`status` (run once per env step, after the simulation)."""
        ego = self.vehicle
        self._new_infractions = 0
        self._track_route()
        self._off_road_steps += 0 if ego.on_road else 1
        limit = self._speed_limit_here()
        if limit is not None and ego.speed > limit + self.speeding_tolerance:
            self._speeding_steps += 1
            if self.enforces_speed_limit:
                self._new_infractions += 1
        self._blocked_steps = self._blocked_steps + 1 if ego.speed < BLOCKED_SPEED else 0
        if ego.crashed and not self._hit_static:
            self._hit_static = self._crashed_into_static()
        self._check_signals()

    def _crashed_into_static(self) -> bool:
        """Whether the ego's collision was with a road object rather than a vehicle."""
        ego = self.vehicle
        reach = ego.diagonal + 1.0
        near_obj = [o for o in self.road.objects if getattr(o, "solid", False)
                    and np.linalg.norm(o.position - ego.position) < reach]
        near_veh = [v for v in self.road.vehicles if v is not ego
                    and np.linalg.norm(v.position - ego.position) < reach]
        return bool(near_obj) and not near_veh

    def _speed_limit_here(self) -> float | None:
        """``lane.speed_limit`` of the route lane the ego is on (its closest lane off-route)."""
        lane = self.road.network.get_lane(self._route[self._route_index])
        if not lane.on_lane(self.vehicle.position, margin=1.0):
            lane = self.vehicle.lane
        limit = getattr(lane, "speed_limit", None)
        return None if limit is None else float(limit)

    def _check_signals(self) -> None:
        """Hook: count red lights run this step (scenarios with signals override it)."""

    def _infraction_free(self) -> bool:
        """Hook: whether the episode so far satisfies the scenario's traffic rules."""
        return True

    def _after_simulate(self) -> None:
        """Hook: per-step world changes outside the dynamics (NPC spawning, clearing)."""

    # ---------------------------------------------------------------- ScenarioMixin API
    def route_lanes(self) -> list[LaneIndex]:
        """The ego's route: lane indices with their ids resolved (read by the BEV, experts)."""
        return list(self._route)

    def route_index(self) -> int:
        """Index in :meth:`route_lanes` of the lane the ego is on now."""
        return self._route_index

    def route_length(self) -> float:
        last = len(self._route) - 1
        return float(self._route_offsets[last] + self._goal_s - self._route_start)

    def route_progress(self) -> float:
        return float(self._progress)

    def command(self) -> int:
        if self._junction_index is not None and self._route_index > self._junction_index:
            return STRAIGHT
        return self._turn

    def goal_position(self) -> np.ndarray:
        lane = self.road.network.get_lane(self._route[-1])
        return np.asarray(lane.position(self._goal_s, 0.0), dtype=np.float64)

    def success(self) -> bool:
        return self._reached_goal and not self.vehicle.crashed and self._infraction_free()

    def status(self) -> ScenarioStatus:
        ego = self.vehicle
        length = self.route_length()
        succeeded = self.success()
        return ScenarioStatus(
            route_completion=float(np.clip(self._progress / max(length, 1e-6), 0.0, 1.0)),
            success=succeeded,
            crashed=bool(ego.crashed and not self._hit_static),
            hit_static=bool(self._hit_static),
            off_road=not ego.on_road,
            off_road_steps=int(self._off_road_steps),
            red_light=int(self._red_light),
            speeding_steps=int(self._speeding_steps),
            timed_out=bool(self._time_up() and not succeeded and not ego.crashed),
            blocked_steps=int(self._blocked_steps),
            speed_limit=self._speed_limit_here(),
            signal_state=self._next_signal_state(),
            extras=self._status_extras(),
        )

    def _next_signal_state(self) -> str | None:
        return None

    def _status_extras(self) -> dict[str, Any]:
        return {"command": COMMANDS[self.command()], "route_index": int(self._route_index),
                "time": float(self.time)}

    # ---------------------------------------------------------------- gym / highway-env
    def _time_up(self) -> bool:
        return self.time >= self.config["duration"] - 1e-9

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed or self._reached_goal)

    def _is_truncated(self) -> bool:
        return bool(self._time_up())

    def _rewards(self, action: Any) -> dict[str, float]:
        """Reward terms; continuous actions are fine (roundabout's ``action in [0, 2]`` is not)."""
        return {
            "progress": self._last_progress_delta / max(self.route_length(), 1e-6),
            "collision": float(self.vehicle.crashed),
            "success": float(self.success()),
            "infraction": float(self._new_infractions),
            "on_road": float(self.vehicle.on_road),
        }

    def _reward(self, action: Any) -> float:
        r = self._rewards(action)
        c = self.config
        return float(c["progress_reward"] * r["progress"] + c["collision_reward"] * r["collision"]
                     + c["success_reward"] * r["success"]
                     + c["infraction_reward"] * r["infraction"])

    def _info(self, obs: Any, action: Any = None) -> dict:
        return {
            "speed": float(self.vehicle.speed),
            "crashed": bool(self.vehicle.crashed),
            "action": action,
            "rewards": self._rewards(action),
            "is_success": self.success(),
            "drivelab": self.status().as_info(),
        }

    def _advance(self, action: Any) -> None:
        self.time += 1 / self.config["policy_frequency"]
        self._simulate(action)
        self._clear_crashed_npcs()
        self._after_simulate()
        self._bookkeep()

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        if self.road is None or self.vehicle is None:
            raise RuntimeError("step() before reset(): the scene is not built")
        self._advance(action)
        obs = self.observation_type.observe()
        reward = self._reward(action)
        terminated = self._is_terminated()
        truncated = self._is_truncated()
        info = self._info(obs, action)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def rollout_step(self, action: Any) -> bool:
        """One step of the same dynamics and bookkeeping as :meth:`step`, without observation,
        reward or info (for look-ahead copies); returns whether the episode is over."""
        self._advance(action)
        return self._is_terminated() or self._is_truncated()


# ==================================================================== fast simulation
def _lane_geometry(lane: Any) -> tuple:
    """A lane's parameters as plain floats, for :func:`_local_xy` / :func:`_heading_at`."""
    if type(lane) in (StraightLane, SineLane):
        sine = type(lane) is SineLane
        return ("line", float(lane.start[0]), float(lane.start[1]),
                float(lane.direction[0]), float(lane.direction[1]),
                float(lane.direction_lateral[0]), float(lane.direction_lateral[1]),
                float(lane.heading), float(lane.amplitude) if sine else 0.0,
                float(lane.pulsation) if sine else 0.0, float(lane.phase) if sine else 0.0)
    if type(lane) is CircularLane:
        return ("arc", float(lane.center[0]), float(lane.center[1]), float(lane.radius),
                float(lane.start_phase), float(lane.direction))
    return ("other", lane)


def _local_xy(g: tuple, x: float, y: float) -> tuple[float, float]:
    """``lane.local_coordinates((x, y))`` in scalar float arithmetic (same formulas)."""
    if g[0] == "line":
        dx, dy = x - g[1], y - g[2]
        s = dx * g[3] + dy * g[4]
        r = dx * g[5] + dy * g[6]
        if g[8]:
            r -= g[8] * math.sin(g[9] * s + g[10])
        return s, r
    if g[0] == "arc":
        dx, dy = x - g[1], y - g[2]
        phi = math.atan2(dy, dx)
        phi = g[4] + ((phi - g[4] + math.pi) % (2 * math.pi) - math.pi)
        return g[5] * (phi - g[4]) * g[3], g[5] * (g[3] - math.sqrt(dx * dx + dy * dy))
    s, r = g[1].local_coordinates(np.array([x, y]))
    return float(s), float(r)


def _heading_at(g: tuple, s: float) -> float:
    if g[0] == "line":
        return g[7] + (math.atan(g[8] * g[9] * math.cos(g[9] * s + g[10])) if g[8] else 0.0)
    if g[0] == "arc":
        return g[5] * s / g[3] + g[4] + math.pi / 2 * g[5]
    return float(g[1].heading_at(s))


def _reverses(lane: Any, other: Any, other_is_next: bool) -> bool:
    """Whether ``other`` (the lane after / before ``lane``) heads back, > 90 degrees off."""
    if other_is_next:
        a = other.heading_at(0.0) - lane.heading_at(lane.length)
    else:
        a = lane.heading_at(0.0) - other.heading_at(other.length)
    return abs(utils.wrap_to_pi(a)) > np.pi / 2


class FastRoadNetwork(RoadNetwork):
    """``RoadNetwork`` whose ``get_closest_lane_index`` (called by every vehicle every step)
    runs in scalar float arithmetic on cached lane parameters instead of small numpy calls
    (~10x faster); same distance as ``distance_with_heading``, same first-minimum choice.
    Straight, sine and circular lanes are computed directly, others by their own methods."""

    @classmethod
    def from_network(cls, network: RoadNetwork) -> FastRoadNetwork:
        fast = cls()
        fast.graph = network.graph
        return fast

    def geometry(self, lane: Any) -> tuple:
        """Cached :func:`_lane_geometry` of ``lane`` (lanes are immutable once built)."""
        cache = self.__dict__.setdefault("_geometry", {})
        entry = cache.get(id(lane))
        if entry is None or entry[0] is not lane:  # (the entry keeps the lane: ids stay unique)
            entry = cache[id(lane)] = (lane, _lane_geometry(lane))
        return entry[1]

    def _lane_list(self) -> list[tuple[LaneIndex, Any, tuple]]:
        n = sum(len(lanes) for to in self.graph.values() for lanes in to.values())
        cached = self.__dict__.get("_lanes")
        if cached is None or len(cached) != n:
            cached = [((a, b, i), lane, self.geometry(lane)) for a, to in self.graph.items()
                      for b, lanes in to.items() for i, lane in enumerate(lanes)]
            self._lanes = cached
        return cached

    def get_closest_lane_index(self, position: np.ndarray,
                               heading: float | None = None) -> LaneIndex:
        x, y = float(position[0]), float(position[1])
        best, best_d = None, math.inf
        for index, lane, g in self._lane_list():
            s, r = _local_xy(g, x, y)
            d = abs(r) + max(s - lane.length, 0) + max(0 - s, 0)
            if heading is not None:
                a = heading - _heading_at(g, s)
                d += 1.0 * abs((a + math.pi) % (2 * math.pi) - math.pi)
            if d < best_d:
                best, best_d = index, d
        return best


class FastNeighboursMixin:
    """``Road.neighbour_vehicles`` in scalar arithmetic (same lanes searched, same on-lane
    test, same tie-breaking), for roads on a :class:`FastRoadNetwork`.

    ``skip_reverse_lanes`` (off by default, i.e. exactly highway-env) leaves out connected
    lanes that turn back by more than 90 degrees. intersection-v2's exit road ``il2 -> o2``
    "continues" into the opposite incoming road ``o2 -> ir2`` (they share node ``o2``), so
    with connected-lane search an NPC leaving the junction takes oncoming traffic for a
    leader 10 m ahead and brakes to a standstill on the exit road, blocking it.
    """

    skip_reverse_lanes: bool = False

    def neighbour_vehicles(self, vehicle: Any, lane_index: LaneIndex = None
                           ) -> tuple[Any | None, Any | None]:
        network = self.network
        if not isinstance(network, FastRoadNetwork):
            return super().neighbour_vehicles(vehicle, lane_index)
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = network.get_lane(lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        lanes_offsets: list[tuple[Any, float]] = [(lane, 0)]
        if self.neighbour_vehicles_connected_lanes:
            _from, _to, _id = lane_index
            for next_lanes in network.graph.get(_to, {}).values():
                if _id < len(next_lanes):
                    lanes_offsets.append((next_lanes[_id], lane.length))
                elif next_lanes:
                    lanes_offsets.append((next_lanes[0], lane.length))
            for to_dict in network.graph.values():
                if _from in to_dict:
                    prev_lanes = to_dict[_from]
                    if _id < len(prev_lanes):
                        prev_lane = prev_lanes[_id]
                    elif prev_lanes:
                        prev_lane = prev_lanes[0]
                    else:
                        continue
                    lanes_offsets.append((prev_lane, -prev_lane.length))
        if self.skip_reverse_lanes:
            lanes_offsets = [(ln, off) for ln, off in lanes_offsets
                             if off == 0 or not _reverses(lane, ln, off > 0)]
        searched = []
        for search_lane, offset in lanes_offsets:
            g = network.geometry(search_lane)
            if g[0] == "other":  # width may vary along the lane: highway-env's own test
                return super().neighbour_vehicles(vehicle, lane_index)
            searched.append((g, search_lane.width_at(0.0) / 2 + 1, -search_lane.VEHICLE_LENGTH,
                             search_lane.length + search_lane.VEHICLE_LENGTH, offset))
        s_front = s_rear = None
        v_front = v_rear = None
        for v in self.vehicles + self.objects:
            if v is vehicle or isinstance(v, Landmark):
                continue
            x, y = float(v.position[0]), float(v.position[1])
            for g, half_width, s_min, s_max, offset in searched:
                s_v, lat_v = _local_xy(g, x, y)
                if not (abs(lat_v) <= half_width and s_min <= s_v < s_max):
                    continue
                s_v += offset
                if s <= s_v and (s_front is None or s_v <= s_front):
                    s_front, v_front = s_v, v
                if s_v < s and (s_rear is None or s_v > s_rear):
                    s_rear, v_rear = s_v, v
                break  # matched on this lane, no need to check others
        return v_front, v_rear


class FastRoad(FastNeighboursMixin, Road):
    """highway-env ``Road`` with vectorised neighbour search (see FastNeighboursMixin)."""


# ==================================================================== intersection
class NoReverseIDMVehicle(IDMVehicle):
    """highway-env's IDM/MOBIL NPC whose speed is clamped at 0.

    highway-env's IDM overshoots through zero when it brakes to a stop (``speed += a * dt``
    with a large gap term; worse at 10 Hz than at 15 Hz) and its NPCs then reverse at up to
    ~1 m/s -- into whoever waits behind them, typically the ego at a junction.
    """

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0:
            self.speed = 0.0


class JunctionIDMVehicle(NoReverseIDMVehicle):
    """intersection-v2's NPC: IDM with the parameters intersection-v0/v2 write into
    ``IDMVehicle`` itself (low jam distance, brisk acceleration, gentle braking), held here as
    this subclass's own class attributes so no other env in the process is affected."""

    DISTANCE_WANTED = 7.0
    COMFORT_ACC_MAX = 6.0
    COMFORT_ACC_MIN = -3.0


def _predict_trajectory(v: Vehicle, times: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """``v.predict_trajectory_constant_speed(times)`` as (position, heading) pairs.

    Controlled vehicles (the NPCs) predict along their route at constant speed, cheaply, in
    highway-env itself. A plain ``Vehicle`` (the ContinuousAction ego) deep-copies itself --
    and with it the whole road -- and integrates constant steering at constant speed; here
    the same integration is done in closed form (``Vehicle.step``'s arithmetic, line by line).
    """
    if type(v).predict_trajectory_constant_speed is not Vehicle.predict_trajectory_constant_speed \
            or type(v).step is not Vehicle.step:
        return list(zip(*v.predict_trajectory_constant_speed(times), strict=False))
    steer = v.action["steering"] if v.prediction_type == "constant_steering" else 0.0
    acc = 0.0
    dts = np.diff(np.concatenate(([0.0], times)))
    pos, heading, speed = v.position.copy(), v.heading, v.speed
    crashed, impact = v.crashed, v.impact
    out = []
    for dt in dts:
        if crashed:
            steer, acc = 0, -1.0 * speed
        steer, acc = float(steer), float(acc)
        if speed > v.MAX_SPEED:
            acc = min(acc, 1.0 * (v.MAX_SPEED - speed))
        elif speed < v.MIN_SPEED:
            acc = max(acc, 1.0 * (v.MIN_SPEED - speed))
        beta = np.arctan(1 / 2 * np.tan(steer))
        pos += speed * np.array([np.cos(heading + beta), np.sin(heading + beta)]) * dt
        if impact is not None:
            pos += impact
            crashed, impact = True, None
        heading += speed * np.sin(beta) / (v.LENGTH / 2) * dt
        speed += acc * dt
        out.append((pos.copy(), heading))
    return out


class FastRegulatedRoad(FastNeighboursMixin, RegulatedRoad):
    """``RegulatedRoad`` (right-of-way: the lower-priority vehicle of a predicted conflict
    yields), with the same decisions computed ~10x faster.

    highway-env predicts both vehicles of every pair afresh, and the ContinuousAction ego's
    prediction deep-copies the whole road each time (n road copies per regulation step: the
    bulk of intersection-v2's run time at 10 Hz). Here each vehicle's prediction is computed
    once per regulation step (it depends on position, speed and route only, which the
    regulation does not change) and the ego's in closed form (:func:`_predict_trajectory`).
    tests/test_scenarios_junction.py checks the yielding decisions against RegulatedRoad.
    """

    HORIZON, STEP = 3, 0.25  # RegulatedRoad.is_conflict_possible defaults

    def enforce_road_rules(self) -> None:
        for v in self.vehicles:  # unfreeze previous yielding vehicles (as RegulatedRoad)
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= self.YIELD_DURATION * self.REGULATION_FREQUENCY:
                    v.target_speed = v.lane.speed_limit
                    delattr(v, "color")
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        times = np.arange(self.STEP, self.HORIZON, self.STEP)
        cache: dict[int, list] = {}

        def predicted(v: Vehicle) -> list:
            if id(v) not in cache:
                cache[id(v)] = _predict_trajectory(v, times)
            return cache[id(v)]

        vehicles = self.vehicles
        for i in range(len(vehicles) - 1):
            for j in range(i + 1, len(vehicles)):
                v1, v2 = vehicles[i], vehicles[j]
                if not self._conflict(v1, v2, predicted(v1), predicted(v2)):
                    continue
                yielding = self.respect_priorities(v1, v2)
                if (yielding is not None and isinstance(yielding, ControlledVehicle)
                        and not isinstance(yielding, MDPVehicle)):
                    yielding.color = self.YIELDING_COLOR
                    yielding.target_speed = 0
                    yielding.is_yielding = True
                    yielding.yield_timer = 0

    @staticmethod
    def _conflict(v1: Vehicle, v2: Vehicle, p1: list, p2: list) -> bool:
        """RegulatedRoad.is_conflict_possible on precomputed trajectories."""
        for (x1, h1), (x2, h2) in zip(p1, p2, strict=False):
            if np.linalg.norm(x2 - x1) > v1.LENGTH:
                continue
            if utils.rotated_rectangles_intersect(
                    (x1, 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, h1),
                    (x2, 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, h2)):
                return True
        return False


def _path_points(network: RoadNetwork, route: list[LaneIndex], s0: float,
                 step: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step`` m along ``route`` from arc ``s0`` on its first lane; (xy, arc)."""
    pts, arcs, base = [], [], 0.0
    for k, li in enumerate(route):
        lane = network.get_lane(li)
        start = s0 if k == 0 else 0.0
        for s in np.arange(start, lane.length, step):
            pts.append(lane.position(s, 0.0))
            arcs.append(base + s - start)
        base += lane.length - start
    return np.asarray(pts), np.asarray(arcs)


class IntersectionEnv(RouteScenarioMixin, ConnectedLaneIntersectionEnv):
    """Unprotected turn (left / straight / right, by seed or ``config["turn"]``) at
    intersection-v2's 4-way junction, approaching from the south on the minor road.

    The horizontal road has priority (highway-env's ``RegulatedRoad``: the lower-priority
    vehicle of a predicted conflict yields; the ego, a plain ``Vehicle``, never does, so it
    must give way itself). On top of v2's random traffic, a *challenger* NPC whose path
    crosses the ego's route is placed so that it reaches the conflict point when an ego
    keeping its initial speed would (+- ``challenger_jitter`` s): yielding is required in
    most episodes. Success: reach ``exit_distance`` m into the exit road without collision.

    Differences from intersection-v2, for speed at 10 Hz, for a clean contract or to remove
    v2 artefacts that stall traffic:

    * NPCs are :class:`JunctionIDMVehicle` (v2's IDM parameters without the process-wide
      ``IDMVehicle`` mutation) and do not reverse (:class:`NoReverseIDMVehicle`);
    * the road is a :class:`FastRegulatedRoad`, whose neighbour search ignores lanes that turn
      back (in v2 an NPC leaving the junction brakes for oncoming traffic, see
      :class:`FastNeighboursMixin`);
    * ``spawn_probability`` is per second (v2 applies it per policy step: 10x more at 10 Hz);
    * NPCs spawn ``spawn_longitudinal`` m into their approach (v2: ~5 m, 95 m out, where they
      only cost time) and are cleared ``clear_distance`` m into their exit road; crashed NPCs
      are towed after ``clear_crashed_after`` s.
    """

    ability = "give_way"
    expert_kind = "search"
    cruise_speed = 10.0  # the approach lanes' speed limit; v2 starts the ego at it
    search_speeds = (0.0, 4.0, 7.0, 10.0)

    TURN_DESTINATION: ClassVar[dict[str, str]] = {"left": "o1", "straight": "o2", "right": "o3"}

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update({
            "duration": 18.0,  # a left turn behind priority traffic can take ~15 s
            "turn": None,  # "left" | "straight" | "right"; None: by seed (see _choose)
            "initial_vehicle_count": 8,  # v2's initial traffic, incl. its own challenger
            "spawn_probability": 0.6,  # per second (see class docstring)
            "spawn_longitudinal": 40.0,  # m into the 100 m approach lane
            "clear_distance": 40.0,  # m into the exit lane
            "challenger": True,
            "challenger_jitter": 0.6,  # s, uniform +- around the naive ego's arrival
            "exit_distance": 25.0,  # goal: m into the exit road (v2's has_arrived)
            "other_vehicles_type": f"{__name__}.JunctionIDMVehicle",
        })
        return config

    def _make_road(self) -> None:
        super()._make_road()
        base = self.road
        self.road = FastRegulatedRoad(
            network=FastRoadNetwork.from_network(base.network), np_random=self.np_random,
            record_history=base.record_history,
            neighbour_vehicles_connected_lanes=base.neighbour_vehicles_connected_lanes)
        self.road.skip_reverse_lanes = True  # see FastNeighboursMixin

    def _reset(self) -> None:
        self._make_road()
        turn = self._choose("turn", ("left", "straight", "right"))
        self._make_vehicles(self.config["initial_vehicle_count"], turn)

    def _make_vehicles(self, n_vehicles: int = 8, turn: str = "left") -> None:
        """v2's scene (random traffic, warm-up) + a timed challenger + the ego on o0."""
        net = self.road.network
        for t in range(n_vehicles - 1):
            self._spawn_vehicle(np.linspace(0, 80, n_vehicles)[t])
        hz = self.config["simulation_frequency"]
        for _ in range(3 * hz):  # 3 s of warm-up, as v2
            self.road.act()
            self.road.step(1 / hz)

        ego_lane_index = ("o0", "ir0", 0)
        ego_lane = net.get_lane(ego_lane_index)
        ego_s = 60.0 + 5.0 * self.np_random.normal(1.0)
        route = plan_route_lanes(net, ego_lane_index, self.TURN_DESTINATION[turn])
        speed = float(ego_lane.speed_limit)
        if self.config["challenger"]:
            self._place_challenger(route, ego_s, speed)

        ego = self.action_type.vehicle_class(self.road, ego_lane.position(ego_s, 0.0),
                                             speed=speed, heading=ego_lane.heading_at(ego_s))
        self.road.vehicles = [v for v in self.road.vehicles
                              if np.linalg.norm(v.position - ego.position) >= 20]
        self.road.vehicles.append(ego)
        self.controlled_vehicles = [ego]
        self._start_route(route, goal_s=self.config["exit_distance"],
                          turn=COMMANDS.index(turn), junction_index=1)

    def _place_challenger(self, ego_route: list[LaneIndex], ego_s: float,
                          ego_speed: float) -> None:
        """An NPC on a conflicting path, timed to meet an ego that keeps ``ego_speed``."""
        net = self.road.network
        ego_pts, ego_arc = _path_points(net, ego_route, ego_s)
        options = []
        for origin in ("1", "2", "3"):
            for dest in ("0", "1", "2", "3"):
                if dest == origin:
                    continue
                route = plan_route_lanes(net, (f"o{origin}", f"ir{origin}", 0), f"o{dest}")
                pts, arcs = _path_points(net, route[1:], 0.0)
                dist = np.linalg.norm(ego_pts[:, None, :] - pts[None, :, :], axis=-1)
                hit = np.argwhere(dist < 2.5)
                if len(hit):
                    i, j = hit[np.argmin(ego_arc[hit[:, 0]])]  # the ego's first conflict
                    options.append((route, float(ego_arc[i]), float(arcs[j])))
        if not options:
            return
        route, ego_arc_c, npc_arc_c = options[int(self.np_random.integers(len(options)))]
        npc_speed = 8.0
        jitter = self.np_random.uniform(-1.0, 1.0) * self.config["challenger_jitter"]
        t_meet = ego_arc_c / ego_speed + jitter
        approach = net.get_lane(route[0])
        s = approach.length + npc_arc_c - npc_speed * t_meet  # on the approach lane
        if not 0.0 <= s < approach.length:
            return
        vehicle_type = utils.class_from_path(self.config["other_vehicles_type"])
        npc = vehicle_type.make_on_lane(self.road, route[0], longitudinal=s, speed=npc_speed)
        npc.plan_route_to(route[-1][1])
        npc.randomize_behavior()
        self.road.vehicles = [v for v in self.road.vehicles
                              if np.linalg.norm(v.position - npc.position) >= 12]
        self.road.vehicles.append(npc)

    def _after_simulate(self) -> None:
        self._clear_vehicles()
        p = self.config["spawn_probability"] / self.config["policy_frequency"]
        self._spawn_vehicle(longitudinal=self.config["spawn_longitudinal"] - 5.0,
                            spawn_probability=p)

    def _clear_vehicles(self) -> None:
        """Drop NPCs ``clear_distance`` m into their exit road (and route-less ones)."""
        def leaving(v: Vehicle) -> bool:
            return ("il" in v.lane_index[0] and "o" in v.lane_index[1]
                    and v.lane.local_coordinates(v.position)[0] >= self.config["clear_distance"])

        self.road.vehicles = [v for v in self.road.vehicles if v in self.controlled_vehicles
                              or not (leaving(v) or v.route is None)]

    def _status_extras(self) -> dict[str, Any]:
        extras = super()._status_extras()
        extras["turn"] = COMMANDS[self._turn]
        return extras


# ==================================================================== roundabout
class RoundaboutEnv(RouteScenarioMixin, ConnectedLaneRoundaboutEnv):
    """Entering roundabout-v1 from the south and leaving by the east (right), north
    (straight) or west (left) exit, by seed or ``config["exit"]``.

    Traffic on the ring has priority; NPCs (IDM) do not yield to an entering ego, so the ego
    must find a gap. v1's scene (an incoming car timed to meet the ego at the entry, two ring
    cars, one entering from the east) is kept; on top, NPCs keep arriving on the other three
    entries at ``spawn_probability`` per second.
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
        config.update({
            "duration": 25.0,  # the left exit is 140 m of route
            "exit": None,  # "right" | "straight" | "left"; None: by seed (see _choose)
            "other_vehicles_type": f"{__name__}.NoReverseIDMVehicle",
            "spawn_probability": 0.5,  # per second
            "exit_distance": 10.0,  # goal: m down the exit road (after the exit curve)
            "max_vehicles": 8,  # NPC cap, for speed
        })
        return config

    def _make_road(self) -> None:
        super()._make_road()
        base = self.road
        self.road = FastRoad(
            network=FastRoadNetwork.from_network(base.network), np_random=self.np_random,
            record_history=base.record_history,
            neighbour_vehicles_connected_lanes=base.neighbour_vehicles_connected_lanes)

    def _reset(self) -> None:
        self._make_road()
        exit_ = self._choose("exit", ("right", "straight", "left"))
        self._make_vehicles()
        route = plan_route_lanes(self.road.network, ("ser", "ses", 0), self.EXITS[exit_])
        on_ring = [k for k, li in enumerate(route) if li[0] in self._RING]
        self._start_route(route, goal_s=self.config["exit_distance"],
                          turn=COMMANDS.index(exit_), junction_index=on_ring[-1] + 1)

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
            return (v.lane_index[1].endswith("xr")
                    and v.lane.local_coordinates(v.position)[0] > 20.0)

        self.road.vehicles = [v for v in self.road.vehicles
                              if v in self.controlled_vehicles or not leaving(v)]

    def _status_extras(self) -> dict[str, Any]:
        extras = super()._status_extras()
        extras["exit"] = COMMANDS[self._turn]
        return extras
