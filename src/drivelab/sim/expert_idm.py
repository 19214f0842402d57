"""IDM/MOBIL expert for the ContinuousAction ego, and the ramp-merge look-ahead search.

The ego stays the plain kinematic ``Vehicle`` that ContinuousAction drives (it is never
swapped). Every policy step a shadow :class:`PinnedIDMVehicle` is built at the ego's state
and its IDM, MOBIL and lane-following methods give ``[acceleration, steering]``, which are
normalised by ContinuousAction's ranges (+-5 m/s^2, +-pi/4 rad). Scenarios steer the expert
through optional methods on the env (all hints, none required):

- ``expert_target_speed() -> float``: cruise speed (default 25 m/s, capped by the lane limit);
- ``expert_preferred_lane() -> int | None``: lane id on the ego's current road to drive to
  (the expert only changes lane towards it, when safe); ``None`` lets MOBIL choose freely;
- ``expert_route() -> list[LaneIndex]``: lanes to take at lane ends (default: the geometric
  successor).
"""

from __future__ import annotations

import copy
import time
import weakref
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.envs.common.action import ContinuousAction
from highway_env.road.lane import AbstractLane
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, RoadObject

ACC_SCALE = float(ContinuousAction.ACCELERATION_RANGE[1])  # m/s^2 for a normalised action of 1
STEER_SCALE = float(ContinuousAction.STEERING_RANGE[1])  # rad for a normalised action of 1


class PinnedIDMVehicle(IDMVehicle):
    """IDMVehicle whose parameters live on this class, so intersection-v0's edits of
    ``IDMVehicle``'s class attributes (notes pitfall 1) cannot change drivelab traffic."""

    ACC_MAX = 6.0
    COMFORT_ACC_MAX = 3.0
    COMFORT_ACC_MIN = -5.0
    DISTANCE_WANTED = 5.0 + Vehicle.LENGTH
    TIME_WANTED = 1.5
    DELTA = 4.0
    POLITENESS = 0.0
    LANE_CHANGE_MIN_ACC_GAIN = 0.2
    LANE_CHANGE_MAX_BRAKING_IMPOSED = 2.0
    LANE_CHANGE_DELAY = 1.0


# --- geometric neighbour search ------------------------------------------------------------
# highway-env's ``Road.neighbour_vehicles`` with connected lanes pairs lanes by id across a
# junction, so on the merge map the ramp's successor is main lane 0 and the ramp ego "sees"
# main-road cars as leaders. The expert pairs lanes by geometry (end meets start) instead.

_CHAINS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def lane_chain(network: RoadNetwork, lane_index: LaneIndex) -> list[tuple[AbstractLane, float]]:
    """The lane with its geometrically continuous predecessors and successors, each with the
    offset that maps its longitudinal coordinate into the lane's own."""
    cache = _CHAINS.setdefault(network, {})
    if lane_index in cache:
        return cache[lane_index]
    _from, _to, _ = lane_index
    lane = network.get_lane(lane_index)
    start, end = lane.position(0, 0), lane.position(lane.length, 0)
    chain = [(lane, 0.0)]
    for nxt in network.graph.get(_to, {}).values():
        chain += [(n, lane.length) for n in nxt if np.linalg.norm(n.position(0, 0) - end) < 1.0]
    for tos in network.graph.values():
        for prev in tos.get(_from, []):
            if np.linalg.norm(prev.position(prev.length, 0) - start) < 1.0:
                chain.append((prev, -prev.length))
    cache[lane_index] = chain
    return chain


def neighbours(road: Road, vehicle: RoadObject, lane_index: LaneIndex,
               exclude: tuple = ()) -> tuple[RoadObject | None, float, RoadObject | None, float]:
    """Nearest object ahead and behind ``vehicle`` on ``lane_index`` (vehicle projected onto it):
    ``(front, centre distance ahead, rear, centre distance behind)``; distances inf if none."""
    chain = lane_chain(road.network, lane_index)
    s = chain[0][0].local_coordinates(vehicle.position)[0]
    front = rear = None
    d_front = d_rear = np.inf
    for v in road.vehicles + road.objects:
        if v is vehicle or isinstance(v, Landmark) or any(v is e for e in exclude):
            continue
        for lane, offset in chain:
            s_v, r_v = lane.local_coordinates(v.position)
            if not lane.on_lane(v.position, s_v, r_v, margin=1):
                continue
            d = s_v + offset - s
            if 0 <= d < d_front:
                front, d_front = v, d
            elif -d_rear < d < 0:
                rear, d_rear = v, -d
            break
    return front, d_front, rear, d_rear


def _swap(road: Road, old: Vehicle, new: Vehicle) -> int | None:
    """Replace ``old`` by ``new`` in ``road.vehicles`` (by identity); return the index."""
    for i, v in enumerate(road.vehicles):
        if v is old:
            road.vehicles[i] = new
            return i
    return None


class IDMExpert:
    """IDM longitudinal control, MOBIL-style lane choice and lane-following steering for the
    ContinuousAction ego. Deterministic given the env state (and its own lane/timer state)."""

    SAFE_GAP = Vehicle.LENGTH + 3.0  # min centre distance to the new leader/follower (m)
    BRAKE_IMPOSED = 2.0  # max braking a lane change may impose on the new follower (m/s^2)
    BRAKE_SELF = 2.5  # max braking the ego accepts behind its new leader (m/s^2)
    ABORT_BRAKE = 4.5  # an ongoing change is aborted only if it would impose more than this
    WAIT_GAP = 10.0  # bumper gap kept behind a blocker while waiting to change lane (m)
    SQUEEZE_GAP = 1.5  # bumper gap tolerated to the old leader while changing lane (m)
    CUT_IN_RANGE = 80.0  # look-ahead for vehicles steering into the ego's lane (m)
    SETTLED = 0.6  # |lateral offset| (m) under which the ego counts as in its target lane

    def __init__(self, target_speed: float | None = None, lane_changes: bool = True) -> None:
        self.default_speed = target_speed
        self.default_lane_changes = lane_changes
        self.lane_changes = lane_changes
        self.target_lane_index: LaneIndex | None = None
        self.forced_speed: float | None = None
        self.timer = 0.0
        self.route: list[LaneIndex] | None = None
        self._dt = 0.1

    # --- public interface --------------------------------------------------------------
    def reset(self, env: Any) -> None:
        u = env.unwrapped
        self._dt = 1.0 / u.config["policy_frequency"]
        self.target_lane_index = u.vehicle.lane_index
        self.timer = 0.0
        self.forced_speed = None
        self.lane_changes = self.default_lane_changes
        route = u.expert_route() if hasattr(u, "expert_route") else None
        self.route = list(route) if route else None

    def force(self, lane_index: LaneIndex | None = None, speed: float | None = None) -> None:
        """Fix the option the search rolls out: drive to ``lane_index`` (no lane decisions of
        its own) with cruise speed ``speed``; ``None`` keeps the current target lane."""
        if lane_index is not None:
            self.target_lane_index = lane_index
        self.lane_changes = False
        self.forced_speed = speed

    def act(self, env: Any) -> np.ndarray:
        u = env.unwrapped
        if self.target_lane_index is None:
            self.reset(env)
        ego, road = u.vehicle, u.road
        shadow = PinnedIDMVehicle(road, ego.position, ego.heading, ego.speed,
                                  target_lane_index=self.target_lane_index,
                                  target_speed=self._target_speed(u), route=self.route)
        shadow.timer = self.timer
        # The shadow stands in for the ego while deciding, so highway-env's neighbour
        # queries (MOBIL) see the other vehicles around it and not the ego itself.
        slot = _swap(road, ego, shadow)
        try:
            shadow.follow_road()
            self._decide_lane(u, shadow)
            steering = shadow.steering_control(shadow.target_lane_index)
            acceleration = self._acceleration(u, shadow, ego)
        finally:
            if slot is not None:
                road.vehicles[slot] = ego
        self.target_lane_index = shadow.target_lane_index
        self.timer = shadow.timer + self._dt
        acceleration = max(acceleration, -max(ego.speed, 0.0) / self._dt)  # stop, never reverse
        return np.array([np.clip(acceleration / ACC_SCALE, -1, 1),
                         np.clip(steering / STEER_SCALE, -1, 1)], dtype=np.float32)

    # --- longitudinal --------------------------------------------------------------------
    def _target_speed(self, u: Any) -> float:
        if self.forced_speed is not None:
            return self.forced_speed
        if hasattr(u, "expert_target_speed"):
            return float(u.expert_target_speed())
        return self.default_speed or 25.0

    @staticmethod
    def idm(vehicle: IDMVehicle, front: RoadObject | None, distance: float,
            jam: float | None = None, rear: Vehicle | None = None) -> float:
        """IDM acceleration of ``vehicle`` behind ``front`` at centre ``distance`` (highway-env's
        formula and parameters; ``jam`` overrides the standstill distance). With ``rear`` it is
        the acceleration of ``rear`` following ``vehicle`` instead."""
        me, leader = (rear, vehicle) if rear is not None else (vehicle, front)
        # free-road term (target speed, lane limit); a vehicle without a target speed (a
        # scripted or constant-speed one) is taken to keep its speed
        acc = vehicle.acceleration(me, None) if hasattr(me, "target_speed") else 0.0
        if leader is not None and np.isfinite(distance):
            gap = vehicle.desired_gap(me, leader)
            if jam is not None:
                gap += jam - vehicle.DISTANCE_WANTED
            acc -= vehicle.COMFORT_ACC_MAX * (max(gap, 0.0) / utils.not_zero(distance)) ** 2
        return float(acc)

    def _acceleration(self, u: Any, sh: PinnedIDMVehicle, ego: Vehicle) -> float:
        road = u.road
        changing = self._changing(road, sh)
        wants_change = self._preferred_lane(u, sh) not in (None, sh.lane_index[2])
        jam = None
        if changing:
            jam = Vehicle.LENGTH + self.SQUEEZE_GAP
        elif wants_change:
            jam = Vehicle.LENGTH + self.WAIT_GAP
        front, d, _, _ = neighbours(road, sh, sh.lane_index, exclude=(ego,))
        acc = self.idm(sh, front, d, jam=jam)
        if changing:
            front, d, _, _ = neighbours(road, sh, sh.target_lane_index, exclude=(ego,))
            acc = min(acc, self.idm(sh, front, d))
        for v in road.vehicles:
            if v is not ego and v is not sh:
                d = self._cut_in_distance(road, sh, v)
                if d is not None:
                    acc = min(acc, self.idm(sh, v, d))
        return acc

    def _cut_in_distance(self, road: Road, sh: PinnedIDMVehicle, v: Vehicle) -> float | None:
        """Centre distance to ``v`` if it is ahead in a neighbouring lane steering into the
        ego's lane (its privileged target lane), else None."""
        target = getattr(v, "target_lane_index", None)
        if target is None or target == v.lane_index or v.crashed:
            return None
        lane = sh.lane
        s_e = lane.local_coordinates(sh.position)[0]
        s_v, r_v = lane.local_coordinates(v.position)
        d = s_v - s_e
        if not (0.0 < d < self.CUT_IN_RANGE) or abs(r_v) > 1.6 * lane.width_at(s_v):
            return None
        target_lane = road.network.get_lane(target)
        s_t = target_lane.local_coordinates(v.position)[0]
        r_t = lane.local_coordinates(target_lane.position(s_t, 0))[1]
        return d if abs(r_t) < lane.width_at(s_v) / 2 else None

    # --- lateral -----------------------------------------------------------------------
    def _changing(self, road: Road, sh: PinnedIDMVehicle) -> bool:
        lane = road.network.get_lane(sh.target_lane_index)
        return abs(lane.local_coordinates(sh.position)[1]) > self.SETTLED

    @staticmethod
    def _preferred_lane(u: Any, sh: PinnedIDMVehicle) -> int | None:
        if not hasattr(u, "expert_preferred_lane"):
            return None
        pref = u.expert_preferred_lane()
        n = len(u.road.network.graph[sh.lane_index[0]][sh.lane_index[1]])
        return pref if pref is not None and 0 <= pref < n else None

    def _safe(self, road: Road, sh: PinnedIDMVehicle, lane_index: LaneIndex,
              brake_imposed: float, min_gap: float) -> bool:
        """Would ``sh`` in ``lane_index`` keep its gaps and impose/suffer only mild braking?"""
        front, d_front, rear, d_rear = neighbours(road, sh, lane_index)
        if d_front < min_gap or d_rear < min_gap:
            return False
        if isinstance(rear, Vehicle) and self.idm(sh, None, d_rear, rear=rear) < -brake_imposed:
            return False
        return front is None or self.idm(sh, front, d_front) >= -self.BRAKE_SELF

    def _decide_lane(self, u: Any, sh: PinnedIDMVehicle) -> None:
        road = u.road
        if not self.lane_changes:
            return
        if self._changing(road, sh):
            # Abort an ongoing change only if it became clearly dangerous (a late abort is a
            # manoeuvre too): back to the lane the ego is still mostly in.
            if sh.lane_index != sh.target_lane_index and not self._safe(
                    road, sh, sh.target_lane_index, self.ABORT_BRAKE, Vehicle.LENGTH + 1.0):
                sh.target_lane_index = sh.lane_index
            return
        if not utils.do_every(sh.LANE_CHANGE_DELAY, sh.timer):
            return
        sh.timer = 0.0
        pref = self._preferred_lane(u, sh)
        _from, _to, _id = sh.lane_index
        if pref is not None:
            if pref != _id:
                cand = (_from, _to, _id + int(np.sign(pref - _id)))
                lane = road.network.get_lane(cand)
                if lane.is_reachable_from(sh.position) and self._safe(
                        road, sh, cand, self.BRAKE_IMPOSED, self.SAFE_GAP):
                    sh.target_lane_index = cand
            return
        for cand in road.network.side_lanes(sh.lane_index):
            lane = road.network.get_lane(cand)
            if (lane.is_reachable_from(sh.position) and abs(sh.speed) > 1
                    and self._safe(road, sh, cand, self.BRAKE_IMPOSED, self.SAFE_GAP)
                    and sh.mobil(cand)):
                sh.target_lane_index = cand


# --- look-ahead search for the ramp merge --------------------------------------------------

def advance(u: Any, action: np.ndarray) -> None:
    """One policy step of an (unwrapped) env copy without observation or rendering."""
    u.time += 1.0 / u.config["policy_frequency"]
    u._simulate(action)


def fork(u: Any) -> Any:
    """Deep copy of an unwrapped env (RNG included, so the future is predicted exactly) that
    shares the immutable road network and the viewer, which makes the copy cheap."""
    memo = {id(u.road.network): u.road.network}
    if u.viewer is not None:
        memo[id(u.viewer)] = u.viewer
    return copy.deepcopy(u, memo)


class RampMergeSearchExpert:
    """Ramp-merge planner: every ``REPLAN_S`` it rolls out each (target lane, cruise speed)
    option with the IDM controller on env copies for ``HORIZON_S`` and keeps the best by
    crash << merge risk < progress. Once merged it hands over to :class:`IDMExpert`.

    Needs the RampMerge env's ``merge_lane()``, ``merged()``, ``ramp_end_x()`` and
    ``on_ramp()`` (see :class:`drivelab.sim.scenarios.merging.RampMergeEnv`)."""

    SPEEDS = (6.0, 12.0, 18.0, 24.0, 30.0)  # candidate cruise speeds (m/s)
    HORIZON_S = 3.0
    REPLAN_S = 0.5
    CRASH = -1000.0
    MERGE_BONUS = 40.0
    PRUNE_RADIUS = 100.0  # m

    def __init__(self) -> None:
        self.controller = IDMExpert()
        self.option: tuple[LaneIndex | None, float] | None = None
        self._steps = 0
        self._replan = 5
        self._horizon = 30

    def reset(self, env: Any) -> None:
        u = env.unwrapped
        hz = u.config["policy_frequency"]
        self._replan = max(1, round(self.REPLAN_S * hz))
        self._horizon = max(1, round(self.HORIZON_S * hz))
        self.controller = IDMExpert()
        self.controller.reset(env)
        self.option = None
        self._steps = 0

    def act(self, env: Any) -> np.ndarray:
        u = env.unwrapped
        if self.option is None and self._steps == 0 and self.controller.target_lane_index is None:
            self.reset(env)
        if u.merged():
            self.controller.lane_changes = True
            self.controller.forced_speed = None
            return self.controller.act(env)
        if self._steps % self._replan == 0 or self.option is None:
            self.option = self._plan(u)
        self._steps += 1
        lane, speed = self.option
        if lane is not None and self.controller.target_lane_index != lane and u.on_ramp():
            self.controller.force(lane, speed)
        else:
            self.controller.force(None, speed)
        return self.controller.act(env)

    def _options(self, u: Any) -> list[tuple[LaneIndex | None, float]]:
        """Keep the ramp lane (None) or merge, each at every cruise speed; merging is an
        option only where the ramp runs beside the main road, and is not undone once begun."""
        merge_lane = u.merge_lane()
        if merge_lane is None:
            lanes: list[LaneIndex | None] = [None]
        elif self.controller.target_lane_index == merge_lane:
            lanes = [merge_lane]
        else:
            lanes = [None, merge_lane]
        return [(lane, speed) for lane in lanes for speed in self.SPEEDS]

    def _plan(self, u: Any) -> tuple[LaneIndex | None, float]:
        best, best_score = None, -np.inf
        for option in self._options(u):
            score = self._rollout(u, option)
            if option == self.option:
                score += 0.5  # hysteresis against dithering between equal options
            if score > best_score:
                best, best_score = option, score
        return best

    def _rollout(self, u: Any, option: tuple[LaneIndex | None, float]) -> float:
        sim = fork(u)
        # Cars this far away cannot interact with the ego within the horizon; dropping them
        # from the copy saves simulation work without changing what happens near the ego.
        ego_xy = sim.vehicle.position
        sim.road.vehicles = [v for v in sim.road.vehicles if v is sim.vehicle
                             or np.linalg.norm(v.position - ego_xy) < self.PRUNE_RADIUS]
        ctrl = copy.deepcopy(self.controller)
        lane, speed = option
        ctrl.force(lane, speed)
        start = sim.route_progress()
        for k in range(self._horizon):
            advance(sim, ctrl.act(sim))
            if sim.vehicle.crashed:
                return self.CRASH + 10.0 * k / self._horizon
        ego = sim.vehicle
        score = sim.route_progress() - start
        if sim.merged():
            score += self.MERGE_BONUS
            _, _, rear, d_rear = neighbours(sim.road, ego, ego.lane_index)
            if isinstance(rear, IDMVehicle):  # braking the ego still imposes on its follower
                probe = PinnedIDMVehicle(sim.road, ego.position, ego.heading, ego.speed)
                a_rear = IDMExpert.idm(probe, None, d_rear, rear=rear)
                score -= 20.0 * max(0.0, -a_rear - 3.0)
        else:
            # Still on the ramp: can it still stop before the ramp's end at comfortable decel?
            room = u.ramp_end_x() - ego.position[0] - Vehicle.LENGTH
            if room < ego.speed ** 2 / (2 * 4.0):
                score -= 200.0
        return score


# --- measurement -----------------------------------------------------------------------

def _zero_policy(env: Any) -> np.ndarray:
    return np.zeros(2, dtype=np.float32)


def measure(names: list[str] | None = None, seeds: range = range(100),
            policy: str = "expert") -> dict[str, dict[str, float]]:
    """Success/crash/timeout rates of the expert (``policy="expert"``) or a zero action
    (``"zero"``) over ``seeds`` per scenario, with wall time per episode; prints a table."""
    import gymnasium as gym

    from drivelab.sim.expert import make_expert
    from drivelab.sim.suite import SCENARIOS, register_envs

    register_envs()
    names = names or ["ramp_merge", "main_road_merge", "overtake", "hard_brake", "cut_in"]
    table = {}
    for name in names:
        env = gym.make(SCENARIOS[name].env_id)
        counts = {"success": 0, "crashed": 0, "hit_static": 0, "timed_out": 0, "off_road": 0}
        t0 = time.perf_counter()
        for seed in seeds:
            env.reset(seed=seed)
            expert = make_expert(env) if policy == "expert" else None
            if expert is not None:
                expert.reset(env)
            done = False
            while not done:
                action = expert.act(env) if expert is not None else _zero_policy(env)
                _, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            st = info["drivelab"]
            for key in ("success", "crashed", "hit_static", "timed_out"):
                counts[key] += int(st[key])
            counts["off_road"] += int(st["off_road_steps"] > 0)
        wall = (time.perf_counter() - t0) / len(seeds)
        env.close()
        table[name] = {k: c / len(seeds) for k, c in counts.items()} | {"wall_s": wall}
        row = table[name]
        print(f"{name:16s} {policy:6s} success {row['success']:.2f} crash {row['crashed']:.2f} "
              f"static {row['hit_static']:.2f} timeout {row['timed_out']:.2f} "
              f"offroad {row['off_road']:.2f}  {wall:.2f} s/episode", flush=True)
    return table
