"""DreamerV3's output transforms and distributions (Hafner et al. 2023, "Mastering Diverse
Domains through World Models", Sec. 2-3; Think2Drive Eq. 2-6 use them unchanged).

- symlog(x) = sign(x) ln(|x| + 1) and its inverse symexp(x) = sign(x)(exp(|x|) - 1);
- two-hot: a scalar y in symlog space spread over its two nearest of K equal bins b_k, with
  weights that make sum_k w_k b_k = y exactly; a head's prediction decodes as
  symexp(sum_k softmax(l)_k b_k) and trains by cross-entropy to the two-hot target;
- discrete latents: G categoricals of K classes, each mixed with 1 % uniform (``unimix``) so no
  class falls below 0.01/K and the KL stays bounded; sampled straight-through:
  onehot + p - sg(p), a one-hot forward whose gradient is the probabilities';
- KL between two such latents, summed over the G variables (free bits clip the sum per step,
  drivelab_dreamer.world_model).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def symlog(x: Tensor) -> Tensor:
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(x: Tensor) -> Tensor:
    return torch.sign(x) * torch.expm1(torch.abs(x))


def bins(num: int = 255, low: float = -20.0, high: float = 20.0) -> Tensor:
    """K equally spaced bins in symlog space (DreamerV3: 255 over [-20, 20])."""
    if int(num) < 2:
        raise ValueError(f"two-hot needs at least 2 bins, got {num}")
    return torch.linspace(float(low), float(high), int(num))


def twohot(y: Tensor, b: Tensor) -> Tensor:
    """``[..., K]`` two-hot weights of ``y`` (already in bin space) over the bins ``b``;
    values outside the range go to the end bin."""
    y = y.clamp(float(b[0]), float(b[-1]))
    upper = torch.searchsorted(b, y.contiguous(), right=True).clamp(1, len(b) - 1)
    lower = upper - 1
    lo, hi = b[lower], b[upper]
    w_hi = (y - lo) / (hi - lo)
    out = torch.zeros(*y.shape, len(b), dtype=y.dtype, device=y.device)
    out.scatter_(-1, lower.unsqueeze(-1), (1.0 - w_hi).unsqueeze(-1))
    out.scatter_add_(-1, upper.unsqueeze(-1), w_hi.unsqueeze(-1))
    return out


def twohot_mean(logits: Tensor, b: Tensor) -> Tensor:
    """The head's prediction symexp(E_softmax[b]) ``[...]``."""
    return symexp((logits.softmax(-1) * b).sum(-1))


def twohot_loss(logits: Tensor, target: Tensor, b: Tensor) -> Tensor:
    """Cross-entropy -twohot(symlog(target)) . log softmax(logits), ``[...]``."""
    return -(twohot(symlog(target), b) * logits.log_softmax(-1)).sum(-1)


def unimix_probs(logits: Tensor, unimix: float) -> Tensor:
    """(1 - u) softmax(logits) + u / K over the last dim: every class keeps >= u / K."""
    probs = logits.softmax(-1)
    if unimix > 0:
        probs = (1.0 - unimix) * probs + unimix / probs.shape[-1]
    return probs


def sample_index(probs: Tensor) -> Tensor:
    """One class per row of ``probs [..., K]`` by the inverse CDF of one uniform draw (the
    same distribution as torch.multinomial, whose exponential draws per class cost 11 % of a
    world-model step on this CPU)."""
    u = torch.rand(*probs.shape[:-1], 1, dtype=probs.dtype, device=probs.device)
    idx = (probs.detach().cumsum(-1) < u).sum(-1)
    return idx.clamp_(max=probs.shape[-1] - 1)


def straight_through(probs: Tensor) -> Tensor:
    """A one-hot sample of ``probs [..., K]`` with the probabilities' gradient."""
    onehot = F.one_hot(sample_index(probs), probs.shape[-1]).to(probs.dtype)
    return onehot + probs - probs.detach()


def categorical_kl(p: Tensor, q: Tensor) -> Tensor:
    """KL(p || q) of ``[..., G, K]`` categoricals, summed over the G variables -> ``[...]``."""
    return (p * (p.log() - q.log())).sum((-1, -2))
