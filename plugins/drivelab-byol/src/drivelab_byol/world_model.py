"""P_φ, U_φ and the EMA target encoder E_ξ: BYOL-Drive's state prediction (Sec. 4.1.2,
Fig. 3, Algorithm 1), a recurrent temporal module (drivelab.contracts.RecurrentTemporalModule).

Per frame t of a chunk (frames ``data.chunks.step`` control steps apart):

- s_t = μ_t + σ_t ⊙ ε from the encoder's tokens (training; the mean at evaluation, YAML
  ``sample``);
- context = concat[s_t, h_t] (one token; the policy's input, Sec. 4.2);
- h_{t+1} = P_φ(s_t, h_t): a GRU cell on an embedding of s_t (RSSM's deterministic path);
- (μ̂_{t+1}, σ̂_{t+1}) = U_φ(h_{t+1}, a_t): an MLP to one Gaussian per cell, a_t the mean
  expert action between frame t and t+1 (``chunk["action_interval"]``);
- (μ_{t+1}, σ_{t+1}) = sg[E_ξ(X_{t+1})], E_ξ a copy of the encoder updated only by
  ξ ← τ ξ + (1 − τ) θ after every optimiser step, τ on BYOL's cosine schedule from ``tau``
  toward 1 (:mod:`.gaussian`).

h is reset to zero at an episode's first frame and at a chunk's first frame (a chunk's first
K1 * stride steps are a warm-up before its first window). ``predict: false`` drops U_φ and
E_ξ (the rows without L_pred: no target branch to pay for). ``loss_frames: windows``
(default): L_pred and L_BeV are computed at the windows' frames, the training samples
(X_t, a_t, X_{t+1}) of Algorithm 1, while every frame of the chunk advances h; ``all``: at
every real frame (``info["loss_mask"]``).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from drivelab.contracts import RecurrentTemporalModule, TemporalOutput

from .encoder import split_tokens
from .gaussian import ema_update, reparameterise, tau_schedule

SAMPLING = ("train", "always", "never")
LOSS_FRAMES = ("windows", "all")


class BYOLWorldModel(RecurrentTemporalModule):
    """Module docstring. ``in_dim``: the encoder's 2 C_s; ``grid``: its (H_b, W_b)."""

    def __init__(
        self,
        in_dim: int,
        grid: Sequence[int] = (16, 16),
        hidden: int = 256,
        embed: int = 256,
        action_dim: int = 2,
        predict: bool = True,
        predictor_hidden: int = 256,
        tau: float = 0.99,
        tau_schedule: str = "cosine",
        sample: str = "train",
        min_std: float = 1e-3,
        loss_frames: str = "windows",
    ):
        super().__init__()
        if in_dim % 2:
            raise ValueError(f"in_dim={in_dim} must be 2 x state channels (μ and σ per cell)")
        if not 0.0 <= float(tau) < 1.0:
            raise ValueError(
                f"tau={tau}: the EMA decay must lie in [0, 1) (BYOL-Drive Sec. 3.2; the "
                f"paper's 0.996 suits long runs, 0.97-0.99 short ones)."
            )
        if tau_schedule not in ("cosine", "constant"):
            raise ValueError(f"tau_schedule must be 'cosine' or 'constant', got {tau_schedule!r}")
        if sample not in SAMPLING:
            raise ValueError(f"sample must be one of {SAMPLING}, got {sample!r}")
        if loss_frames not in LOSS_FRAMES:
            raise ValueError(f"loss_frames must be one of {LOSS_FRAMES}, got {loss_frames!r}")
        self.loss_frames = loss_frames
        self.in_dim = int(in_dim)
        self.channels = self.in_dim // 2
        self.grid = (int(grid[0]), int(grid[1]))
        cells = self.grid[0] * self.grid[1]
        self.hidden = int(hidden)
        self.out_dim = self.channels * cells + self.hidden
        self.tau, self.tau_kind, self.sample = float(tau), tau_schedule, sample
        self.tau_now = self.tau
        self.min_std = float(min_std)
        self.predict = bool(predict)
        down = max(self.grid[0] // 2, 1) * max(self.grid[1] // 2, 1)
        self.embed = nn.Sequential(  # s_t -> the GRU's input
            nn.Conv2d(self.channels, 16, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Flatten(),
            nn.Linear(16 * down, int(embed)),
            nn.GELU(),
        )
        self.cell = nn.GRUCell(int(embed), self.hidden)  # P_φ
        self.predictor: nn.Module | None = None  # U_φ
        if self.predict:
            self.predictor = nn.Sequential(
                nn.Linear(self.hidden + int(action_dim), int(predictor_hidden)),
                nn.GELU(),
                nn.Linear(int(predictor_hidden), 2 * self.channels * cells),
            )
        self.target: nn.Module | None = None  # E_ξ, made by bind_encoder
        self._online: list[nn.Module] = []  # E_θ, not a submodule (its weights are the model's)

    # ---------------------------------------------------------------- the target branch

    def bind_encoder(self, encoder: nn.Module) -> None:
        """E_ξ starts as a copy of E_θ (ξ = θ) and never gets a gradient."""
        self._online = [encoder]
        if self.predict:
            self.target = copy.deepcopy(encoder)
            self.target.requires_grad_(False)

    def after_optimizer_step(self, progress: float) -> None:
        """ξ ← τ ξ + (1 − τ) θ with τ on the schedule at ``progress`` (fraction of training)."""
        if self.target is None or not self._online:
            return
        self.tau_now = tau_schedule(self.tau, progress, self.tau_kind)
        ema_update(self.target.parameters(), self._online[0].parameters(), self.tau_now)

    # ---------------------------------------------------------------- recurrence

    def _sampled(self, mean: Tensor, std: Tensor) -> Tensor:
        draw = self.sample == "always" or (self.sample == "train" and self.training)
        return reparameterise(mean, std) if draw else mean

    def initial_state(self, batch_size: int, like: Tensor) -> Tensor:
        return like.new_zeros(batch_size, self.hidden)

    def _context(self, s: Tensor, h: Tensor) -> Tensor:
        return torch.cat([s.flatten(1), h], dim=1).unsqueeze(1)  # concat[s_t, h_t]: [B,1,d']

    def step(self, current: Tensor, state: Tensor, first: Tensor) -> tuple[TemporalOutput, Tensor]:
        mean, std = split_tokens(current, self.grid)
        s = self._sampled(mean, std)
        h = torch.where(first.to(state.device)[:, None], torch.zeros_like(state), state)
        out = TemporalOutput(self._context(s, h))
        return out, self.cell(self.embed(s), h)

    def forward_sequence(
        self, tokens: Tensor, chunk: dict[str, Tensor], encoder: nn.Module
    ) -> TemporalOutput:
        c, length = tokens.shape[:2]
        mean, std = split_tokens(tokens, self.grid)  # [C,L,C_s,H,W]
        s = self._sampled(mean, std)
        first = chunk["first"].clone()
        first[:, 0] = True
        embedded = self.embed(s.flatten(0, 1)).unflatten(0, (c, length))
        h = self.initial_state(c, tokens)
        hs, nexts = [], []
        for j in range(length):
            h = torch.where(first[:, j, None], torch.zeros_like(h), h)
            hs.append(h)
            h = self.cell(embedded[:, j], h)
            nexts.append(h)
        hidden = torch.stack(hs, dim=1)  # h_t, [C,L,D_h]
        context = torch.cat([s.flatten(2), hidden], dim=2).unsqueeze(2)  # [C,L,1,d']
        loss_mask = chunk["mask"]
        if self.loss_frames == "windows" and "window" in chunk:
            loss_mask = loss_mask & chunk["window"]
        info: dict[str, Any] = {
            "mean": mean,
            "std": std,
            "sample": s,
            "hidden": hidden,
            "loss_mask": loss_mask,
        }
        if self.predict:
            info.update(self._predictions(torch.stack(nexts, dim=1), chunk, first, loss_mask))
        return TemporalOutput(context, info)

    def _predictions(
        self, h_next: Tensor, chunk: dict[str, Tensor], first: Tensor, loss_mask: Tensor
    ) -> dict:
        """U_φ(h_{t+1}, a_t) against sg[E_ξ(X_{t+1})], aligned at t; ``pred_mask`` marks the
        loss frames t whose next frame is real and of the same episode (E_ξ runs on those
        next frames only)."""
        assert self.predictor is not None and self.target is not None
        c, length = h_next.shape[:2]
        action = chunk["action_interval"].to(h_next.dtype)
        raw = self.predictor(torch.cat([h_next, action], dim=2))
        raw = raw.view(c, length, 2, self.channels, *self.grid)
        pred_mean, pred_std = raw[:, :, 0], F.softplus(raw[:, :, 1]) + self.min_std
        mask = chunk["mask"]
        valid = torch.zeros_like(mask)
        valid[:, :-1] = mask[:, 1:] & ~first[:, 1:]
        valid &= loss_mask
        t_mean = pred_mean.new_zeros(pred_mean.shape)
        t_std = pred_std.new_ones(pred_std.shape)
        nxt = torch.nonzero(valid.flatten()).squeeze(1)
        if len(nxt):
            flat_next = nxt + 1  # frame t+1 of the same chunk (t < L - 1 where valid)
            image = chunk["image"].flatten(0, 1)[flat_next]
            image = image.float().div_(255.0) if image.dtype == torch.uint8 else image
            ego = chunk["ego"].flatten(0, 1)[flat_next]
            with torch.no_grad():  # sg[E_ξ(X_{t+1})]
                tm, ts = split_tokens(self.target(image, ego), self.grid)
            t_mean = t_mean.flatten(0, 1).index_copy(0, nxt, tm).view_as(pred_mean)
            t_std = t_std.flatten(0, 1).index_copy(0, nxt, ts).view_as(pred_std)
        return {
            "pred_mean": pred_mean,
            "pred_std": pred_std,
            "target_mean": t_mean.detach(),
            "target_std": t_std.detach(),
            "pred_mask": valid,
        }

    def training_stats(self) -> dict[str, float]:
        return {"tau": self.tau_now} if self.target is not None else {}
