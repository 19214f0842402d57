"""Latent TransFuser's deterministic waypoint decoder (Open X-AV Sec. 2.3; navsim's
TransFuser ``TrajectoryHead``): a learned trajectory query reads the BEV and status tokens
through a transformer decoder, and an MLP gives the H waypoints (trained with L1)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from drivelab.contracts import Planner, PlannerOutput
from drivelab.schema import PAST_FIELDS
from drivelab_oxav.status import StatusContext


class LTFHead(nn.Module):
    """keys ``[B,M,d]`` -> waypoints ``[B,H,2]``: one query, ``layers`` decoder layers
    (torch ``nn.TransformerDecoder``, pre-LN), MLP -> H x 2 times ``scale`` metres."""

    def __init__(
        self,
        dim: int,
        horizon: int,
        heads: int = 4,
        layers: int = 2,
        mlp_ratio: float = 2.0,
        dropout: float = 0.0,
        scale: float = 10.0,
    ):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim={dim} must be divisible by heads={heads}")
        self.horizon, self.scale = int(horizon), float(scale)
        self.query = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        layer = nn.TransformerDecoderLayer(
            dim,
            heads,
            int(dim * mlp_ratio),
            dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.decoder = nn.TransformerDecoder(layer, max(1, int(layers)))
        self.mlp = nn.Sequential(
            nn.LayerNorm(dim), nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, self.horizon * 2)
        )

    def forward(self, keys: Tensor) -> Tensor:
        q = self.decoder(self.query.expand(keys.shape[0], -1, -1), keys)  # [B,1,d]
        return self.mlp(q[:, 0]).view(-1, self.horizon, 2) * self.scale


class LTFPlanner(Planner):
    """LTF: BEV tokens + status tokens (:class:`StatusContext`) -> :class:`LTFHead`."""

    def __init__(
        self,
        in_dim: int,
        goal_dim: int,
        ego_dim: int,
        horizon: int,
        token_grid: int | None = None,
        heads: int = 4,
        layers: int = 2,
        mlp_ratio: float = 2.0,
        dropout: float = 0.0,
        scale: float = 10.0,
        past_states: int = 0,
    ):
        super().__init__()
        self.in_dim, self.goal_dim, self.ego_dim, self.horizon = in_dim, goal_dim, ego_dim, horizon
        self.status = StatusContext(
            in_dim, goal_dim, ego_dim, token_grid**2 if token_grid else None, past_states
        )
        self.reads = PAST_FIELDS if past_states else ()
        self.head = LTFHead(in_dim, horizon, heads, layers, mlp_ratio, dropout, scale)

    def forward(
        self,
        context: Tensor,
        goal: Tensor,
        ego: Tensor,
        ego_past: Tensor | None = None,
        ego_past_mask: Tensor | None = None,
    ) -> PlannerOutput:
        keys = self.status(context, goal, ego, ego_past, ego_past_mask)
        return PlannerOutput(waypoints=self.head(keys))
