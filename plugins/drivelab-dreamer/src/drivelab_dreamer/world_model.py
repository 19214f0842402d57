"""The world model's heads and loss (Think2Drive Eq. 2-4; DreamerV3 Sec. 2).

L(θ) = E_q Σ_t (β_pred L_pred + β_dyn L_dyn + β_rep L_rep), averaged over the batch here, with

    L_pred = -ln p(x_t | z_t, h_t) - ln p(r_t | z_t, h_t) - ln p(c_t | z_t, h_t)
    L_dyn  = max(free, KL[sg(q(z_t | h_t, x_t)) || p(z_t | h_t)])
    L_rep  = max(free, KL[q(z_t | h_t, x_t) || sg(p(z_t | h_t))])

- x_t: the BEV masks (independent Bernoulli per pixel and channel, BCE summed over the image,
  Think2Drive Sec. 3) and the vector inputs (symlog MSE summed over dims, DreamerV3);
- r_t: symlog two-hot cross-entropy (``reward_scale`` multiplies it: 1 in DreamerV3, 10 in
  the Think2Drive reproduction's CARLA config);
- c_t = 1 - terminal_t, Bernoulli (BCE);
- the KL is summed over the G latent variables, *then* clipped at ``free`` (1 nat) per step.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from drivelab_dreamer.dists import bins, categorical_kl, symlog, twohot_loss
from drivelab_dreamer.networks import BEVDecoder, bce_sum, head


def kl_losses(post: Tensor, prior: Tensor, free: float) -> tuple[Tensor, Tensor, Tensor]:
    """(L_dyn, L_rep, raw KL) per step ``[...]`` from ``[..., G, K]`` probabilities: the KL
    summed over latents, then clipped below at ``free``; stop-gradients as Eq. 3."""
    dyn = categorical_kl(post.detach(), prior)
    rep = categorical_kl(post, prior.detach())
    return dyn.clamp(min=free), rep.clamp(min=free), dyn.detach()


class Heads(nn.Module):
    """Reward, continuation and decoder heads p(r|h,z), p(c|h,z), p(x|h,z)."""

    def __init__(
        self,
        feat: int,
        units: int,
        layers: int,
        bev_channels: int,
        bev_size: int,
        multiplier: int,
        vector_dim: int,
        num_bins: int = 255,
    ):
        super().__init__()
        self.reward = head(feat, units, layers, num_bins, zero=True)
        self.cont = head(feat, units, layers, 1)
        self.bev = BEVDecoder(feat, bev_channels, bev_size, multiplier) if bev_channels else None
        self.vector = head(feat, units, layers, vector_dim) if vector_dim else None
        self.register_buffer("bins", bins(num_bins), persistent=False)

    def loss(
        self,
        feat: Tensor,
        bev: Tensor | None,
        vector: Tensor | None,
        reward: Tensor,
        terminal: Tensor,
        reward_scale: float = 1.0,
    ) -> dict[str, Tensor]:
        """Per-step negative log-likelihoods ``[N]`` of every head."""
        out = {
            "reward": twohot_loss(self.reward(feat), reward, self.bins) * float(reward_scale),
            "cont": F.binary_cross_entropy_with_logits(
                self.cont(feat).squeeze(-1), 1.0 - terminal.float(), reduction="none"
            ),
        }
        if self.bev is not None and bev is not None:
            out["bev"] = bce_sum(self.bev(feat), bev)
        if self.vector is not None and vector is not None:
            out["vector"] = ((self.vector(feat) - symlog(vector)) ** 2).sum(-1)
        return out
