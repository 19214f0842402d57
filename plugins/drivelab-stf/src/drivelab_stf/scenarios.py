"""The STF-SAC decision-making settings (Luo et al. 2024, its scenario tables) as scenarios.

Three scenarios outside the default suite (``ScenarioSpec.suite=False``, the
``drivelab.scenarios`` entry points of this distribution: :mod:`drivelab_stf.specs`), usable
by name wherever a scenario is named:

* ``stf_highway`` (:class:`STFHighwayEnv`): a straight 5-lane highway, lanes 3.6 m wide, IDM/
  MOBIL traffic driving 13.4 m/s on average; drive ``finish_distance`` m.
* ``stf_intersection`` (:class:`STFIntersectionEnv`): an arterial junction, 8 lanes on the
  vertical road (4 per direction), 6 on the horizontal one (3 per direction), lanes 3 m wide,
  traffic driving 7.2 m/s on average; drive straight across to a goal beyond the junction.
* ``stf_obstacles`` (:class:`STFObstaclesEnv`): the highway with obstacle vehicles at named
  positions A-D (``config["obstacles"]``: ``"A,C"``, ``"A,C,D"``, ``"A,B,C,D"``).

Region of interest: ``config["roi"] = [lateral, longitudinal]`` half-widths (m) in the ego frame,
the paper's table (highway and obstacles +-4 m x +-70 m, intersection +-15 m x +-10 m); an RL
state builder takes the vehicles inside it as the ego's neighbours. The scenarios do not use it.

Observation (what ``step`` returns): the suite's Kinematics array (8 x [presence, x, y, vx, vy],
world frame, see ``drivelab.sim.base.BASE_CONFIG``), computed without pandas
(:class:`FastKinematicObservation`, same values). An RL agent builds its own state from the env.

Reward (:class:`STFRewardMixin`, the paper's Sec. 2.3.2 is lost; this is drivelab's design), per
10 Hz step, weights in the config::

    r = speed_reward     * (1 - |v - v*| / v*) clipped to [-1, 1]   v: speed along the lane
      + progress_reward  * route progress this step / route length  (sums to the weight)
      + collision_reward * [collided this step]                     (terminal)
      + success_reward   * [reached the goal this step]             (terminal)
      + lane_centering_reward * min((lateral offset / half lane width)^2, 1), on the road
      + steering_reward  * steer^2                                  (normalised action)
      + off_road_reward  * [off the road]

``v*`` is ``config["target_speed"]``. The speed term integrates to the same total over a fixed
distance at any speed up to ``v*``; what makes fast driving pay is the discounted, earlier success
bonus and the time limit (no success bonus after it). ``_rewards()`` returns the unweighted terms.

Termination: a collision or success terminates; the time limit (``duration``) truncates
(``status().timed_out``). Leaving the road does not end an episode: it earns no progress and
``off_road_reward`` per step (and counts as an infraction in the driving score).
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.observation import KinematicObservation
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import LaneIndex, Road
from highway_env.vehicle.kinematics import Vehicle

from drivelab.errors import DrivelabError
from drivelab.sim.base import BASE_CONFIG
from drivelab.sim.expert_search import SearchExpert
from drivelab.sim.scenarios.fast_road import FastNeighboursMixin, FastRoadNetwork
from drivelab.sim.scenarios.highway import StraightRoadScenario
from drivelab.sim.scenarios.intersection import FastRegulatedRoad, JunctionIDMVehicle
from drivelab.sim.scenarios.urban import UrbanScenarioMixin
from drivelab.sim.vehicles import PinnedIDMVehicle

#: reward weights shared by the three scenarios (see the module docstring)
REWARD_CONFIG: dict[str, float] = {
    "speed_reward": 0.4,
    "progress_reward": 5.0,
    "collision_reward": -10.0,
    "success_reward": 10.0,
    "lane_centering_reward": -0.05,
    "steering_reward": -0.05,
    "off_road_reward": -0.5,
}

#: obstacle positions: name -> (lane offset from the ego's lane, -1 = left; m ahead of the ego)
OBSTACLE_LAYOUT: dict[str, tuple[int, float]] = {
    "A": (0, 45.0),  # in the ego's lane
    "B": (-1, 45.0),  # beside A on the left: with A a wall across two lanes
    "C": (1, 75.0),  # right lane, further ahead: closes the right-hand way round A
    "D": (-1, 105.0),  # left lane, further still: closes the left-hand way round A
}


class STFError(DrivelabError):
    """A configuration an STF scenario cannot build."""


# ----------------------------------------------------------------------------- speed-ups
class FastCollisionsRoad(Road):
    """``Road.step`` checking collisions only for pairs that can touch this step.

    highway-env tests every pair of vehicles every simulation step (its first test is a
    distance bound); here one vectorised distance matrix picks the pairs within a superset of
    that bound and only those run ``handle_collisions``, in highway-env's order, so the outcome
    is the same. Put it after the road classes that call ``super().step`` (RegulatedRoad).
    """

    def step(self, dt: float) -> None:
        vehicles = self.vehicles
        for vehicle in vehicles:
            vehicle.step(dt)
        n = len(vehicles)
        if n > 1:
            pos = np.array([v.position for v in vehicles], dtype=np.float64)
            half = np.array([v.diagonal / 2 for v in vehicles]) + 1e-6
            reach = half + np.abs(np.array([v.speed for v in vehicles])) * dt
            dist = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(-1))
            near = np.triu(dist <= reach[:, None] + half[None, :], k=1)
            pairs = np.argwhere(near)  # row-major: (i, j) ascending, as highway-env's loops
        else:
            pairs = ()
        objects = self.objects
        k = 0
        for i, vehicle in enumerate(vehicles):
            while k < len(pairs) and pairs[k][0] == i:
                vehicle.handle_collisions(vehicles[pairs[k][1]], dt)
                k += 1
            for other in objects:
                vehicle.handle_collisions(other, dt)


class STFRoad(FastNeighboursMixin, FastCollisionsRoad):
    """The highway scenarios' road: fast neighbour search and collision checks."""


class STFRegulatedRoad(FastRegulatedRoad, FastCollisionsRoad):
    """The intersection's road: right of way (FastRegulatedRoad) and fast collision checks.

    One change to the priority rule: an NPC already in the junction box (``box``: half
    extents x, y around the origin) clears it and never yields; the other car of the conflict
    yields instead if it is an NPC outside the box, else nobody does. (highway-env stops the
    lower-priority car wherever it is: inside the box it blocks the crossing lanes, whose cars
    brake for it as their leader, and the junction locks until the episode times out.)
    """

    box: tuple[float, float] = (0.0, 0.0)

    def _in_box(self, v: Vehicle) -> bool:
        return abs(v.position[0]) <= self.box[0] and abs(v.position[1]) <= self.box[1]

    def respect_priorities(self, v1: Vehicle, v2: Vehicle) -> Vehicle | None:
        yielding = FastRegulatedRoad.respect_priorities(v1, v2)
        if isinstance(yielding, ArterialIDMVehicle) and self._in_box(yielding):
            other = v2 if yielding is v1 else v1
            if isinstance(other, ArterialIDMVehicle) and not self._in_box(other):
                return other
            return None
        return yielding


class FastKinematicObservation(KinematicObservation):
    """``KinematicObservation.observe`` without pandas, for un-normalised, sorted observations of
    the five basic features (the suite's setting); same array. Other settings use highway-env's."""

    BASIC = ("presence", "x", "y", "vx", "vy")

    def observe(self) -> np.ndarray:
        if (
            self.normalize
            or self.order != "sorted"
            or not set(self.features) <= set(self.BASIC)
            or not self.env.road
        ):
            return super().observe()
        ego = self.observer_vehicle
        close = self.env.road.close_objects_to(
            ego,
            self.env.PERCEPTION_DISTANCE,
            count=self.vehicles_count - 1,
            see_behind=self.see_behind,
            sort=True,
            vehicles_only=not self.include_obstacles,
        )
        cols = [self.BASIC.index(f) for f in self.features]
        out = np.zeros((self.vehicles_count, len(self.BASIC)), dtype=np.float64)
        out[0] = _row(ego)
        origin = None if self.absolute else out[0].copy()
        for k, v in enumerate(close[-self.vehicles_count + 1 :] if close else [], start=1):
            out[k] = _row(v)
            if origin is not None:
                out[k, 1:] -= origin[1:]
        return out[:, cols].astype(self.space().dtype)


def _row(v: Any) -> np.ndarray:
    """presence, x, y, vx, vy of a vehicle or a road object (``to_dict``'s values)."""
    vel = v.velocity if isinstance(v, Vehicle) else (0.0, 0.0)
    return np.array([1.0, v.position[0], v.position[1], vel[0], vel[1]], dtype=np.float64)


# ----------------------------------------------------------------------------- reward
class STFRewardMixin(ABC):
    """The STF-SAC decision reward (module docstring); put it first in the bases. A scenario
    family provides :meth:`_stf_success` (its success flag)."""

    def define_spaces(self) -> None:
        super().define_spaces()
        if type(self.observation_type) is KinematicObservation:
            self.observation_type.__class__ = FastKinematicObservation  # same state, faster

    @abstractmethod
    def _stf_success(self) -> bool:
        """Whether the scenario's goal is reached (the success term's flag)."""

    def _rewards(self, action: Any) -> dict[str, float]:
        ego = self.vehicle
        lane = ego.lane
        s, r = lane.local_coordinates(ego.position)
        on_road = bool(lane.on_lane(ego.position, s, r))
        forward = float(ego.speed * np.cos(ego.heading - lane.heading_at(s)))
        target = float(self.config["target_speed"])
        steer = 0.0 if action is None else float(np.clip(np.asarray(action).reshape(-1)[1], -1, 1))
        return {
            "speed": float(np.clip(1.0 - abs(forward - target) / target, -1.0, 1.0)),
            "progress": self._progress_delta / max(self.route_length(), 1e-6),
            "collision": float(ego.crashed),
            "success": float(self._stf_success()),
            "lane_centering": min((r / (lane.width_at(s) / 2)) ** 2, 1.0) if on_road else 0.0,
            "steering": steer * steer,
            "off_road": float(not on_road),
        }

    def _reward(self, action: Any) -> float:
        c = self.config
        return float(sum(c[f"{k}_reward"] * v for k, v in self._rewards(action).items()))


# ----------------------------------------------------------------------------- highway
class STFHighwayEnv(STFRewardMixin, StraightRoadScenario):
    """A straight ``lanes_count``-lane highway of ``lane_width`` m lanes with IDM/MOBIL traffic
    (``vehicles_count`` cars over ``traffic_span`` m around the ego, target speeds normal around
    ``traffic_speed``). The ego starts in lane ``ego_lane`` (0 = leftmost) near the traffic
    speed; its route is the road, any lane. Success: ``finish_distance`` m along the road
    without collision. Command: always ``straight``; the expert (IDM/MOBIL) picks lanes freely."""

    ability = "overtaking"
    expert_kind = "idm"
    START_S: ClassVar[float] = 80.0  # the ego's start along the road (m)

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(
            {
                "duration": 20.0,  # s
                "lanes_count": 5,
                "lane_width": 3.6,  # m
                "road_length": 900.0,  # m; past where any car gets within the duration
                "finish_distance": 200.0,  # m of road from the ego's start
                "ego_lane": 2,  # 0 = leftmost; None: by seed
                "ego_speed": [12.0, 15.0],  # m/s at the start
                "target_speed": 20.0,  # m/s: the reward's speed term and the expert's cruise
                "vehicles_count": 20,
                "traffic_span": [-70.0, 170.0],  # m around the ego's start where cars are placed
                # m/s: mean cruise speed of the traffic; cars queue behind slower ones, so the
                # speed driven averages 13.4 m/s (the paper's), measured over expert episodes
                "traffic_speed": 14.7,
                "traffic_speed_std": 2.0,
                "traffic_speed_range": [10.0, 19.5],
                "min_gap": 20.0,  # m between car centres in one lane at the start
                "npc_lane_changes": True,  # MOBIL for the traffic
                "roi": [4.0, 70.0],  # [lateral, longitudinal] half-widths (m), ego frame
                **REWARD_CONFIG,
            }
        )
        return cfg

    def _create_road(self) -> None:
        c = self.config
        n, width = int(c["lanes_count"]), float(c["lane_width"])
        net = FastRoadNetwork()
        for lane in range(n):
            y = lane * width
            net.add_lane(
                "0",
                "1",
                StraightLane(
                    [0.0, y],
                    [float(c["road_length"]), y],
                    width=width,
                    line_types=(
                        LineType.CONTINUOUS_LINE if lane == 0 else LineType.STRIPED,
                        LineType.CONTINUOUS_LINE if lane == n - 1 else LineType.NONE,
                    ),
                    speed_limit=30.0,
                ),
            )
        self.road = STFRoad(
            network=net,
            np_random=self.np_random,
            record_history=c["show_trajectories"],
            neighbour_vehicles_connected_lanes=False,  # one road: no lanes to connect
        )

    def _ego_lane_id(self) -> int:
        lane = self.config["ego_lane"]
        n = int(self.config["lanes_count"])
        if lane is None:
            return int(self.np_random.integers(n))
        if not 0 <= int(lane) < n:
            raise STFError(f"ego_lane={lane} is not a lane of the {n}-lane road (0..{n - 1}).")
        return int(lane)

    def _create_vehicles(self) -> None:
        c, rng = self.config, self.np_random
        s0 = self.START_S
        lane = self._ego_lane_id()
        ego = self._spawn_cruising_ego(lane, s0, float(rng.uniform(*c["ego_speed"])))
        self._cruise_speed = float(c["target_speed"])
        self._place_scenario_vehicles(lane, s0)
        self._place_traffic(lane, s0, int(c["vehicles_count"]))
        self._start_tracking([self.lane_index(lane)], self.lane_s(ego) + c["finish_distance"])

    def _place_scenario_vehicles(self, ego_lane: int, s0: float) -> None:
        """Hook: vehicles placed before the traffic (the obstacles); keep-clear zones in
        ``self._keep_clear`` (lane -> list of (lo, hi) in s)."""
        self._keep_clear = {ego_lane: [(s0 - 25.0, s0 + 30.0)]}

    def _place_traffic(self, ego_lane: int, s0: float, count: int) -> None:
        c, rng = self.config, self.np_random
        n = int(c["lanes_count"])
        lo, hi = (s0 + float(x) for x in c["traffic_span"])
        taken: dict[int, list[float]] = {k: [] for k in range(n)}
        for k in range(n):
            if k != ego_lane:
                self._keep_clear.setdefault(k, []).append((s0 - 10.0, s0 + 10.0))
        mean, std = float(c["traffic_speed"]), float(c["traffic_speed_std"])
        vmin, vmax = (float(x) for x in c["traffic_speed_range"])
        for _ in range(count):
            k = int(rng.integers(n))
            for _ in range(20):
                s = float(rng.uniform(lo, hi))
                if all(abs(s - t) >= c["min_gap"] for t in taken[k]) and not any(
                    a <= s <= b for a, b in self._keep_clear.get(k, [])
                ):
                    taken[k].append(s)
                    speed = float(np.clip(rng.normal(mean, std), vmin, vmax))
                    self._spawn(
                        PinnedIDMVehicle, k, s, speed, enable_lane_change=c["npc_lane_changes"]
                    )
                    break

    def _stf_success(self) -> bool:
        return bool(self._success)

    def expert_preferred_lane(self) -> int | None:
        return None  # the whole road is the route: MOBIL chooses

    def _extras(self) -> dict[str, Any]:
        ego_s = self.lane_s(self.vehicle)
        npcs = [v for v in self.road.vehicles if v is not self.vehicle]
        return {
            "lane": int(self.vehicle.lane_index[2]),
            "overtaken": int(sum(self.lane_s(v) < ego_s for v in npcs)),
            "time": float(self.time),
        }


# ----------------------------------------------------------------------------- obstacles
def parse_obstacles(value: str | Sequence[str]) -> tuple[str, ...]:
    """``"A,C"`` or ``["A", "C"]`` -> ``("A", "C")``; names from :data:`OBSTACLE_LAYOUT`."""
    names = value.split(",") if isinstance(value, str) else list(value)
    names = [str(n).strip().upper() for n in names if str(n).strip()]
    bad = [n for n in names if n not in OBSTACLE_LAYOUT]
    if bad or not names or len(set(names)) != len(names):
        raise STFError(
            f"obstacles={value!r}: give distinct obstacle positions among "
            f'{", ".join(OBSTACLE_LAYOUT)} (e.g. "A,C", "A,C,D" or "A,B,C,D", the '
            f"paper's setups), as a comma-separated string or a list."
        )
    return tuple(sorted(names))


class STFObstaclesEnv(STFHighwayEnv):
    """The STF highway with stopped (or slow, ``obstacle_speed``) obstacle vehicles at the
    positions ``obstacles`` names (:data:`OBSTACLE_LAYOUT`, relative to the ego's start in the
    middle lane: A ahead in its lane, B beside A on the left, C in the right lane further on, D
    in the left lane further still), each jittered by up to ``obstacle_jitter`` m. A and C
    leave one way round A, A/C/D force a second lane change, A/B/C/D close two lanes at A.
    Traffic (``vehicles_count`` cars) starts only where no obstacle is ahead of it in its lane.
    Success: the finish, past every obstacle, without collision."""

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(
            {
                "obstacles": "A,C",  # "A,C" | "A,C,D" | "A,B,C,D" (or any subset, or a list)
                "obstacle_jitter": 3.0,  # m, uniform +- on each obstacle's distance
                "obstacle_speed": 0.0,  # m/s: 0 = stopped vehicles
                "finish_distance": 160.0,  # m: 55 m past the furthest obstacle
                "vehicles_count": 8,
            }
        )
        return cfg

    def _place_scenario_vehicles(self, ego_lane: int, s0: float) -> None:
        super()._place_scenario_vehicles(ego_lane, s0)
        c, rng = self.config, self.np_random
        n = int(c["lanes_count"])
        self.obstacles: dict[str, Vehicle] = {}
        for name in parse_obstacles(c["obstacles"]):
            offset, ahead = OBSTACLE_LAYOUT[name]
            lane = ego_lane + offset
            if not 0 <= lane < n:
                raise STFError(
                    f"obstacle {name} goes in lane {lane}, off the {n}-lane road: start the "
                    f"ego (ego_lane) at least one lane from each edge."
                )
            s = s0 + ahead + float(rng.uniform(-1.0, 1.0)) * float(c["obstacle_jitter"])
            # a plain kinematic Vehicle: constant speed, straight on, never changes lane
            self.obstacles[name] = self._spawn(Vehicle, lane, s, float(c["obstacle_speed"]))
            # no traffic starts behind it in its lane: it would queue there, beside the ego
            self._keep_clear.setdefault(lane, []).append((-np.inf, s + 10.0))

    def passed_obstacles(self) -> int:
        """Obstacles the ego's rear is ahead of the front of (m along the road)."""
        ego_s = self.lane_s(self.vehicle)
        return sum(ego_s - self.lane_s(o) > Vehicle.LENGTH for o in self.obstacles.values())

    def _goal_reached(self) -> bool:
        return self.passed_obstacles() == len(self.obstacles) and super()._goal_reached()

    PLAN_AHEAD: ClassVar[float] = 70.0  # m: obstacles nearer than this steer the expert

    def _clearance(self, lane: int) -> float:
        """Free road (m) ahead of the ego's centre in ``lane`` up to the next obstacle."""
        ego_s = self.lane_s(self.vehicle)
        ahead = [
            self.lane_s(o) - ego_s
            for o in self.obstacles.values()
            if o.lane_index[2] == lane and self.lane_s(o) - ego_s > -Vehicle.LENGTH
        ]
        return min(ahead, default=np.inf)

    def _room(self, lane: int) -> float:
        """Distance (m, along the road) from the ego to the nearest traffic car in ``lane``."""
        ego_s = self.lane_s(self.vehicle)
        obstacles = list(self.obstacles.values())
        return min(
            (
                abs(self.lane_s(v) - ego_s)
                for v in self.road.vehicles
                if v is not self.vehicle
                and v.lane_index[2] == lane
                and not any(v is o for o in obstacles)
            ),
            default=np.inf,
        )

    def expert_preferred_lane(self) -> int | None:
        """The expert's hint: with an obstacle within ``PLAN_AHEAD`` in its lane, the
        neighbouring lane with more free road (up to twice that; then the one with more room
        to the traffic in it); else MOBIL's choice. (MOBIL alone can settle behind a stopped
        car when both neighbours look no better.)"""
        lane = int(self.vehicle.lane_index[2])
        here = self._clearance(lane)
        if here > self.PLAN_AHEAD:
            return None
        n = int(self.config["lanes_count"])
        best = max(
            (k for k in (lane - 1, lane + 1) if 0 <= k < n),
            key=lambda k: (min(self._clearance(k), 2 * self.PLAN_AHEAD), min(self._room(k), 50)),
            default=lane,
        )
        return best if self._clearance(best) > here else None

    def _extras(self) -> dict[str, Any]:
        return super()._extras() | {
            "obstacles": ",".join(self.obstacles),
            "passed_obstacles": int(self.passed_obstacles()),
        }


# ----------------------------------------------------------------------------- intersection
def _obstacle_setup(setup: str, name: str) -> type[STFObstaclesEnv]:
    """``stf_obstacles`` with ``obstacles`` fixed to one of the third table's setups, as its own
    scenario name: a policy trained on the three setups together (one drawn per episode,
    drivelab.rl.envs) is reported per setup by the evaluator's per-scenario tables."""

    def default_config(cls) -> dict:
        cfg = super(env, cls).default_config()
        cfg["obstacles"] = setup
        return cfg

    env = type(name, (STFObstaclesEnv,), {"default_config": classmethod(default_config)})
    env.__doc__ = f"stf_obstacles with the obstacle vehicles at {setup} (STF-SAC's third table)."
    env.__module__ = __name__
    return env


STFObstaclesACEnv = _obstacle_setup("A,C", "STFObstaclesACEnv")
STFObstaclesACDEnv = _obstacle_setup("A,C,D", "STFObstaclesACDEnv")
STFObstaclesABCDEnv = _obstacle_setup("A,B,C,D", "STFObstaclesABCDEnv")


class ArterialIDMVehicle(JunctionIDMVehicle):
    """The junction's NPC (intersection-v2's IDM parameters, no reversing) that keeps its lane
    and returns to its own cruise speed after yielding (highway-env's RegulatedRoad resets a
    yielding car to the lane's speed limit)."""

    cruise_speed: float = 8.0

    def act(self, action: Any = None) -> None:
        if not getattr(self, "is_yielding", False):
            self.target_speed = self.cruise_speed
        super().act(action)


class STFIntersectionEnv(STFRewardMixin, UrbanScenarioMixin, AbstractEnv):
    """An arterial junction: the vertical main road has ``main_lanes`` lanes per direction, the
    horizontal crossing road ``cross_lanes`` per direction, all ``lane_width`` m wide; every car
    drives straight on (no turns). The ego starts ``ego_start`` m before the junction in a
    northbound main lane (``ego_lane``; None: by seed) and must cross to ``goal_distance`` m
    beyond it. Crossing traffic arrives as a Poisson stream (``crossing_flow`` cars/s per lane),
    main-road traffic too (``main_flow``, both directions), at speeds around ``traffic_speed``.

    Right of way (``priority``): ``"crossing"`` (default) gives the horizontal road priority, as
    if its signal were green: crossing cars never yield to the ego, which must find a gap, and
    main-road NPCs yield to them (:class:`FastRegulatedRoad`, as the suite's intersection).
    ``"main"`` gives the main road priority: crossing NPCs then yield to predicted conflicts
    with the ego and main-road traffic. Success: the goal, without collision."""

    ability = "give_way"
    expert_kind = "search"
    cruise_speed = 10.0
    search_speeds = (0.0, 4.0, 7.0, 10.0)
    NODES: ClassVar[dict[str, tuple[str, str]]] = {
        "north": ("s", "n"),  # the ego's direction (heading -pi/2: up in highway-env's frame)
        "south": ("n2", "s2"),
        "east": ("w", "e"),
        "west": ("e2", "w2"),
    }

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(copy.deepcopy(BASE_CONFIG))
        cfg.update(
            {
                "duration": 18.0,  # s: waiting for a gap in 6 lanes can take ~10 s
                "lane_width": 3.0,  # m
                "main_lanes": 4,  # per direction: 8 on the vertical road
                "cross_lanes": 3,  # per direction: 6 on the horizontal road
                "approach_length": 60.0,  # m of road before the junction (both roads)
                "exit_length": 40.0,  # m of road after it
                "clear_distance": 25.0,  # NPCs leave this far past the junction (m)
                "ego_lane": None,  # northbound main lane, 0 = nearest the centre line
                "ego_start": [15.0, 25.0],  # m before the junction (front of the box)
                "ego_speed": [6.0, 8.5],  # m/s at the start
                "goal_distance": 10.0,  # m past the junction
                "target_speed": 10.0,  # m/s: the reward's speed term
                "speed_limit": 14.0,  # m/s on every lane
                # m/s: mean cruise speed of the traffic; yielding and queueing bring the speed
                # driven to 7.2 m/s on average (the paper's 7.23), measured over expert episodes
                "traffic_speed": 8.0,
                "traffic_speed_std": 1.0,
                "traffic_speed_range": [5.5, 11.0],
                "crossing_flow": 0.12,  # cars/s per crossing lane (both directions)
                "main_flow": 0.05,  # cars/s per main-road lane (both directions)
                "min_gap": 15.0,  # m between car centres at a spawn
                "priority": "crossing",  # "crossing" | "main": which road has right of way
                "roi": [15.0, 10.0],  # [lateral, longitudinal] half-widths (m), ego frame
                **REWARD_CONFIG,
            }
        )
        cfg.pop("infraction_reward", None)  # no rule to break here beyond the collisions
        return cfg

    # --- map ------------------------------------------------------------------------------
    def box(self) -> tuple[float, float]:
        """Half extents (x, y) of the junction box: the main road's and the crossing road's."""
        w = float(self.config["lane_width"])
        return self.config["main_lanes"] * w, self.config["cross_lanes"] * w

    def _make_road(self) -> None:
        c = self.config
        w = float(c["lane_width"])
        bx, by = self.box()
        a, e = float(c["approach_length"]), float(c["exit_length"])
        main_first = c["priority"] == "main"
        if c["priority"] not in ("crossing", "main"):
            raise STFError(f"priority={c['priority']!r}: give 'crossing' or 'main'.")
        net = FastRoadNetwork()
        roads = {  # direction -> (start, end, lateral unit vector pointing right, lanes)
            "north": ((0.0, by + a), (0.0, -by - e), (1.0, 0.0), c["main_lanes"]),
            "south": ((0.0, -by - a), (0.0, by + e), (-1.0, 0.0), c["main_lanes"]),
            "east": ((-bx - a, 0.0), (bx + e, 0.0), (0.0, 1.0), c["cross_lanes"]),
            "west": ((bx + a, 0.0), (-bx - e, 0.0), (0.0, -1.0), c["cross_lanes"]),
        }
        for direction, (start, end, right, lanes) in roads.items():
            main = direction in ("north", "south")
            for k in range(int(lanes)):  # (lane lines run through the box: one lane per lane)
                off = (k + 0.5) * w
                shift = np.array(right) * off
                net.add_lane(
                    *self.NODES[direction],
                    StraightLane(
                        np.array(start) + shift,
                        np.array(end) + shift,
                        width=w,
                        line_types=(
                            LineType.CONTINUOUS_LINE if k == 0 else LineType.STRIPED,
                            LineType.CONTINUOUS_LINE if k == lanes - 1 else LineType.NONE,
                        ),
                        speed_limit=float(c["speed_limit"]),
                        priority=int(main == main_first),
                    ),
                )
        self.road = STFRegulatedRoad(
            network=net,
            np_random=self.np_random,
            record_history=c["show_trajectories"],
            neighbour_vehicles_connected_lanes=False,
        )
        self.road.box = (bx, by)

    def _streams(self) -> list[tuple[LaneIndex, float]]:
        """Every NPC lane (the ego's northbound lanes included) and its arrival rate (cars/s)."""
        c = self.config
        out = []
        for direction, (a, b) in self.NODES.items():
            main = direction in ("north", "south")
            lanes = c["main_lanes"] if main else c["cross_lanes"]
            flow = float(c["main_flow"] if main else c["crossing_flow"])
            out += [((a, b, k), flow) for k in range(int(lanes))]
        return out

    # --- traffic --------------------------------------------------------------------------
    def _npc(self, lane_index: LaneIndex, s: float) -> Vehicle:
        c, rng = self.config, self.np_random
        vmin, vmax = (float(x) for x in c["traffic_speed_range"])
        speed = float(np.clip(rng.normal(c["traffic_speed"], c["traffic_speed_std"]), vmin, vmax))
        lane = self.road.network.get_lane(lane_index)
        v = ArterialIDMVehicle(
            self.road,
            lane.position(s, 0.0),
            lane.heading_at(s),
            speed,
            target_lane_index=lane_index,
            target_speed=speed,
            enable_lane_change=False,
        )
        v.cruise_speed = speed
        self.road.vehicles.append(v)
        return v

    def _lane_s(self, lane_index: LaneIndex) -> list[float]:
        """Longitudinal positions of the vehicles on ``lane_index``."""
        return [
            float(v.lane.local_coordinates(v.position)[0])
            for v in self.road.vehicles
            if v.lane_index == lane_index
        ]

    def _reset(self) -> None:
        c, rng = self.config, self.np_random
        self._make_road()
        net = self.road.network
        bx, by = self.box()
        a = float(c["approach_length"])
        n_main = int(c["main_lanes"])
        lane_id = c["ego_lane"]
        if lane_id is None:
            lane_id = int(rng.integers(n_main))
        if not 0 <= int(lane_id) < n_main:
            raise STFError(f"ego_lane={lane_id}: give 0..{n_main - 1} or None.")
        ego_index = (*self.NODES["north"], int(lane_id))
        ego_lane = net.get_lane(ego_index)
        ego_s = a - float(rng.uniform(*c["ego_start"]))
        ego = self.action_type.vehicle_class(
            self.road,
            ego_lane.position(ego_s, 0.0),
            ego_lane.heading_at(ego_s),
            float(rng.uniform(*c["ego_speed"])),
        )
        # the traffic already under way: a Poisson stream's positions along each lane; none
        # on the yielding road from 12 m before the box to its far side (it would start in a
        # conflict it can no longer resolve)
        for lane_index, flow in self._streams():
            if flow <= 0:
                continue
            lane = net.get_lane(lane_index)
            end = lane.length - float(c["exit_length"]) + float(c["clear_distance"])
            box_len = 2 * (
                by if lane_index[:2] in (self.NODES["north"], self.NODES["south"]) else bx
            )
            yields = lane.priority == 0
            mean_gap = float(c["traffic_speed"]) / flow
            s = float(rng.exponential(mean_gap))
            while s < end:
                clear = lane_index != ego_index or not (ego_s - 15.0 <= s <= ego_s + 12.0)
                beside = lane_index[:2] == ego_index[:2] and abs(s - ego_s) < 7.0
                committed = yields and a - 12.0 <= s <= a + box_len
                if clear and not beside and not committed:
                    self._npc(lane_index, s)
                s += max(float(rng.exponential(mean_gap)), float(c["min_gap"]))
        self.road.vehicles.append(ego)
        self.controlled_vehicles = [ego]
        goal_s = a + 2 * by + float(c["goal_distance"])
        self._start_route([ego_index], goal_s=goal_s)

    def _after_simulate(self) -> None:
        """Clear NPCs ``clear_distance`` m past the junction, then spawn arrivals at the road
        starts (a Poisson stream per lane, only with ``min_gap`` free)."""
        c = self.config
        limit = float(c["exit_length"]) - float(c["clear_distance"])
        self.road.vehicles = [
            v
            for v in self.road.vehicles
            if v is self.vehicle or v.lane.local_coordinates(v.position)[0] < v.lane.length - limit
        ]
        dt = 1.0 / c["policy_frequency"]
        for lane_index, flow in self._streams():
            if flow > 0 and self.np_random.uniform() < flow * dt:
                if all(s >= c["min_gap"] for s in self._lane_s(lane_index)):
                    self._npc(lane_index, 0.0)

    def _stf_success(self) -> bool:
        return bool(self.success())

    def _status_extras(self) -> dict[str, Any]:
        ego = self.vehicle
        _, by = self.box()
        return super()._status_extras() | {
            "in_junction": bool(abs(ego.position[1]) <= by),
            "vehicles": len(self.road.vehicles),
        }

    def make_expert(self) -> Any:
        """The look-ahead search over 3 s (the crossing takes ~2.5 s at cruise speed)."""
        return SearchExpert(horizon=30)
