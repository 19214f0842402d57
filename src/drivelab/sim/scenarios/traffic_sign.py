"""Traffic Sign scenarios: a signalised stop line and a speed-limit zone on a straight road.

highway-env has no traffic signals, so :class:`TrafficLightEnv` adds one. **Design choice:**
the light lives on the road (:class:`SignalRoad`: the stop lines and a clock advanced with the
simulation) and NPCs obey it through their own car-following model
(:class:`SignalIDMVehicle`: while the light is red, the stop line ahead in its lane acts as a
standing IDM leader at the line). Nothing physical is placed on the road, so the ego can never
hit an invisible obstacle; it can drive through red, and that is counted as an infraction
(``status().red_light``). The alternative, a static ``Obstacle`` toggled on the line that only
NPCs see, would need collision masking in highway-env's ``Road.step`` and would also show up
in observations and the BEV as a vehicle.

:class:`SpeedLimitEnv` sets ``lane.speed_limit`` on a zone of the road. NPCs
(:class:`LimitAwareIDMVehicle`) slow down ahead of it as careful drivers do; the ego must too.

Both: success = reach the finish without collision and without infraction (no red light run,
at most ``max_speeding_steps`` steps, i.e. 1 s, above the limit + 1 m/s tolerance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.envs.highway_env import HighwayEnv
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import RoadNetwork

from drivelab.sim.base import Signal
from drivelab.sim.expert_search import LimitAwareIDMExpert
from drivelab.sim.scenarios.fast_road import FastRoad, FastRoadNetwork
from drivelab.sim.scenarios.urban import UrbanScenarioMixin
from drivelab.sim.vehicles import NoReverseIDMVehicle


# ==================================================================== traffic light
@dataclass
class TrafficLight:
    """A stop line ``s`` m along road ``(from, to)`` (all its lanes), cycling green -> red.

    The state is a function of the road clock: ``(clock + offset) mod (green + red)`` below
    ``green`` is green, the rest red; ``offset`` randomises the phase per episode.
    """

    road: tuple[str, str]
    s: float
    green: float
    red: float
    offset: float = 0.0

    @property
    def cycle(self) -> float:
        return self.green + self.red

    def state(self, clock: float) -> str:
        return "green" if (clock + self.offset) % self.cycle < self.green else "red"

    def cycle_index(self, clock: float) -> int:
        """Which cycle ``clock`` falls in (identifies one red phase)."""
        return int(math.floor((clock + self.offset) / self.cycle))


class SignalRoad(FastRoad):
    """A road with traffic lights and a clock (seconds of simulation since reset)."""

    def __init__(self, *args: Any, lights: list[TrafficLight] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.lights = list(lights or [])
        self.clock = 0.0

    def step(self, dt: float) -> None:
        super().step(dt)
        self.clock += dt

    def light_ahead(
        self, vehicle: Any, horizon: float = 120.0
    ) -> tuple[TrafficLight, float] | None:
        """The next light on ``vehicle``'s road and the distance (m) from its front bumper to
        the line, if the line is ahead within ``horizon``."""
        best = None
        for light in self.lights:
            if vehicle.lane_index[:2] != light.road:
                continue
            s = vehicle.lane.local_coordinates(vehicle.position)[0]
            d = light.s - (s + vehicle.LENGTH / 2)
            if 0.0 <= d <= horizon and (best is None or d < best[1]):
                best = (light, d)
        return best


class SignalIDMVehicle(NoReverseIDMVehicle):
    """IDM NPC that stops at a red stop line: while red, the line ahead in its lane is a
    standing leader (IDM interaction term with jam gap ``STOP_GAP`` to the front bumper).

    Dilemma zone: at the first moment a vehicle sees a given red phase, if stopping would
    need more than ``DILEMMA_DECEL`` it drives on through that red (as drivers do at amber);
    the decision is kept for the whole phase. Lane changes are disabled in the scenario.
    """

    STOP_GAP = 1.5  # m, front bumper to line when stopped
    DILEMMA_DECEL = 4.5  # m/s^2

    def acceleration(
        self, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None
    ) -> float:
        acc = super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        if ego_vehicle is not self or not isinstance(self.road, SignalRoad):
            return acc
        ahead = self.road.light_ahead(self)
        if ahead is None:
            return acc
        light, d = ahead
        clock = self.road.clock
        if light.state(clock) != "red":
            return acc
        decisions = self.__dict__.setdefault("_signal_decisions", {})
        key = (light.road, light.s, light.cycle_index(clock))
        if key not in decisions:  # stop, or go on through this red (cannot stop in time)
            v = max(self.speed, 0.0)
            decisions[key] = v * v / (2 * max(d, 1e-2)) > self.DILEMMA_DECEL
        if decisions[key]:
            return acc
        v = max(self.speed, 0.0)
        target = utils.not_zero(getattr(self, "target_speed", 0.0))
        s_star = (
            self.STOP_GAP
            + v * self.TIME_WANTED
            + v * v / (2 * np.sqrt(-self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN))
        )
        acc_stop = self.COMFORT_ACC_MAX * (
            1 - np.power(v / abs(target), self.DELTA) - (s_star / max(d, 1e-2)) ** 2
        )
        return min(acc, acc_stop)


def _straight_road(lanes: int, segments: list[tuple[str, str, float, float]]) -> RoadNetwork:
    """A straight multi-lane road along +x: ``segments`` = (from, to, length, speed limit)."""
    net = RoadNetwork()
    x = 0.0
    w = StraightLane.DEFAULT_WIDTH
    for a, b, length, limit in segments:
        for i in range(lanes):
            lines = [
                LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
                LineType.CONTINUOUS_LINE if i == lanes - 1 else LineType.NONE,
            ]
            net.add_lane(
                a,
                b,
                StraightLane([x, i * w], [x + length, i * w], line_types=lines, speed_limit=limit),
            )
        x += length
    return FastRoadNetwork.from_network(net)


class _TrafficSignBase(UrbanScenarioMixin, HighwayEnv):
    """Shared by the traffic-sign scenarios: a straight road (highway-env's HighwayEnv, with
    its own road and traffic replaced), speed limits enforced, success needs no infraction."""

    ability = "traffic_sign"
    enforces_speed_limit = True

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(
            {
                "lanes_count": 2,
                "max_speeding_steps": 10,  # steps (1 s) above limit + tolerance still allowed
                "neighbour_vehicles_connected_lanes": True,
            }
        )
        return config

    def _infraction_free(self) -> bool:
        return self._red_light == 0 and self._speeding_steps <= self.config["max_speeding_steps"]

    def _reset(self) -> None:
        self._create_road()
        self._create_vehicles()

    def _place_npcs(
        self,
        lane_ids: list[int],
        s_range: tuple[float, float],
        count: int,
        speed_range: tuple[float, float],
        ego_lane: int,
        ego_s: float,
        clear_ahead: bool = False,
    ) -> None:
        """``count`` NPCs at random lanes/positions, >= 12 m apart (and from the ego); with
        ``clear_ahead``, none ahead of the ego in its lane."""
        npc_type = utils.class_from_path(self.config["other_vehicles_type"])
        taken = [(ego_lane, ego_s)]
        for _ in range(count):
            for _try in range(10):
                lane_id = int(lane_ids[int(self.np_random.integers(len(lane_ids)))])
                s = float(self.np_random.uniform(*s_range))
                if clear_ahead and lane_id == ego_lane and s > ego_s:
                    continue
                if all(lane_id != k or abs(s - t) >= 12.0 for k, t in taken):
                    break
            else:
                continue
            taken.append((lane_id, s))
            speed = float(self.np_random.uniform(*speed_range))
            npc = npc_type.make_on_lane(
                self.road, (self._first_road + (lane_id,)), longitudinal=s, speed=speed
            )
            npc.target_speed = speed + float(self.np_random.uniform(0.0, 2.0))
            npc.randomize_behavior()
            self._configure_npc(npc)
            self.road.vehicles.append(npc)

    def _configure_npc(self, npc: Any) -> None:
        """Hook: per-scenario NPC settings."""

    def _make_ego(self, lane_id: int, s: float, speed: float) -> None:
        lane = self.road.network.get_lane(self._first_road + (lane_id,))
        ego = self.action_type.vehicle_class(
            self.road, lane.position(s, 0.0), heading=lane.heading_at(s), speed=speed
        )
        self.road.vehicles.append(ego)
        self.controlled_vehicles = [ego]

    def _after_simulate(self) -> None:
        """Drop NPCs 60 m past the goal (they cannot interact with the ego any more)."""
        goal_x = self.goal_position()[0] + 60.0
        self.road.vehicles = [
            v for v in self.road.vehicles if v in self.controlled_vehicles or v.position[0] < goal_x
        ]


class TrafficLightEnv(_TrafficSignBase):
    """A two-lane road with a traffic light ``light_distance`` m ahead of the ego; finish
    ``finish_distance`` m past the stop line.

    The light cycles ``green_time`` s green / ``red_time`` s red with a random phase; NPCs
    (ahead of and behind the ego, both lanes, no lane changes) stop at red
    (:class:`SignalIDMVehicle`). Crossing the line (ego front bumper) while red increments
    ``status().red_light``; waiting at it is not an infraction. Over seeds 0-99 an ego that
    keeps its speed fails 78% (crashes into the queue 58%, runs the red 20%); one that also
    follows its leader but ignores the light runs the red in 54%.
    """

    expert_kind = "search"
    cruise_speed = 12.0
    search_speeds = (0.0, 4.0, 8.0, 13.0)

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(
            {
                "duration": 25.0,
                "speed_limit": 15.0,  # m/s on the whole road
                "green_time": 6.0,  # s
                "red_time": 6.0,  # s
                "light_phase": None,  # s into the cycle at t = 0 (0 = green starts); None: random
                "light_distance": [50.0, 90.0],  # m, ego start -> stop line, uniform
                "finish_distance": 40.0,  # m past the line
                "vehicles_count": 6,
                "ego_speed": 12.0,
                "other_vehicles_type": f"{__name__}.SignalIDMVehicle",
            }
        )
        return config

    _first_road = ("a", "b")

    def _create_road(self) -> None:
        cfg = self.config
        ego_s = 30.0
        line_s = ego_s + float(self.np_random.uniform(*cfg["light_distance"]))
        length = line_s + cfg["finish_distance"] + 120.0
        net = _straight_road(cfg["lanes_count"], [("a", "b", length, cfg["speed_limit"])])
        cycle = cfg["green_time"] + cfg["red_time"]
        phase = cfg["light_phase"]
        if phase is None:
            phase = float(self.np_random.uniform(0.0, cycle))
        light = TrafficLight(
            ("a", "b"), line_s, cfg["green_time"], cfg["red_time"], offset=float(phase)
        )
        self.road = SignalRoad(
            network=net,
            np_random=self.np_random,
            record_history=cfg["show_trajectories"],
            neighbour_vehicles_connected_lanes=False,
            lights=[light],
        )
        self._light = light
        self._ego_s = ego_s

    def _create_vehicles(self) -> None:
        cfg = self.config
        lanes = list(range(cfg["lanes_count"]))
        ego_lane = int(self.np_random.integers(len(lanes)))
        line_s = self._light.s
        self._make_ego(ego_lane, self._ego_s, cfg["ego_speed"])
        self._place_npcs(
            lanes, (5.0, line_s - 5.0), cfg["vehicles_count"], (11.0, 13.0), ego_lane, self._ego_s
        )
        self._start_route([("a", "b", ego_lane)], goal_s=line_s + cfg["finish_distance"])
        self._front_s = self._ego_front_s()

    def _configure_npc(self, npc: Any) -> None:
        npc.enable_lane_change = False  # orderly queues at the line
        npc.target_speed = min(npc.target_speed, self.config["speed_limit"])

    def _ego_front_s(self) -> float:
        ego = self.vehicle
        lane = self.road.network.get_lane(self._route[0])
        return float(lane.local_coordinates(ego.position)[0] + ego.LENGTH / 2)

    def _check_signals(self) -> None:
        front = self._ego_front_s()
        line = self._light.s
        if self._front_s < line <= front and self._light.state(self.road.clock) == "red":
            self._red_light += 1
            self._new_infractions += 1
        self._front_s = front

    def _next_signal_state(self) -> str | None:
        if self._front_s < self._light.s:
            return self._light.state(self.road.clock)
        return None

    def signals(self) -> list[Signal]:
        """The stop line on every lane of the controlled road, with the light's state."""
        light, net = self._light, self.road.network
        state = light.state(self.road.clock)
        out = []
        for i, lane in enumerate(net.graph[light.road[0]][light.road[1]]):
            xy = lane.position(light.s, 0.0)
            out.append(
                Signal(
                    position=(float(xy[0]), float(xy[1])),
                    heading=float(lane.heading_at(light.s)),
                    state=state,
                    lane_index=(light.road[0], light.road[1], i),
                )
            )
        return out

    def _status_extras(self) -> dict[str, Any]:
        extras = super()._status_extras()
        extras["signal_distance"] = float(self._light.s - self._front_s)
        return extras


# ==================================================================== speed limit
class LimitAwareIDMVehicle(NoReverseIDMVehicle):
    """IDM/MOBIL NPC that anticipates a lower speed limit on the next road segment: its free
    road term aims at ``sqrt(L^2 + 2 b d)``, ``d`` m before a segment limited to ``L``
    (decelerating at ``ANTICIPATION_DECEL``), instead of braking once inside the zone as
    highway-env's IDM does (it only reads the limit of the lane it is on)."""

    ANTICIPATION_DECEL = 2.0  # m/s^2

    def acceleration(
        self, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None
    ) -> float:
        acc = super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        if ego_vehicle is not self or self.lane is None:
            return acc
        _from, _to, _id = self.lane_index
        nxt = self.road.network.graph.get(_to, {})
        if not nxt:
            return acc
        lanes = next(iter(nxt.values()))
        limit = getattr(lanes[min(_id, len(lanes) - 1)], "speed_limit", None)
        if limit is None:
            return acc
        d = self.lane.length - self.lane.local_coordinates(self.position)[0] - self.LENGTH / 2
        cap = math.sqrt(limit**2 + 2 * self.ANTICIPATION_DECEL * max(d, 0.0))
        v = max(self.speed, 0.0)
        return min(acc, self.COMFORT_ACC_MAX * (1 - (v / cap) ** self.DELTA))


class SpeedLimitEnv(_TrafficSignBase):
    """A two-lane road: ``approach_length`` m at ``speed_limit``, then a zone of
    ``zone_length`` m (random range) limited to ``zone_limit`` m/s (random range), then
    ``exit_length`` m at ``speed_limit`` again; finish ``finish_distance`` m into the exit.

    The ego starts at ``ego_speed`` (above the zone limit) with its lane clear ahead, so no
    leader slows it down for the zone. Speeding (speed > limit + 1 m/s, limit =
    ``lane.speed_limit`` at the ego) for more than ``max_speeding_steps`` steps fails the
    episode, so the ego must brake before the zone. NPCs (:class:`LimitAwareIDMVehicle`, in
    the other lane and behind the ego) slow down for it too. Expert:
    :class:`drivelab.sim.expert_search.LimitAwareIDMExpert`.
    """

    expert_kind = "idm"
    cruise_speed = 20.0

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(
            {
                "duration": 30.0,
                "speed_limit": 25.0,  # m/s outside the zone
                "zone_limit": [10.0, 15.0],  # m/s, uniform
                "approach_length": [140.0, 180.0],  # m of road before the zone (ego at 40 m)
                "zone_length": [100.0, 150.0],  # m, uniform
                "exit_length": 200.0,
                "finish_distance": 40.0,  # m past the end of the zone
                "vehicles_count": 6,
                "ego_speed": 20.0,
                "other_vehicles_type": f"{__name__}.LimitAwareIDMVehicle",
            }
        )
        return config

    _first_road = ("a", "b")

    def make_expert(self) -> Any:
        """The scenario's expert (read by drivelab.sim.expert.make_expert)."""
        return LimitAwareIDMExpert(target_speed=self.cruise_speed)

    def _create_road(self) -> None:
        cfg = self.config
        approach = float(self.np_random.uniform(*cfg["approach_length"]))
        zone = float(self.np_random.uniform(*cfg["zone_length"]))
        self._zone_limit = float(np.round(self.np_random.uniform(*cfg["zone_limit"]), 1))
        net = _straight_road(
            cfg["lanes_count"],
            [
                ("a", "b", approach, cfg["speed_limit"]),
                ("b", "c", zone, self._zone_limit),
                ("c", "d", cfg["exit_length"], cfg["speed_limit"]),
            ],
        )
        self.road = FastRoad(
            network=net,
            np_random=self.np_random,
            record_history=cfg["show_trajectories"],
            neighbour_vehicles_connected_lanes=True,
        )

    def _create_vehicles(self) -> None:
        cfg = self.config
        lanes = list(range(cfg["lanes_count"]))
        ego_lane = int(self.np_random.integers(len(lanes)))
        ego_s = 40.0
        self._make_ego(ego_lane, ego_s, cfg["ego_speed"])
        approach = self.road.network.get_lane(("a", "b", 0)).length
        # the ego's lane ahead is kept clear: behind a leader that slows for the zone, plain
        # car-following would respect the limit without reading it (92% success when NPCs
        # could be ahead); NPCs never cut in ahead of the ego (MOBIL's safety criterion
        # rejects a plain Vehicle as new follower, it has no target speed)
        self._place_npcs(
            lanes,
            (0.0, approach - 10.0),
            cfg["vehicles_count"],
            (18.0, 22.0),
            ego_lane,
            ego_s,
            clear_ahead=True,
        )
        route = [("a", "b", ego_lane), ("b", "c", ego_lane), ("c", "d", ego_lane)]
        self._start_route(route, goal_s=cfg["finish_distance"])

    def _configure_npc(self, npc: Any) -> None:
        npc.target_speed = min(npc.target_speed, self.config["speed_limit"])

    def _status_extras(self) -> dict[str, Any]:
        extras = super()._status_extras()
        extras["zone_limit"] = self._zone_limit
        return extras
