"""DiffusionLTF's truncated diffusion head (Open X-AV Sec. 2.3, Fig. 2; DiffusionDrive).

Training: Gaussian noise at a timestep t < ``truncation`` (of ``train_timesteps``) corrupts
the K vocabulary anchors (not the ground truth); a transformer decoder, one query per
waypoint, denoises each corrupted anchor into a candidate T_i (x0 prediction) and scores
it. The losses (:class:`drivelab_oxav.losses.DiffusionLoss`) take the corrupted anchor
nearest the ground truth as the positive. Inference: DDIM (squared-cosine schedule,
diffusers' ``DDIMScheduler``) from ``inference_start`` in ``inference_steps`` evenly spaced
steps, then proposal ensembling (Sec. 3.1, :func:`drivelab_oxav.ensemble.ensemble`) and the
optional blend with the LTF head that shares the backbone.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from drivelab.contracts import Planner, PlannerOutput
from drivelab.errors import CompositionError, DataError
from drivelab.schema import PAST_FIELDS
from drivelab_oxav.ensemble import GROUP_SCORES, ensemble
from drivelab_oxav.ltf import LTFHead
from drivelab_oxav.status import StatusContext
from drivelab_oxav.vocab import ensure_vocab, load_vocab


def ddim_scheduler(train_timesteps: int):
    """diffusers' DDIM with the squared-cosine schedule (Nichol & Dhariwal) predicting x0."""
    # local (import cost): diffusers takes seconds, and `python -m drivelab.plugins` imports
    # this module to list the planner
    from diffusers import DDIMScheduler

    return DDIMScheduler(
        num_train_timesteps=int(train_timesteps),
        beta_schedule="squaredcos_cap_v2",
        prediction_type="sample",
        clip_sample=False,
        set_alpha_to_one=True,
    )


def ddim_timesteps(start: int, steps: int, train_timesteps: int) -> tuple[list[int], int]:
    """Evenly spaced timesteps ``start, start - s, ..., s`` (s = start / steps) and the
    ``num_inference_steps`` that makes ``DDIMScheduler.step`` move t -> t - s.

    The pitfall this avoids (DiffusionDrive #43/#55): ``set_timesteps(1000)`` plus
    ``step(timestep=k)`` moves k -> k - 1, so two "steps" from t = 10 are not DDIM steps
    at all. Here the scheduler's stride equals the spacing, so every step is a full one.
    """
    if steps < 1 or start < steps or start % steps:
        raise CompositionError(
            f"inference_start={start} must be a positive multiple of inference_steps={steps} "
            f"(evenly spaced DDIM steps of {start}/{steps}); e.g. start 20 with 1, 2, 4, 5 or "
            f"10 steps."
        )
    stride = start // steps
    if train_timesteps % stride:
        raise CompositionError(
            f"train_timesteps={train_timesteps} must be a multiple of the "
            f"DDIM stride {stride} (inference_start / inference_steps)."
        )
    return [start - i * stride for i in range(steps)], train_timesteps // stride


def sine_embedding(points: Tensor, dim: int, temperature: float = 10000.0) -> Tensor:
    """``[..., 2]`` normalised (x, y) -> ``[..., dim]`` sin/cos features (DiffusionDrive's
    ``gen_sineembed_for_position``), dim/2 per coordinate."""
    half = dim // 4
    freq = temperature ** (torch.arange(half, device=points.device, dtype=points.dtype) / half)
    ang = points[..., None] * (2 * math.pi) / freq  # [..., 2, half]
    return torch.cat([ang.sin(), ang.cos()], dim=-1).flatten(-2)


def time_embedding(t: Tensor, dim: int) -> Tensor:
    """Sinusoidal timestep embedding ``[B] -> [B, dim]``."""
    half = dim // 2
    freq = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / max(half - 1, 1))
    ang = t.float()[:, None] * freq[None]
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class TrajectoryDenoiser(nn.Module):
    """Noisy anchors ``[B,K,H,2]`` (normalised), t ``[B]``, keys ``[B,M,d]`` ->
    x0 ``[B,K,H,2]`` and logits ``[B,K]``.

    Each waypoint is a query token (sine embedding + waypoint-index embedding); a
    ``encoder_layers`` trajectory encoder (self-attention over a candidate's waypoints)
    then ``decoder_layers`` decoder layers (self-attention, cross-attention to the BEV and
    status keys), each followed by a time FiLM ``x (1 + scale) + shift`` (DiffusionDrive's
    ``ModulationLayer``). Heads: per-waypoint offsets added to the noisy points, and one
    score per candidate from its mean token.
    """

    def __init__(
        self,
        dim: int,
        horizon: int,
        heads: int,
        encoder_layers: int,
        decoder_layers: int,
        mlp_ratio: float,
        dropout: float,
    ):
        super().__init__()
        self.dim = dim
        self.point = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))
        self.index = nn.Parameter(torch.randn(1, horizon, dim) * 0.02)
        self.time = nn.Sequential(nn.Linear(dim, 2 * dim), nn.Mish(), nn.Linear(2 * dim, dim))
        ff = int(dim * mlp_ratio)
        enc = nn.TransformerEncoderLayer(
            dim, heads, ff, dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(
            enc, max(1, int(encoder_layers)), enable_nested_tensor=False
        )
        self.decoder = nn.ModuleList(
            nn.TransformerDecoderLayer(
                dim, heads, ff, dropout, activation="gelu", batch_first=True, norm_first=True
            )
            for _ in range(max(1, int(decoder_layers)))
        )
        self.film = nn.ModuleList(
            nn.Sequential(nn.Mish(), nn.Linear(dim, 2 * dim)) for _ in self.decoder
        )
        for f in self.film:  # identity modulation at initialisation
            nn.init.zeros_(f[1].weight)
            nn.init.zeros_(f[1].bias)
        self.norm = nn.LayerNorm(dim)
        self.offset = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, 2))
        self.score = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, 1))
        nn.init.constant_(self.score[2].bias, -math.log(99.0))  # prob 0.01, as DiffusionDrive

    @staticmethod
    def _self_block(layer: nn.TransformerDecoderLayer, x: Tensor) -> Tensor:
        """A pre-LN decoder layer's self-attention within each candidate's H waypoints
        (``x [B*K,H,d]``), with the layer's own modules (``nn.TransformerDecoderLayer``)."""
        q = layer.norm1(x)
        return x + layer.dropout1(layer.self_attn(q, q, q, need_weights=False)[0])

    @staticmethod
    def _cross_block(
        layer: nn.TransformerDecoderLayer, x: Tensor, memory: Tensor, k: int
    ) -> Tensor:
        """The rest of the layer: cross-attention of all K*H waypoint queries of a sample to
        its keys (``memory [B,M,d]``; attention is per query, so this equals attending per
        candidate without copying the keys K times), then the FFN; ``-> [B,K*H,d]``."""
        bk, h, d = x.shape
        x = x.reshape(bk // k, k * h, d)
        q = layer.norm2(x)
        x = x + layer.dropout2(layer.multihead_attn(q, memory, memory, need_weights=False)[0])
        q = layer.norm3(x)
        return x + layer.dropout3(layer.linear2(layer.dropout(layer.activation(layer.linear1(q)))))

    def forward(
        self, noisy: Tensor, t: Tensor, keys: Tensor, shared: bool = False
    ) -> tuple[Tensor, Tensor]:
        """``shared=True`` declares every row of ``noisy`` equal (DDIM's first step from the
        fixed inference noise): the part that reads no keys (point embedding, trajectory
        encoder, the first layer's self-attention) then runs on one row and is copied to all,
        the same numbers up to float rounding at 1/B of that part's cost."""
        b, k, h, _ = noisy.shape
        x = self.point(sine_embedding(noisy[:1] if shared else noisy, self.dim)) + self.index
        x = self.encoder(x.flatten(0, 1))  # [B*K,H,d] ([K,H,d] if shared)
        temb = self.time(time_embedding(t, self.dim))[:, None]  # [B,1,d]
        for i, (layer, film) in enumerate(zip(self.decoder, self.film, strict=True)):
            x = self._self_block(layer, x)
            if shared and i == 0:
                x = x.repeat(b, 1, 1)
            x = self._cross_block(layer, x, keys, k)  # [B,K*H,d]
            scale, shift = film(temb).chunk(2, dim=-1)
            x = (x * (1 + scale) + shift).reshape(b * k, h, -1)
        x = self.norm(x)
        x0 = noisy + self.offset(x).view(b, k, h, 2)
        logits = self.score(x.mean(dim=1)).view(b, k)
        return x0, logits


class DiffusionLTFPlanner(Planner):
    """DiffusionLTF (module docstring): status context -> truncated diffusion over the
    vocabulary -> proposal ensembling; an LTF head on the same keys (``ltf_head``)."""

    share_first_step = True  # TrajectoryDenoiser(shared=True) on DDIM's first step

    def __init__(
        self,
        in_dim: int,
        goal_dim: int,
        ego_dim: int,
        horizon: int,
        vocab: str,
        num_anchors: int,
        dataset: str | None = None,
        vocab_method: str = "fps",
        token_grid: int | None = None,
        heads: int = 4,
        encoder_layers: int = 2,
        decoder_layers: int = 6,
        mlp_ratio: float = 2.0,
        dropout: float = 0.0,
        train_timesteps: int = 1000,
        truncation: int = 50,
        inference_start: int = 20,
        inference_steps: int = 2,
        proposals: int = 1,
        group_radius: float = 1.0,
        group_score: str = "prob",
        ltf_head: bool = True,
        ltf_blend: float = 0.0,
        ltf_layers: int = 2,
        ltf_scale: float = 10.0,
        inference_noise: str = "fixed",
        noise_seed: int = 0,
        past_states: int = 0,
    ):
        super().__init__()
        self.in_dim, self.goal_dim, self.ego_dim, self.horizon = in_dim, goal_dim, ego_dim, horizon
        if not 1 <= truncation <= train_timesteps:
            raise ValueError(
                f"truncation={truncation} must be in [1, train_timesteps={train_timesteps}]"
            )
        if inference_noise not in ("fixed", "random"):
            raise ValueError(f"inference_noise must be fixed or random, got {inference_noise!r}")
        if not 0.0 <= float(ltf_blend) <= 1.0 or (ltf_blend and not ltf_head):
            raise ValueError(
                f"ltf_blend={ltf_blend} must be in [0, 1], and > 0 needs ltf_head: true"
            )
        self.num_anchors = int(num_anchors)
        self.train_timesteps, self.truncation = int(train_timesteps), int(truncation)
        self.inference_noise = inference_noise
        self.vocab_file, self.dataset = vocab, dataset
        self.scheduler = ddim_scheduler(self.train_timesteps)
        self.inference_start, self.inference_steps = int(inference_start), int(inference_steps)
        self.proposals, self.group_radius = int(proposals), float(group_radius)
        self.group_score, self.ltf_blend = group_score, float(ltf_blend)
        self.set_inference(
            inference_start=inference_start,
            inference_steps=inference_steps,
            proposals=proposals,
            group_radius=group_radius,
            group_score=group_score,
            ltf_blend=ltf_blend,
        )
        self.status = StatusContext(
            in_dim, goal_dim, ego_dim, token_grid**2 if token_grid else None, past_states
        )
        self.reads = PAST_FIELDS if past_states else ()
        self.denoiser = TrajectoryDenoiser(
            in_dim, horizon, heads, encoder_layers, decoder_layers, mlp_ratio, dropout
        )
        self.ltf = (
            LTFHead(in_dim, horizon, heads, ltf_layers, mlp_ratio, dropout, ltf_scale)
            if ltf_head
            else None
        )
        # the vocabulary and its normalisation travel in the checkpoint (buffers)
        self.register_buffer("anchors", torch.zeros(self.num_anchors, horizon, 2))
        self.register_buffer("norm_center", torch.zeros(2))
        self.register_buffer("norm_half", torch.ones(2))
        self.register_buffer("anchors_loaded", torch.zeros((), dtype=torch.bool))
        g = torch.Generator().manual_seed(int(noise_seed))
        self.register_buffer("fixed_noise", torch.randn(self.num_anchors, horizon, 2, generator=g))
        self._load_vocab()

    @staticmethod
    def prepare(node: dict[str, Any], cfg: Any) -> None:
        """Before training (drivelab.pipeline): build the vocabulary if missing or stale."""
        if not node.get("dataset"):
            raise DataError(
                "The diffusion planner builds its vocabulary from a dataset's train "
                "split, but this config has none (data.root / oxav.vocab_root): "
                "use data=expert or data=mixture."
            )
        ensure_vocab(
            node["vocab"],
            node["dataset"],
            node.get("vocab_method", "fps"),
            int(node["num_anchors"]),
            cfg,
        )

    def _load_vocab(self) -> None:
        """Read the vocabulary file when it exists (training); a checkpoint brings its own."""
        if not self.vocab_file or not Path(self.vocab_file).is_file():
            return
        v = load_vocab(self.vocab_file, self.dataset)
        anchors = torch.as_tensor(v["anchors"], dtype=torch.float32)
        if tuple(anchors.shape) != (self.num_anchors, self.horizon, 2):
            raise DataError(
                f"The vocabulary {self.vocab_file} holds anchors {list(anchors.shape)} but the "
                f"planner declares num_anchors={self.num_anchors}, horizon={self.horizon}: "
                f"set model.planner.num_anchors={anchors.shape[0]} or rebuild it with "
                f"vocab.k={self.num_anchors}."
            )
        self.anchors.copy_(anchors)
        self.norm_center.copy_(torch.as_tensor(v["center"]))
        self.norm_half.copy_(torch.as_tensor(v["half"]))
        self.anchors_loaded.fill_(True)

    def set_inference(
        self,
        inference_start: int | None = None,
        inference_steps: int | None = None,
        proposals: int | None = None,
        group_radius: float | None = None,
        group_score: str | None = None,
        ltf_blend: float | None = None,
    ) -> None:
        """Inference-time arguments (``eval.planner_overrides``): Table 2's ensembling rows
        reuse one checkpoint with other N / blend."""
        start = int(inference_start if inference_start is not None else self.inference_start)
        steps = int(inference_steps if inference_steps is not None else self.inference_steps)
        if start > self.truncation:
            raise CompositionError(
                f"inference_start={start} lies outside the trained "
                f"truncation {self.truncation}: the denoiser never saw it."
            )
        self.timesteps, self.num_inference_steps = ddim_timesteps(
            start, steps, self.train_timesteps
        )
        self.scheduler.set_timesteps(self.num_inference_steps)  # once, not per planning call
        self.inference_start, self.inference_steps = start, steps
        n = int(proposals if proposals is not None else self.proposals)
        if not 1 <= n <= self.num_anchors:
            raise CompositionError(
                f"proposals={n}: N proposals are the N best-scored of the {self.num_anchors} "
                f"denoised vocabulary anchors, so 1 <= N <= {self.num_anchors}; lower N or "
                f"build a larger vocabulary (vocab.k)."
            )
        self.proposals = n
        self.group_radius = float(group_radius if group_radius is not None else self.group_radius)
        score = group_score if group_score is not None else self.group_score
        if score not in GROUP_SCORES:
            raise CompositionError(f"group_score={score!r}: use one of {GROUP_SCORES}.")
        self.group_score = score
        blend = float(ltf_blend if ltf_blend is not None else self.ltf_blend)
        if blend and getattr(self, "ltf", True) is None:
            raise CompositionError("ltf_blend > 0 needs the LTF head (ltf_head: true).")
        self.ltf_blend = blend

    def normalise(self, xy: Tensor) -> Tensor:
        return (xy - self.norm_center) / self.norm_half

    def denormalise(self, xy: Tensor) -> Tensor:
        return xy * self.norm_half + self.norm_center

    def _noise(self, b: int, like: Tensor) -> Tensor:
        if self.training or self.inference_noise == "random":
            return torch.randn(b, *self.anchors.shape, device=like.device, dtype=like.dtype)
        return self.fixed_noise.to(like.dtype).expand(b, -1, -1, -1)

    def corrupt(self, t: Tensor, noise: Tensor) -> Tensor:
        """q(x_t | anchors): the scheduler's ``add_noise`` on the normalised anchors,
        clamped to [-1, 1] as DiffusionDrive; ``t [B]``, ``noise [B,K,H,2]``."""
        b, k = noise.shape[:2]
        clean = self.normalise(self.anchors).expand(b, -1, -1, -1)
        noisy = self.scheduler.add_noise(
            clean.flatten(0, 1), noise.flatten(0, 1), t.repeat_interleave(k).cpu()
        )
        return noisy.view_as(noise).clamp(-1.0, 1.0)

    def sample(self, keys: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """DDIM from ``inference_start``: (x0, logits, corrupted anchors, t of the last call)."""
        b = keys.shape[0]
        t0 = torch.full((b,), self.timesteps[0], dtype=torch.long, device=keys.device)
        noisy = self.corrupt(t0, self._noise(b, keys))
        start = noisy
        x0 = logits = None
        # every row starts from the same noised anchors (bench.oxav times it off)
        shared = self.inference_noise == "fixed" and self.share_first_step
        for i, t in enumerate(self.timesteps):
            tt = torch.full((b,), t, dtype=torch.long, device=keys.device)
            x0, logits = self.denoiser(noisy, tt, keys, shared=shared and i == 0)
            if i + 1 < len(self.timesteps):
                noisy = self.scheduler.step(x0, t, noisy, eta=0.0).prev_sample
        last = torch.full((b,), self.timesteps[-1], dtype=torch.long, device=keys.device)
        return x0, logits, start, last

    def forward(
        self,
        context: Tensor,
        goal: Tensor,
        ego: Tensor,
        ego_past: Tensor | None = None,
        ego_past_mask: Tensor | None = None,
    ) -> PlannerOutput:
        keys = self.status(context, goal, ego, ego_past, ego_past_mask)
        b = keys.shape[0]
        if self.training:
            if not bool(self.anchors_loaded):
                raise DataError(
                    f"The diffusion planner has no trajectory vocabulary ({self.vocab_file} "
                    f"is missing): build it with `python -m drivelab_oxav.vocab "
                    f"data.root={self.dataset or '<DIR>'} vocab.k={self.num_anchors}`."
                )
            t = torch.randint(0, self.truncation, (b,), device=keys.device)
            noisy = self.corrupt(t, self._noise(b, keys))
            x0, logits = self.denoiser(noisy, t, keys)
        else:
            x0, logits, noisy, t = self.sample(keys)
        candidates = self.denormalise(x0)
        extras: dict[str, Any] = {
            "candidates": candidates,
            "logits": logits,
            "corrupted": self.denormalise(noisy),
            "timestep": t,
        }
        ltf = self.ltf(keys) if self.ltf is not None else None
        if ltf is not None:
            extras["ltf_waypoints"] = ltf
        n = 1 if self.training else self.proposals
        chosen, info = ensemble(candidates, logits, n, self.group_radius, self.group_score)
        extras.update(info)
        if not self.training and self.ltf_blend and ltf is not None:
            chosen = (1.0 - self.ltf_blend) * chosen + self.ltf_blend * ltf
        return PlannerOutput(waypoints=chosen, extras=extras)
