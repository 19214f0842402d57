"""LTF's status inputs as context tokens (Open X-AV Sec. 2.3): "vehicle status inputs including
navigational commands [...] processed through dedicated embedding layers and concatenated with
the BEV tokens before serving as context tokens in the transformer decoder"; the WOD-E2E
version "also included past vehicle speeds, and past vehicle positions" (Table 5, row 5)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from drivelab.schema import COMMANDS, PAST_STATES


class StatusContext(nn.Module):
    """``context [B,N,d]``, ``goal [B,G]``, ``ego [B,E]`` -> keys ``[B, N + 3, d]``
    (``N + 5`` with ``past_states``).

    Three status tokens, each its own embedding: the route command (one-hot, the first
    ``len(COMMANDS)`` goal entries), the goal position (the rest of the goal vector) and the
    ego measurements (speed, acceleration: whatever ``data.spec.ego_inputs`` keeps). With
    ``past_states`` = P > 0, two more (Table 5 row 5): the past positions and the past speeds
    of the P most recent past states (``ego_past``: 2 Hz, in the current ego frame), each
    embedded with its mask (zero before the episode start). The context tokens get a learned
    position embedding (their BEV cell), the status tokens a learned type embedding.
    """

    def __init__(
        self,
        dim: int,
        goal_dim: int,
        ego_dim: int,
        num_tokens: int | None = None,
        past_states: int = 0,
    ):
        super().__init__()
        if not 0 <= int(past_states) <= PAST_STATES:
            raise ValueError(
                f"past_states={past_states}: the windows carry the {PAST_STATES} most recent "
                f"past states (drivelab.schema.PAST_STATES); use 0 (off) to {PAST_STATES}"
            )
        self.past_states = p = int(past_states)
        n_cmd = len(COMMANDS)
        if goal_dim <= n_cmd:
            raise ValueError(
                f"goal_dim={goal_dim}: the goal vector holds the {n_cmd} command "
                f"entries and a goal position"
            )
        self.n_cmd = n_cmd
        self.command = nn.Linear(n_cmd, dim)
        self.goal = nn.Sequential(nn.Linear(goal_dim - n_cmd, dim), nn.GELU(), nn.Linear(dim, dim))
        self.ego = nn.Sequential(nn.Linear(ego_dim, dim), nn.GELU(), nn.Linear(dim, dim))
        if p:  # positions (x, y) and speeds, each with the mask beside it
            self.past_xy = nn.Sequential(nn.Linear(3 * p, dim), nn.GELU(), nn.Linear(dim, dim))
            self.past_speed = nn.Sequential(nn.Linear(2 * p, dim), nn.GELU(), nn.Linear(dim, dim))
        self.kind = nn.Parameter(torch.randn(1, 5 if p else 3, dim) * 0.02)
        self.pos = nn.Parameter(torch.randn(1, int(num_tokens), dim) * 0.02) if num_tokens else None
        self.norm = nn.LayerNorm(dim)

    def forward(
        self,
        context: Tensor,
        goal: Tensor,
        ego: Tensor,
        ego_past: Tensor | None = None,
        ego_past_mask: Tensor | None = None,
    ) -> Tensor:
        tokens = [
            self.command(goal[:, : self.n_cmd]),
            self.goal(goal[:, self.n_cmd :]),
            self.ego(ego),
        ]
        if self.past_states:
            if ego_past is None or ego_past_mask is None:
                raise ValueError(
                    "past_states > 0 needs ego_past and ego_past_mask (the planner reads them)"
                )
            p = self.past_states
            m = ego_past_mask[:, -p:].to(ego_past.dtype)
            past = ego_past[:, -p:] * m[..., None]
            tokens.append(self.past_xy(torch.cat([past[..., :2].flatten(1), m], 1)))
            tokens.append(self.past_speed(torch.cat([past[..., 2], m], 1)))
        status = torch.stack(tokens, dim=1) + self.kind
        if self.pos is not None:
            if self.pos.shape[1] != context.shape[1]:
                raise ValueError(
                    f"the planner's token_grid gives {self.pos.shape[1]} context "
                    f"positions but the context has {context.shape[1]} tokens: set "
                    f"model.planner.token_grid to the encoder's bev_grid"
                )
            context = context + self.pos
        return self.norm(torch.cat([context, status], dim=1))
