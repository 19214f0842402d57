"""E-MoE, TEX-Drive's experience-driven MoE planner (TEX-Drive Sec. 3.3).

goal FiLM (Eq. 3) -> Z~_t -> experience router against the expert memories M (Eq. 4) ->
top-K3 active experts -> per-expert scalar-gated fusion (Eq. 6) -> per-expert autoregressive
decoding (Eq. 7) -> routing-weighted aggregation -> refining trajectory head. The memories
are a buffer moved by momentum (Eq. 5), never by back-propagation.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from drivelab_tex.decoder import aggregate, run_experts, select_experts
from drivelab_tex.planners import TexPlannerBase, check_experts

MEMORY_UPDATES = ("train", "always", "never")
MEMORY_INITS = ("orthogonal", "normal")
PROJECTIONS = ("identity", "random")


class GatedFusion(nn.Module):
    """Eq. 6: ``alpha = sigmoid(W_g [Z~ || M_i] + b_g)``, ``H_i = LN(Z~ + alpha (M_i - Z~))``.

    One scalar alpha per (sample, expert); W_g, b_g and the LayerNorm are shared by the experts
    (the paper names one "scalar gating layer").
    """

    def __init__(self, dim: int):
        super().__init__()
        self.gate = nn.Linear(2 * dim, 1)  # W_g, b_g
        self.norm = nn.LayerNorm(dim)

    def alpha(self, z: Tensor, memory: Tensor) -> Tensor:
        """``z [B,d]``, ``memory [B,K,d]`` (M_i of each active slot) -> ``alpha [B,K]``."""
        pair = torch.cat([z.unsqueeze(1).expand_as(memory), memory], dim=-1)
        return torch.sigmoid(self.gate(pair)).squeeze(-1)

    def fuse(self, z: Tensor, memory: Tensor, alpha: Tensor) -> Tensor:
        """``H_i = LN(Z~ + alpha (M_i - Z~))`` -> ``[B,K,d]``."""
        z = z.unsqueeze(1)
        return self.norm(z + alpha.unsqueeze(-1) * (memory - z))

    def forward(self, z: Tensor, memory: Tensor) -> tuple[Tensor, Tensor]:
        alpha = self.alpha(z, memory)
        return self.fuse(z, memory, alpha), alpha


def _distributed() -> bool:
    """Whether this forward runs in a process group of more than one rank (DDP)."""
    dist = torch.distributed
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


class ExperienceMoEPlanner(TexPlannerBase):
    """E-MoE: experience router (Eqs. 4-5) and expert network (Eqs. 6-7), sparse top-K3.

    Routing (Eq. 4): ``s_t^i = (Z~_t W_q)(M_i W_k)^T / sqrt(d_m)``, ``R_t = softmax(s_t)`` over
    the N experts; the top-K3 form the active set, their R renormalised over it weight the
    aggregation. Only the K3 active experts' decoders run for each sample (the batch is
    grouped by expert, in training and inference).

    Memories ``M [N, d_m]`` (d_m = ``dim``) are a registered, persistent buffer: saved in the
    state dict, never a Parameter, never a gradient. Eq. 5 moves only the top-1 expert's row:
    ``M_i <- (1 - mu) M_i + mu f_proj(Z~_t)``; for a batch, f_proj(Z~_t) is averaged over
    the samples whose top-1 is expert i (one update per expert per forward, so with batch 1
    exactly one memory moves by exactly mu (f_proj(Z~_t) - M_i)). Choices where the paper is
    silent (each an argument):

    - ``memory_update`` (when Eq. 5 runs): ``train`` (default) in training forwards only,
      ``always`` in every forward (the paper's "during inference": test-time adaptation),
      ``never`` (frozen memories). ``train`` is the default because drivelab's closed loop
      drives episodes in parallel worker processes: memories moving at inference would make
      every score depend on which episodes a worker drove before, and a checkpoint would not
      be one fixed planner. It still is "not back-propagation but momentum": the memories
      move in the forward pass.
    - Under DDP (``torch.distributed`` initialised, world size > 1) Eq. 5 reads the global
      batch: the per-expert sums and counts of f_proj(Z~_t) are all-reduced before the
      means are taken, so every rank applies the same update (bit-identical memories after
      training, and the update one process would make on the ranks' batches together);
      ``restart``'s re-seeded rows are broadcast from rank 0. Chosen over relying on DDP's
      buffer broadcast from rank 0 (``broadcast_buffers``), which would drop the other ranks'
      samples from Eq. 5 and leave the ranks' memories apart after the last step. Costs one
      all-reduce of N x (d_m + 1) numbers per training forward.
    - ``proj`` (f_proj, a linear map that Eq. 5 gives no gradient): ``identity`` (default:
      W = I, so M_i is an EMA prototype of the Z~_t routed to expert i, and Eq. 6
      interpolates between the feature and its expert's prototype in the same space) or
      ``random`` (a fixed random orthogonal matrix, a persistent buffer). A trained f_proj
      would need an extra objective (a commitment loss pulling f_proj(Z~) to sg(M_top1) lets
      f_proj and M chase each other to a collapsed point), so it is left fixed.
    - ``memory_init``: ``orthogonal`` (default: N mutually orthogonal rows of norm sqrt(d_m),
      so experts start distinct; entries have unit scale like a LayerNorm output) or
      ``normal`` (i.i.d. N(0, 1)).
    - ``momentum`` (mu) 0.05: a time constant of ~20 updates, so memories track the features
      while the encoder trains (MoCo-style 0.001 would hardly move them in a CPU-sized run).
    - ``temperature`` (tau, 1.0 = Eq. 4 as written): R_t = softmax(s_t / tau). The paper has no
      temperature; tau < 1 sharpens routing from the start (docs/results.md, Table 3 variants).
    - ``restart`` (0 = off, the paper): Eq. 5 moves only winners toward the data, so a memory
      that is nobody's top-1 never moves and keeps losing (the dead codes of online k-means /
      VQ). With ``restart = R``, a row that was no sample's top-1 for R consecutive updates is
      re-seeded with f_proj(Z~) of a random sample of the batch (VQ codebook restarts).

    :meth:`training_stats` reports the memories' diversity (mean and largest pairwise cosine of
    the rows, their norms, rows never moved by Eq. 5 since construction), logged during
    training, to see whether EMA prototypes drift toward the same features (at scale small they
    do not: mean cosine 0.02-0.05 after 1,200 steps; docs/results.md, section 4).

    Extras: ``routing`` R [B,N] (full softmax), ``active`` [B,K3] (best first: active[:, 0]
    is the top-1 expert), ``weights`` [B,K3], ``alpha`` [B,K3] (Eq. 6's gate).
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
        momentum: float = 0.05,
        memory_update: str = "train",
        memory_init: str = "orthogonal",
        proj: str = "identity",
        temperature: float = 1.0,
        restart: int = 0,
        **base: Any,  # TexPlannerBase's arguments (dim, film_input, pool, heads, ...)
    ):
        check_experts(num_experts, top_k)
        if not 0.0 <= momentum <= 1.0:
            raise ValueError(f"momentum (mu) must lie in [0, 1], got {momentum}")
        if not temperature > 0.0:
            raise ValueError(f"temperature (tau) must be > 0, got {temperature}")
        if int(restart) < 0:
            raise ValueError(f"restart must be >= 0 updates (0: off), got {restart}")
        for arg, value, allowed in (
            ("memory_update", memory_update, MEMORY_UPDATES),
            ("memory_init", memory_init, MEMORY_INITS),
            ("proj", proj, PROJECTIONS),
        ):
            if value not in allowed:
                raise ValueError(f"{arg} must be one of {allowed}, got '{value}'")
        super().__init__(in_dim, goal_dim, ego_dim, horizon, **base)
        d, n = self.dim, int(num_experts)
        self.num_experts, self.top_k, self.momentum = n, int(top_k), float(momentum)
        self.memory_update, self.memory_init, self.proj = memory_update, memory_init, proj
        self.temperature, self.restart = float(temperature), int(restart)
        self.w_q = nn.Linear(d, d, bias=False)  # W_q
        self.w_k = nn.Linear(d, d, bias=False)  # W_k
        self.register_buffer("memory", self._initial_memory(n, d))  # M [N, d_m]
        # Eq. 5 updates per row since construction (diagnostics only: not in checkpoints)
        self.register_buffer("updates", torch.zeros(n, dtype=torch.long), persistent=False)
        # consecutive Eq. 5 updates each row was nobody's top-1 (restart; not checkpointed)
        self.register_buffer("idle", torch.zeros(n, dtype=torch.long), persistent=False)
        if proj == "random":
            self.register_buffer("proj_weight", nn.init.orthogonal_(torch.empty(d, d)))
        self.fusion = GatedFusion(d)
        self.experts = nn.ModuleList(self.make_decoder() for _ in range(n))

    def _initial_memory(self, n: int, d: int) -> Tensor:
        if self.memory_init == "normal":
            return torch.randn(n, d)
        return nn.init.orthogonal_(torch.empty(n, d)) * math.sqrt(d)

    def f_proj(self, z: Tensor) -> Tensor:
        """The fixed linear projection of Eq. 5."""
        return z if self.proj == "identity" else z @ self.proj_weight.T

    def scores(self, z: Tensor, memory: Tensor) -> Tensor:
        """Eq. 4: ``s [B,N] = (Z~ W_q)(M W_k)^T / sqrt(d_m)``."""
        return self.w_q(z) @ self.w_k(memory).T / math.sqrt(self.dim)

    def updates_memory(self) -> bool:
        """Whether this forward applies Eq. 5 (``memory_update`` and train/eval mode)."""
        return self.memory_update == "always" or (self.memory_update == "train" and self.training)

    @torch.no_grad()
    def momentum_update(self, z: Tensor, top1: Tensor) -> None:
        """Eq. 5 for each expert that is some sample's top-1, with the mean f_proj(Z~) of its
        samples; every other row stays bit-identical."""
        target = self.f_proj(z.detach()).to(self.memory.dtype)
        n = self.num_experts
        sums = target.new_zeros(n, target.shape[-1]).index_add_(0, top1, target)
        counts = torch.bincount(top1, minlength=n).to(target.dtype).unsqueeze(-1)
        if _distributed():  # DDP: the global batch's sums and counts (class docstring)
            both = torch.cat([sums, counts], dim=-1)
            torch.distributed.all_reduce(both)
            sums, counts = both[:, :-1], both[:, -1:]
        mean = sums / counts.clamp(min=1.0)
        moved = self.memory.lerp(mean, self.momentum)  # M + mu (mean - M)
        # a new tensor, not an in-place copy: under torch.compile the forward's clone of M
        # may alias the buffer, whose in-place write would then spoil the saved tensor
        self.memory = torch.where(counts > 0, moved, self.memory)
        won = counts.squeeze(-1) > 0
        self.updates += won.long()
        self.idle.copy_(torch.where(won, torch.zeros_like(self.idle), self.idle + 1))
        if self.restart:
            dead = torch.nonzero(self.idle >= self.restart).flatten()
            if len(dead):
                pick = torch.randint(len(target), (len(dead),), device=target.device)
                rows = target[pick].contiguous()
                if _distributed():  # rank 0's rows everywhere (the ranks' batches differ)
                    torch.distributed.broadcast(rows, src=0)
                self.memory[dead] = rows
                self.idle[dead] = 0

    @torch.no_grad()
    def training_stats(self) -> dict[str, Tensor]:
        """Diversity of the memories M: mean / largest pairwise cosine of the rows, their
        smallest / largest norm, and the rows Eq. 5 never moved (never anyone's top-1)."""
        m = self.memory.float()
        unit = m / m.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        cos = unit @ unit.T
        off = cos[~torch.eye(len(m), dtype=torch.bool, device=m.device)]
        norms = m.norm(dim=-1)
        return {
            "memory_cos_mean": off.mean(),
            "memory_cos_max": off.max(),
            "memory_norm_min": norms.min(),
            "memory_norm_max": norms.max(),
            "memory_never_updated": (self.updates == 0).sum().float(),
        }

    def forward_parts(self, context: Tensor, goal: Tensor, ego: Tensor) -> dict[str, Any]:
        tokens, z = self.modulate(context, goal, ego)  # Eq. 3 + pooling
        update = self.updates_memory()
        # the graph must keep the memories it read; Eq. 5 then edits the buffer in place
        memory = self.memory.clone() if update else self.memory
        routing = (self.scores(z, memory) / self.temperature).softmax(dim=-1)  # R_t, Eq. 4
        active, weights = select_experts(routing, self.top_k)  # Top-K3
        h, alpha = self.fusion(z, memory[active])  # Eq. 6, [B,K3,d]
        candidates = run_experts(self.experts, h, active, self.decoder_context(tokens))  # Eq. 7
        trajectory = aggregate(candidates, weights)
        if update:
            self.momentum_update(z, active[:, 0])  # Eq. 5, top-1 only
        return {
            "tokens": tokens,
            "z": z,
            "H": h,
            "candidates": candidates,
            "aggregated": trajectory,
            "waypoints": self.head(trajectory, z),
            "extras": {"routing": routing, "active": active, "weights": weights, "alpha": alpha},
        }
