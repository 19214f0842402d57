"""highway-env's ``highway-fast-v0`` (:class:`highway_env.envs.highway_env.HighwayEnvFast`)
under drivelab's scenario contract (:mod:`drivelab.sim.base`), with as little code as that
takes: the road, the traffic and the dynamics are highway-env's own.

What is highway-env's (``HighwayEnvFast``, highway-env 1.12.1): a straight 3-lane road of
10 km (``RoadNetwork.straight_road_network``), the ego placed by ``Vehicle.create_random``
at 25 m/s (``ego_spacing`` 1.5), 20 ``IDMVehicle`` NPCs with randomised behaviour
(``vehicles_density`` 1) that check no collision among themselves, a 30 s ``duration``, the
kinematic bicycle the ContinuousAction ego drives. All come from the env's seeded RNG, so
``reset(seed=s)`` fixes the episode.

What drivelab's contract changes (:data:`drivelab.sim.base.BASE_CONFIG`, the keys no
scenario may override): the simulator and the policy run at 10 Hz (highway-fast-v0: 5 Hz
simulation, 1 Hz policy), the action is ContinuousAction ``[acc, steer]`` in [-1, 1]
(highway-fast-v0: DiscreteMetaAction) and ``step`` returns drivelab's Kinematics array (8
vehicles, world frame, unnormalised; highway-fast-v0: 5 vehicles, relative, normalised). An
RL policy reads its own state from the simulator (:mod:`drivelab.rl.observation`) anyway.

Route, goal and success (documented choice): the route is the lane the ego starts in
(progress counts on any lane of the road: parallel lanes share the arc length), the goal
``finish_distance`` m down the road from the ego's start. **Success is reaching that finish
line without a collision before the 30 s are up** (:class:`~drivelab.sim.scenarios.highway.
HighwayScenarioMixin`'s rule, as every straight-road scenario of the suite), not "surviving
30 s": it makes route completion and the Driving Score mean the same here as in the suite
(success is RC = 1; an ego that survives but dawdles times out with its RC), and it pays
an RL policy for progress, not for time spent. 500 m is 25 s at 20 m/s, the pace this
traffic settles to (its cars start at 23-25 m/s and bunch up; drivelab's IDM/MOBIL expert
ends its episodes at 20-24 m/s and finishes in 21-25 s, seeds 0-19), so keeping up with the
traffic gets there with 5 s to spare and an ego stuck behind a slower car may not. (600 m,
30 s at 20 m/s, left the expert 0.1 s of margin on seed 2.)

Reward (``env.step``, what ``drivelab.rl`` optimises by default): the mixin's, route progress
(1 over the whole route) and -1 on a collision; highway-env's own speed / right-lane reward
is not used (it is per step, so with a finish line an earlier finish would earn less).
Termination: a collision or success; truncation at ``duration``. ``info["drivelab"]`` holds
the :class:`~drivelab.sim.base.ScenarioStatus` facts every step.
"""

from __future__ import annotations

import copy
from typing import ClassVar

from highway_env.envs.highway_env import HighwayEnvFast

from drivelab.schema import COMMANDS
from drivelab.sim.base import BASE_CONFIG
from drivelab.sim.scenarios.highway import HighwayScenarioMixin

STRAIGHT = COMMANDS.index("straight")


class HighwayFastEnv(HighwayScenarioMixin, HighwayEnvFast):
    """``highway-fast-v0``'s world with drivelab's route, goal and facts (module docstring)."""

    ability: ClassVar[str] = "overtaking"
    expert_kind: ClassVar[str] = "idm"  # when made outside the suite (the spec says the same)
    #: the stock highway-env id this scenario wraps (``python -m bench.sac --env highway_fast``
    #: trains stable-baselines3 on it)
    STOCK_ENV_ID: ClassVar[str] = "highway-fast-v0"

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()  # highway-fast-v0's, then drivelab's fixed keys
        cfg.update(copy.deepcopy(BASE_CONFIG))
        cfg["finish_distance"] = 500.0  # m of road from the ego's start to the goal
        return cfg

    def _reset(self) -> None:
        super()._reset()  # HighwayEnv._reset: highway-env's road and traffic
        ego = self.vehicle
        start = ego.lane.local_coordinates(ego.position)[0]
        self._start_tracking([ego.lane_index], start + float(self.config["finish_distance"]))

    def command(self) -> int:
        """Always straight: the road has no turn and the ego no lane it must be in."""
        return STRAIGHT
