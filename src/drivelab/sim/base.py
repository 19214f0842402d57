"""The scenario contract: what every drivelab highway-env scenario provides on top of AbstractEnv.

All scenarios run the simulator at 10 Hz with one ContinuousAction ``[acc, steer]`` in
[-1, 1] per step (highway-env maps it to +-5 m/s^2 and +-pi/4 rad). Each defines its
route and goal (for route completion), its time limit and its success condition, and
reports them in ``info["drivelab"]`` (a :class:`ScenarioStatus` as a dict) every step.

Coordinates: highway-env world frame (x east, **y down/right**: lane index grows with y).
The *ego frame* drivelab uses for waypoints is x forward, y LEFT (metres), so a world
offset ``d`` maps to ``(cos h * dx + sin h * dy, sin h * dx - cos h * dy)`` with ``h``
the ego heading in highway-env's convention; see :func:`world_to_ego`.

Routes: :class:`RouteMixin` is the one route bookkeeping every scenario uses (the route's
lanes, its goal, the arc length travelled, what ``route_lanes()`` tells the BEV, recorder and
experts); :func:`plan_route_lanes` plans a route through a road network.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from drivelab.schema import COMMANDS, SIM_HZ  # noqa: F401 - part of this contract

if TYPE_CHECKING:  # highway-env is imported by the scenarios, not by readers of this contract
    from highway_env.road.road import LaneIndex, RoadNetwork

ABILITIES = ("merging", "overtaking", "emergency_brake", "give_way", "traffic_sign")

#: highway-env config every scenario starts from (scenarios update it in default_config)
BASE_CONFIG: dict[str, Any] = {
    "observation": {
        "type": "Kinematics",
        "see_behind": True,
        "vehicles_count": 8,
        "absolute": True,
        "normalize": False,
    },
    "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True, "clip": True},
    "simulation_frequency": SIM_HZ,
    "policy_frequency": SIM_HZ,
    "offroad_terminal": False,
    "screen_width": 128,
    "screen_height": 128,
    "scaling": 2.5,  # pixels per metre in the rendered top-down image
    "centering_position": [0.3, 0.5],
    "show_trajectories": False,
    "render_agent": True,
    "offscreen_rendering": True,
}


@dataclass
class Signal:
    """A stop line with a traffic light (the Traffic Sign scenarios): world position, state."""

    position: tuple[float, float]  # world xy of the stop line centre on the ego's lane
    heading: float  # direction of travel it controls (rad, highway-env convention)
    state: str  # "red" | "green"
    lane_index: tuple[str, str, int] | None = None


@dataclass
class ScenarioStatus:
    """Per-step outcome bookkeeping; ``info["drivelab"] = asdict(status)``.

    Rates and scores are computed from these by drivelab.eval; scenarios only report facts.
    """

    route_completion: float = 0.0  # in [0, 1]: arc length travelled along the route / length
    success: bool = False  # the scenario's own success condition, reached without collision
    crashed: bool = False  # ego collided with a vehicle
    hit_static: bool = False  # ego collided with a static object / layout
    off_road: bool = False  # ego is off the drivable area now
    off_road_steps: int = 0
    red_light: int = 0  # red lights run so far (crossing a red stop line)
    speeding_steps: int = 0  # steps above the speed limit (+ tolerance)
    timed_out: bool = False  # the time limit ran out before success
    blocked_steps: int = 0  # consecutive steps with speed < 0.1 m/s
    speed_limit: float | None = None  # m/s at the ego's position, None if none applies
    signal_state: str | None = None  # state of the next signal on the route, None if none
    extras: dict[str, Any] = field(default_factory=dict)

    def as_info(self) -> dict[str, Any]:
        return asdict(self)


class ScenarioMixin(ABC):
    """Mixed into highway-env env subclasses: the methods drivelab's expert, recorder and
    evaluator rely on. Subclasses set the class attributes and implement the methods."""

    #: which of :data:`ABILITIES` this scenario tests
    ability: ClassVar[str]
    #: "idm" (IDM/MOBIL suffices) or "search" (look-ahead over env copies)
    expert_kind: ClassVar[str]

    @abstractmethod
    def route_length(self) -> float:
        """Length (m) of the route from the ego's start to the goal."""

    @abstractmethod
    def route_progress(self) -> float:
        """Arc length (m) travelled along the route by the ego so far (monotone, >= 0)."""

    @abstractmethod
    def command(self) -> int:
        """Index in :data:`COMMANDS` of the next manoeuvre on the route (left/straight/right)."""

    @abstractmethod
    def goal_position(self) -> np.ndarray:
        """World xy of the goal (end of route)."""

    def signals(self) -> list[Signal]:
        """Traffic lights on the map (empty for scenarios without)."""
        return []

    @abstractmethod
    def status(self) -> ScenarioStatus:
        """The current :class:`ScenarioStatus` (also in ``info["drivelab"]``)."""


class RouteMixin(ScenarioMixin):
    """The ego's route and the progress along it, for any highway-env scenario.

    A route is a list of consecutive lane indices. Arc length ``s`` runs along it from the
    start of its first lane (lane ``k`` covers ``[offsets[k], offsets[k] + length_k]``); the
    goal is one arc length on it, the ego's start another, and ``route_progress()`` is the
    arc length gained since the start: monotone, clipped to ``[0, route_length()]``.

    A scenario calls :meth:`_set_route` at the end of its reset, then :meth:`_start_progress`
    with the ego's arc length, and every step :meth:`_advance_progress` with the ego's arc
    length now (``None`` when this step earns no progress, e.g. off the road). Where the ego
    is on the route is the scenario family's choice: :meth:`_arc_on_road` (the lane it is
    on, for multi-lane roads) or :func:`locate_on_route` (the nearest lane ahead, for
    junctions). ``route_lanes()`` is the route unless a scenario widens it (the ramp merge
    adds the lane it merges into): the BEV draws it, the recorder measures the heading
    against it, the experts follow it.
    """

    _route: list[LaneIndex]
    _route_offsets: np.ndarray  # arc length at the start of each route lane
    _route_lengths: list[float]
    _goal_arc: float
    _goal_index: int  # the route lane the goal is on, and where on it
    _goal_local: float
    _route_start: float
    _progress: float
    _progress_delta: float  # progress gained by the last step

    def _set_route(
        self, route: list[LaneIndex], goal_arc: float | None = None, goal_s: float | None = None
    ) -> None:
        """The route's lanes and its goal: at arc length ``goal_arc``, or ``goal_s`` m along
        the last lane (its end when neither is given)."""
        net = self.road.network
        self._route = [tuple(li) for li in route]
        self._route_lengths = [float(net.get_lane(li).length) for li in self._route]
        self._route_offsets = np.concatenate([[0.0], np.cumsum(self._route_lengths[:-1])])
        if goal_arc is not None:
            self._goal_arc = float(goal_arc)
            k = int(np.searchsorted(self._route_offsets, self._goal_arc, side="right") - 1)
            self._goal_index, self._goal_local = k, self._goal_arc - self._route_offsets[k]
        else:
            last = len(self._route) - 1
            local = self._route_lengths[-1] if goal_s is None else float(goal_s)
            self._goal_index, self._goal_local = last, local
            self._goal_arc = self._route_offsets[last] + local

    def _start_progress(self, start_arc: float) -> None:
        """The ego starts at arc length ``start_arc``; no progress yet."""
        self._route_start = float(start_arc)
        self._progress = 0.0
        self._progress_delta = 0.0

    def _advance_progress(self, arc: float | None) -> None:
        """The ego is at arc length ``arc`` now (``None``: no progress this step)."""
        self._progress_delta = 0.0
        if arc is None:
            return
        progress = min(max(arc - self._route_start, 0.0), self.route_length())
        self._progress_delta = max(progress - self._progress, 0.0)
        self._progress = max(self._progress, progress)

    def _arc(self, index: int, s: float) -> float:
        """Arc length of ``s`` m along route lane ``index`` (clipped to the lane)."""
        return float(self._route_offsets[index] + np.clip(s, 0.0, self._route_lengths[index]))

    def _arc_on_road(self, position: np.ndarray, lane_index: LaneIndex | None = None) -> float:
        """Arc length of ``position``: on a route road, the local coordinate on the (parallel)
        lane ``lane_index`` it is on; elsewhere, on the closest route lane."""
        net = self.road.network
        for k, li in enumerate(self._route):
            if lane_index is not None and lane_index[:2] == li[:2]:
                return float(
                    self._route_offsets[k] + net.get_lane(lane_index).local_coordinates(position)[0]
                )
        dists = [net.get_lane(li).distance(position) for li in self._route]
        k = int(np.argmin(dists))
        lane = net.get_lane(self._route[k])
        s = np.clip(lane.local_coordinates(position)[0], 0.0, lane.length)
        return float(self._route_offsets[k] + s)

    # --- ScenarioMixin ---------------------------------------------------------------
    def route_lanes(self) -> list[LaneIndex]:
        """The route's lanes, ids resolved (read by the BEV, the recorder and the experts)."""
        return list(self._route)

    def route_length(self) -> float:
        return float(self._goal_arc - self._route_start)

    def route_progress(self) -> float:
        return float(self._progress)

    def goal_position(self) -> np.ndarray:
        lane = self.road.network.get_lane(self._route[self._goal_index])
        return np.asarray(lane.position(self._goal_local, 0.0), dtype=np.float64)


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


def locate_on_route(
    network: RoadNetwork,
    route: list[LaneIndex],
    position: np.ndarray,
    start: int = 0,
    lookahead: int = 2,
) -> tuple[int, float]:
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


def world_to_ego(points: np.ndarray, ego_xy: np.ndarray, ego_heading: float) -> np.ndarray:
    """World xy ``[..., 2]`` -> ego frame (x forward, y left) of the pose ``(ego_xy, heading)``."""
    d = np.asarray(points, dtype=np.float64) - np.asarray(ego_xy, dtype=np.float64)
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    x = c * d[..., 0] + s * d[..., 1]
    y_right = -s * d[..., 0] + c * d[..., 1]
    return np.stack([x, -y_right], axis=-1)
