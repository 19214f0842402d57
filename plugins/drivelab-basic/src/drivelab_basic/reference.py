"""Reference planners (group ``drivelab.planners``): baselines that need no training."""

from __future__ import annotations

import torch
from torch import Tensor

from drivelab.contracts import Planner, PlannerOutput
from drivelab.schema import EGO_SCALE


class ConstantVelocity(Planner):
    """Constant velocity, "keeps lane and speed": H waypoints straight ahead at the current speed.

    Waypoint k lies at ``((k + 1) * dt * v, 0)`` with ``v = ego[:, 0] * speed_scale``: the
    window source divides the raw speed by ``EGO_SCALE[0]`` (drivelab.schema), so the
    default ``speed_scale`` undoes that. ``dt`` is the 0.5 s spacing of the 2 Hz waypoints
    (TEX-Drive Sec. 4.1). It ignores the context and the goal, has no parameters and is meant
    for closed-loop evaluation only (the lower bound every learned planner should beat): with
    nothing to optimise it cannot be trained. Negative speeds are clamped to 0 (a standing
    plan, which the PID controller turns into braking). ``reads_context = False``: the
    closed-loop agent skips the encoder and temporal module for it.
    """

    reads_context = False

    def __init__(
        self,
        in_dim: int,
        goal_dim: int,
        ego_dim: int,
        horizon: int,
        dt: float = 0.5,
        speed_scale: float = EGO_SCALE[0],
    ):
        super().__init__()
        if dt <= 0 or horizon < 1:
            raise ValueError(
                f"constant_velocity needs dt > 0 and horizon >= 1, got {dt}, {horizon}"
            )
        if ego_dim < 1:
            raise ValueError("constant_velocity reads the speed from ego[:, 0]: ego_dim >= 1")
        self.in_dim, self.goal_dim, self.ego_dim, self.horizon = in_dim, goal_dim, ego_dim, horizon
        self.dt, self.speed_scale = float(dt), float(speed_scale)
        steps = torch.arange(1, horizon + 1, dtype=torch.float32) * self.dt
        self.register_buffer("times", steps, persistent=False)

    def forward(self, context: Tensor, goal: Tensor, ego: Tensor) -> PlannerOutput:
        speed = (ego[:, 0] * self.speed_scale).clamp_min(0.0)  # [B] m/s
        x = speed[:, None] * self.times.to(ego.dtype)[None, :]  # [B, H]
        return PlannerOutput(waypoints=torch.stack([x, torch.zeros_like(x)], dim=-1))
