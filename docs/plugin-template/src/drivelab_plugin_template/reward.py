"""Rewards of the template plugin (entry-point group ``drivelab.rewards``:
``env.reward.kind=template_progress`` in ``python -m drivelab.rl``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


class TemplateProgressReward:
    """Route progress per policy step over what ``reference_speed`` covers in it, minus
    ``crash_penalty`` on a collision: ``r = ds / (v_ref * dt) - c * [crash]``."""

    def __init__(self, reference_speed: float = 20.0, crash_penalty: float = 1.0):
        self.reference_speed = float(reference_speed)
        self.crash_penalty = float(crash_penalty)
        self.progress = 0.0

    def reset(self, env: Any) -> None:
        self.progress = float(env.unwrapped.route_progress())

    def step(
        self, env: Any, action: Any, status: Mapping[str, Any], dt: float
    ) -> tuple[float, bool]:
        progress = float(env.unwrapped.route_progress())
        reward = (progress - self.progress) / (self.reference_speed * dt)
        self.progress = progress
        if status.get("crashed") or status.get("hit_static"):
            reward -= self.crash_penalty
        return reward, False
