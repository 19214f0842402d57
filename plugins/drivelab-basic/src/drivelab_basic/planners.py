"""Planners (group ``drivelab.planners``)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from drivelab.contracts import Planner, PlannerOutput


class MLPPlanner(Planner):
    """Waypoint regression head: pool the context tokens, concat goal and ego, MLP -> H x 2.

    ``pool='attention'`` uses one learned query attending over the N tokens (keeps where a
    feature is); ``pool='mean'`` averages them. The head predicts per-step displacements in
    units of ``step_scale`` metres and sums them (``cumulative=True``), so an untrained head
    starts at the data's scale (a waypoint every 0.5 s is metres apart) instead of at zero.
    """

    def __init__(
        self,
        in_dim: int,
        goal_dim: int,
        ego_dim: int,
        horizon: int,
        hidden: int = 256,
        layers: int = 2,
        pool: str = "attention",
        heads: int = 4,
        step_scale: float = 5.0,
        cumulative: bool = True,
    ):
        super().__init__()
        if pool not in ("attention", "mean"):
            raise ValueError(f"pool must be 'attention' or 'mean', got '{pool}'")
        if layers < 1:
            raise ValueError("layers must be >= 1")
        self.in_dim, self.goal_dim, self.ego_dim, self.horizon = in_dim, goal_dim, ego_dim, horizon
        self.pool = pool
        self.step_scale, self.cumulative = float(step_scale), bool(cumulative)
        if pool == "attention":
            self.query = nn.Parameter(torch.zeros(1, 1, in_dim))
            nn.init.normal_(self.query, std=0.02)
            self.attn = nn.MultiheadAttention(in_dim, heads, batch_first=True)
        mlp: list[nn.Module] = []
        prev = in_dim + goal_dim + ego_dim
        for _ in range(layers):
            mlp += [nn.Linear(prev, hidden), nn.GELU()]
            prev = hidden
        mlp.append(nn.Linear(prev, horizon * 2))
        self.mlp = nn.Sequential(*mlp)

    def forward(self, context: Tensor, goal: Tensor, ego: Tensor) -> PlannerOutput:
        if self.pool == "attention":
            q = self.query.expand(context.shape[0], -1, -1)
            pooled, weights = self.attn(q, context, context, need_weights=True)
            pooled, extras = pooled.squeeze(1), {"attention": weights.squeeze(1)}
        else:
            pooled, extras = context.mean(dim=1), {}
        out = self.mlp(torch.cat([pooled, goal, ego], dim=-1)).view(-1, self.horizon, 2)
        out = out * self.step_scale
        if self.cumulative:
            out = out.cumsum(dim=1)
        return PlannerOutput(waypoints=out, extras=extras)
