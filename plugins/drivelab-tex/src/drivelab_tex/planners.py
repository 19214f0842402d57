"""TEX-Drive's planner baselines (Table 4): one decoder (E-MoE "✗") and a conventional MoE.

Both share E-MoE's pipeline (TEX-Drive Sec. 3.3) minus the experience
memory: goal FiLM (Eq. 3) on the context tokens, pooling to Z~_t, H = LN(Z~_t) (Eq. 6 with
alpha = 0), the autoregressive trajectory decoder (Eq. 7), the refining trajectory head. So an
ablation row changes exactly one mechanism.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any

import torch
from torch import Tensor, nn

from drivelab.contracts import Planner, PlannerOutput
from drivelab_tex.decoder import (
    CROSS_ATTEND,
    GoalFiLM,
    TokenPool,
    TrajDecoder,
    TrajectoryHead,
    aggregate,
    run_experts,
    select_experts,
)

FILM_INPUTS = ("goal", "goal+ego")


def check_experts(num_experts: int, top_k: int) -> None:
    """N >= 1 and 1 <= K3 <= N, with an error that says what to change."""
    if num_experts < 1:
        raise ValueError(f"num_experts (N) must be >= 1, got {num_experts}")
    if not 1 <= top_k <= num_experts:
        raise ValueError(
            f"top_k (K3) = {top_k} must be between 1 and num_experts (N) = {num_experts}: "
            f"lower top_k or raise num_experts"
        )


class TexPlannerBase(Planner):
    """Shared front and back of the TEX-Drive planners: Eq. 3, pooling, decoders, head.

    ``dim`` (d_m) defaults to the context width ``in_dim``; a different value adds a linear
    projection of the tokens first. ``film_input='goal'`` conditions FiLM on G_t only (Eq. 3;
    the ego state already enters through the encoder's ego token); ``'goal+ego'`` also
    feeds the ego vector. ``cross_attend`` is what each decoder cross-attends to: H_i only
    (``'H'``, the paper) or H_i and the goal-modulated context tokens (``'H+context'``).
    """

    def __init__(
        self,
        in_dim: int,
        goal_dim: int,
        ego_dim: int,
        horizon: int,
        dim: int | None = None,
        film_input: str = "goal",
        film_hidden: int = 64,
        pool: str = "attention",
        heads: int = 4,
        layers: int = 1,
        ffn_mult: int = 2,
        dropout: float = 0.0,
        cross_attend: str = "H",
        head_hidden: int = 128,
        step_scale: float = 5.0,
        cumulative: bool = True,
        detach_feedback: bool = False,
    ):
        super().__init__()
        if film_input not in FILM_INPUTS:
            raise ValueError(f"film_input must be one of {FILM_INPUTS}, got '{film_input}'")
        if cross_attend not in CROSS_ATTEND:
            raise ValueError(f"cross_attend must be one of {CROSS_ATTEND}, got '{cross_attend}'")
        self.in_dim, self.goal_dim, self.ego_dim, self.horizon = in_dim, goal_dim, ego_dim, horizon
        self.dim = dim = int(dim or in_dim)
        self.film_input, self.cross_attend = film_input, cross_attend
        self.in_proj = nn.Identity() if dim == in_dim else nn.Linear(in_dim, dim)
        cond = goal_dim + (ego_dim if film_input == "goal+ego" else 0)
        self.film = GoalFiLM(cond, dim, film_hidden)
        self.pool = TokenPool(dim, pool, heads)
        self.head = TrajectoryHead(dim, horizon, head_hidden, step_scale)
        self._decoder_args = dict(
            dim=dim,
            horizon=horizon,
            heads=heads,
            layers=layers,
            ffn_mult=ffn_mult,
            dropout=dropout,
            step_scale=step_scale,
            cumulative=cumulative,
            detach_feedback=detach_feedback,
            cross_context=cross_attend == "H+context",
        )
        TrajDecoder(**self._decoder_args)  # validate heads/layers before subclasses build N

    def make_decoder(self) -> TrajDecoder:
        return TrajDecoder(**self._decoder_args)

    def modulate(self, context: Tensor, goal: Tensor, ego: Tensor) -> tuple[Tensor, Tensor]:
        """Eq. 3 on every token, then pooling: ``Z~ tokens [B,N,d]``, ``Z~_t [B,d]``."""
        cond = goal if self.film_input == "goal" else torch.cat([goal, ego], dim=-1)
        tokens = self.film(self.in_proj(context), cond)
        return tokens, self.pool(tokens)

    def decoder_context(self, tokens: Tensor) -> Tensor | None:
        return tokens if self.cross_attend == "H+context" else None

    @abstractmethod
    def forward_parts(self, context: Tensor, goal: Tensor, ego: Tensor) -> dict[str, Any]:
        """Every intermediate of one forward (``waypoints`` and ``extras`` among them)."""

    def forward(self, context: Tensor, goal: Tensor, ego: Tensor) -> PlannerOutput:
        parts = self.forward_parts(context, goal, ego)
        return PlannerOutput(waypoints=parts["waypoints"], extras=parts["extras"])


class SingleDecoderPlanner(TexPlannerBase):
    """The "✗" rows for E-MoE: FiLM (Eq. 3) -> H = LN(Z~_t) -> one decoder (Eq. 7) -> head."""

    def __init__(
        self,
        in_dim: int,
        goal_dim: int,
        ego_dim: int,
        horizon: int,
        **base: Any,  # TexPlannerBase's arguments (dim, film_input, pool, heads, ...)
    ):
        super().__init__(in_dim, goal_dim, ego_dim, horizon, **base)
        self.norm = nn.LayerNorm(self.dim)
        self.decoder = self.make_decoder()

    def forward_parts(self, context: Tensor, goal: Tensor, ego: Tensor) -> dict[str, Any]:
        tokens, z = self.modulate(context, goal, ego)
        h = self.norm(z)
        trajectory = self.decoder(h, self.decoder_context(tokens))
        return {
            "tokens": tokens,
            "z": z,
            "H": h,
            "aggregated": trajectory,
            "waypoints": self.head(trajectory, z),
            "extras": {},
        }


class GatedMoEPlanner(TexPlannerBase):
    """The "MoE" rows: a conventional gating network in front of N decoder experts.

    Linear gate on Z~_t, R = softmax over N, top-K3 active experts, weights R renormalised over
    them; every active expert decodes H = LN(Z~_t) (only those run: sparse dispatch), the
    routing-weighted aggregate goes through the same refining head. Extras: ``routing`` R
    [B,N] (full softmax, what the load-balancing loss and Table 3 read), ``active`` [B,K3]
    (best first), ``weights`` [B,K3].
    """

    #: an expert no sample of a batch routes to gets no gradient in that step: DDP must look
    #: for unused parameters (drivelab.commands.train picks the strategy's find_unused variant)
    ddp_find_unused_parameters = True

    def __init__(
        self,
        in_dim: int,
        goal_dim: int,
        ego_dim: int,
        horizon: int,
        num_experts: int = 8,
        top_k: int = 2,
        **base: Any,  # TexPlannerBase's arguments (dim, film_input, pool, heads, ...)
    ):
        check_experts(num_experts, top_k)
        super().__init__(in_dim, goal_dim, ego_dim, horizon, **base)
        self.num_experts, self.top_k = int(num_experts), int(top_k)
        self.gate = nn.Linear(self.dim, self.num_experts)
        self.norm = nn.LayerNorm(self.dim)
        self.experts = nn.ModuleList(self.make_decoder() for _ in range(self.num_experts))

    def forward_parts(self, context: Tensor, goal: Tensor, ego: Tensor) -> dict[str, Any]:
        tokens, z = self.modulate(context, goal, ego)
        routing = self.gate(z).softmax(dim=-1)
        active, weights = select_experts(routing, self.top_k)
        h = self.norm(z).unsqueeze(1).expand(-1, self.top_k, -1)
        candidates = run_experts(self.experts, h, active, self.decoder_context(tokens))
        trajectory = aggregate(candidates, weights)
        return {
            "tokens": tokens,
            "z": z,
            "H": h,
            "candidates": candidates,
            "aggregated": trajectory,
            "waypoints": self.head(trajectory, z),
            "extras": {"routing": routing, "active": active, "weights": weights},
        }
