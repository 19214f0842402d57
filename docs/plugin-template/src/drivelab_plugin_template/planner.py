"""Planners of the template plugin (entry-point group ``drivelab.planners``)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from drivelab.contracts import Planner, PlannerOutput


class GRUPlanner(Planner):
    """GRU waypoint decoder: mean-pooled context + goal + ego, H waypoints one step at a time.

    The pooled context tokens ``[B,d]``, the goal ``[B,G]`` and the ego state ``[B,E]`` are
    concatenated into a condition vector that initialises the GRU state and is fed at every
    step together with the previous waypoint (the origin at step 0). Each step emits one
    ``(x, y)``; with ``offsets=True`` it is an offset added to the previous waypoint.
    """

    def __init__(
        self,
        in_dim: int,
        goal_dim: int,
        ego_dim: int,
        horizon: int,
        hidden: int = 64,
        offsets: bool = True,
        dropout: float = 0.0,
    ):
        super().__init__()
        if hidden < 1 or horizon < 1:
            raise ValueError(f"hidden and horizon must be >= 1, got {hidden} and {horizon}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        # Declared widths: drivelab checks them against the data and the temporal module.
        self.in_dim, self.goal_dim, self.ego_dim, self.horizon = in_dim, goal_dim, ego_dim, horizon
        self.offsets = offsets
        cond = in_dim + goal_dim + ego_dim
        self.init_state = nn.Sequential(nn.Linear(cond, hidden), nn.Tanh())
        self.dropout = nn.Dropout(dropout)
        self.cell = nn.GRUCell(2 + cond, hidden)
        self.head = nn.Linear(hidden, 2)

    def forward(self, context: Tensor, goal: Tensor, ego: Tensor) -> PlannerOutput:
        cond = torch.cat([context.mean(dim=1), goal, ego], dim=-1)  # [B, d+G+E]
        state = self.init_state(cond)  # [B, hidden]
        prev = cond.new_zeros(cond.shape[0], 2)  # waypoint before the first: the ego origin
        waypoints = []
        for _ in range(self.horizon):
            state = self.cell(torch.cat([prev, cond], dim=-1), state)
            step = self.head(self.dropout(state))
            prev = prev + step if self.offsets else step
            waypoints.append(prev)
        return PlannerOutput(waypoints=torch.stack(waypoints, dim=1))  # [B, H, 2]
