"""Experts of the template plugin (entry-point group ``drivelab.experts``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from drivelab.sim.expert_search import route_follow_action


class TemplateFollower:
    """Keeps its route lane at the scenario's cruise speed, braking behind the car ahead as
    IDM does. Deterministic given the env state; holds no reference into the env."""

    def reset(self, env: Any) -> None:
        self.speed = float(env.unwrapped.expert_target_speed())

    def act(self, env: Any) -> np.ndarray:
        return route_follow_action(env, self.speed)
