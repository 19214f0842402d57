"""Actor-critic learning in imagination (Think2Drive Eq. 5-6; DreamerV3 Sec. 3).

- λ-return over an imagined trajectory s_0..s_H: R_H = v_H and
  R_t = r_{t+1} + γ c_{t+1} ((1 - λ) v_{t+1} + λ R_{t+1});
- weights w_t = Π_{k<=t} (γ c_k) / γ (a dreamt termination stops later steps counting);
- critic (Eq. 5): two-hot cross-entropy of p_ψ(. | sg(s_t)) to sg(R_t), plus the same toward
  the slow critic's prediction (``slow_reg``), the slow critic an EMA of ψ;
- actor (Eq. 6, REINFORCE for the discrete action table): -w_t (ln π(a_t|s_t) sg((R_t - v_t)
  / max(1, S)) + β_en H[π(.|s_t)]), S the decaying mean (``decay``) of the batch's
  P95 - P5 range of returns, so small returns are never scaled up.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def lambda_returns(reward: Tensor, cont: Tensor, value: Tensor, gamma: float, lam: float) -> Tensor:
    """``reward, cont, value [H+1, N]`` (index 0 the start; reward/cont at t are those of
    arriving at s_t) -> R_0..R_{H-1} ``[H, N]``."""
    horizon = value.shape[0] - 1
    if horizon < 1:
        raise ValueError("λ-returns need an imagination horizon of at least 1")
    out = []
    ret = value[-1]
    for t in reversed(range(horizon)):
        ret = reward[t + 1] + gamma * cont[t + 1] * ((1.0 - lam) * value[t + 1] + lam * ret)
        out.append(ret)
    return torch.stack(out[::-1])


def trajectory_weights(cont: Tensor, gamma: float) -> Tensor:
    """w_t = Π_{k<=t} (γ c_k) / γ for ``cont [H+1, N]`` -> ``[H+1, N]``."""
    return torch.cumprod(gamma * cont, 0) / gamma


class ReturnNorm(nn.Module):
    """S: EMAs of the returns' ``low``/``high`` percentiles; :meth:`scale` = max(1, hi - lo)."""

    def __init__(self, decay: float = 0.99, low: float = 0.05, high: float = 0.95):
        super().__init__()
        if not 0.0 <= decay < 1.0 or not 0.0 <= low < high <= 1.0:
            raise ValueError("return norm needs 0 <= decay < 1 and 0 <= low < high <= 1")
        self.decay, self.low, self.high = float(decay), float(low), float(high)
        self.register_buffer("lo", torch.zeros(()))
        self.register_buffer("hi", torch.zeros(()))
        self.register_buffer("seen", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def update(self, returns: Tensor) -> None:
        flat = returns.detach().flatten().float()
        q = torch.quantile(flat, flat.new_tensor([self.low, self.high]))
        if not bool(self.seen):
            self.lo.copy_(q[0])
            self.hi.copy_(q[1])
            self.seen.fill_(True)
        else:
            self.lo.mul_(self.decay).add_((1 - self.decay) * q[0])
            self.hi.mul_(self.decay).add_((1 - self.decay) * q[1])

    def scale(self) -> Tensor:
        return torch.clamp(self.hi - self.lo, min=1.0)
