"""The closed forms BYOL-Drive is built on (Sec. 3.2, 4.1, 4.2), each a function a test checks.

- reparameterised sample s = μ + σ ⊙ ε, ε ~ N(0, I) (Sec. 4.1.1);
- 2-Wasserstein distance between diagonal Gaussians, W2² = ‖μ1 − μ2‖² + ‖σ1 − σ2‖²
  (the closed form for commuting covariances; L_pred, Sec. 4.2);
- the EMA target update ξ ← τ ξ + (1 − τ) θ (Sec. 3.2) with BYOL's cosine schedule of τ
  toward 1, τ_k = 1 − (1 − τ_base)(cos(π k / K) + 1) / 2 (Grill et al. 2020, Sec. 3.2).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import Tensor


def reparameterise(mean: Tensor, std: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """s = μ + σ ⊙ ε with ε ~ N(0, I): a sample that back-propagates into μ and σ."""
    eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    return mean + std * eps


def w2_squared(mean1: Tensor, std1: Tensor, mean2: Tensor, std2: Tensor, dims: int) -> Tensor:
    """Squared 2-Wasserstein distance between diagonal Gaussians, summed over the last
    ``dims`` dimensions (one Gaussian per cell of the state matrix): ``[...]``."""
    axes = tuple(range(-dims, 0))
    return ((mean1 - mean2) ** 2 + (std1 - std2) ** 2).sum(dim=axes)


def tau_schedule(tau_base: float, progress: float, schedule: str = "cosine") -> float:
    """τ at ``progress`` = k / K in [0, 1]: BYOL's cosine ramp from τ_base to 1, or constant."""
    if schedule == "constant":
        return float(tau_base)
    if schedule != "cosine":
        raise ValueError(f"tau schedule must be 'cosine' or 'constant', got {schedule!r}")
    p = min(max(float(progress), 0.0), 1.0)
    return 1.0 - (1.0 - float(tau_base)) * (math.cos(math.pi * p) + 1.0) / 2.0


@torch.no_grad()
def ema_update(target: Iterable[Tensor], online: Iterable[Tensor], tau: float) -> None:
    """ξ ← τ ξ + (1 − τ) θ, in place, parameter by parameter."""
    t, o = list(target), list(online)
    if len(t) != len(o):
        raise ValueError(f"EMA over {len(t)} target and {len(o)} online tensors")
    if t:
        torch._foreach_mul_(t, tau)
        torch._foreach_add_(t, o, alpha=1.0 - tau)
