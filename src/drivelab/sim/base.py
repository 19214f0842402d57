"""The scenario contract: what every drivelab highway-env scenario provides on top of AbstractEnv.

All scenarios run the simulator at 10 Hz with one ContinuousAction ``[acc, steer]`` in
[-1, 1] per step (highway-env maps it to +-5 m/s^2 and +-pi/4 rad). Each defines its
route and goal (for route completion), its time limit and its success condition, and
reports them in ``info["drivelab"]`` (a :class:`ScenarioStatus` as a dict) every step.

Coordinates: highway-env world frame (x east, **y down/right**: lane index grows with y).
The *ego frame* drivelab uses for waypoints is x forward, y LEFT (metres), so a world
offset ``d`` maps to ``(cos h * dx + sin h * dy, sin h * dx - cos h * dy)`` with ``h``
the ego heading in highway-env's convention; see :func:`world_to_ego`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from drivelab.data.schema import COMMANDS, SIM_HZ  # noqa: F401 - part of this contract

ABILITIES = ("merging", "overtaking", "emergency_brake", "give_way", "traffic_sign")

#: highway-env config every scenario starts from (scenarios update it in default_config)
BASE_CONFIG: dict[str, Any] = {
    "observation": {"type": "Kinematics", "see_behind": True, "vehicles_count": 8,
                    "absolute": True, "normalize": False},
    "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True,
               "clip": True},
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


def world_to_ego(points: np.ndarray, ego_xy: np.ndarray, ego_heading: float) -> np.ndarray:
    """World xy ``[..., 2]`` -> ego frame (x forward, y left) of the pose ``(ego_xy, heading)``."""
    d = np.asarray(points, dtype=np.float64) - np.asarray(ego_xy, dtype=np.float64)
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    x = c * d[..., 0] + s * d[..., 1]
    y_right = -s * d[..., 0] + c * d[..., 1]
    return np.stack([x, -y_right], axis=-1)
