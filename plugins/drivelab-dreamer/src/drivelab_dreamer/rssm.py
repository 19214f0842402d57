"""The recurrent state-space model (Think2Drive Eq. 2; DreamerV3 Sec. 2):

    sequence model     h_t = f(h_{t-1}, z_{t-1}, a_{t-1})      (a LayerNorm GRU)
    encoder            z_t ~ q(z_t | h_t, x_t)                 (posterior, from the embedding)
    dynamics predictor z^_t ~ p(z^_t | h_t)                    (prior)

z is G categoricals of K classes (unimix, straight-through samples: drivelab_dreamer.dists).
An episode start (``first``) resets h to the learned initial state tanh(h0) and zeroes z and a.
The prior over a whole sequence is one batched call after the recurrence, since only the
posterior feeds the next step.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from drivelab_dreamer.dists import straight_through, unimix_probs
from drivelab_dreamer.networks import LayerNormGRUCell, dense, head


class RSSM(nn.Module):
    def __init__(
        self,
        embed: int,
        actions: int,
        deter: int = 256,
        stoch: int = 32,
        classes: int = 32,
        hidden: int = 256,
        unimix: float = 0.01,
    ):
        super().__init__()
        self.deter, self.stoch, self.classes = int(deter), int(stoch), int(classes)
        self.actions, self.unimix = int(actions), float(unimix)
        self.img_in = dense(self.stoch * self.classes + self.actions, int(hidden), 1)
        self.gru = LayerNormGRUCell(int(hidden), self.deter)
        self.prior_net = head(self.deter, int(hidden), 1, self.stoch * self.classes)
        self.post_net = head(self.deter + int(embed), int(hidden), 1, self.stoch * self.classes)
        self.h0 = nn.Parameter(torch.zeros(self.deter))

    @property
    def feat_dim(self) -> int:
        return self.deter + self.stoch * self.classes

    def initial(self, n: int) -> dict[str, Tensor]:
        like = self.h0
        return {
            "h": torch.tanh(self.h0).expand(n, -1),
            "z": like.new_zeros(n, self.stoch * self.classes),
            "a": like.new_zeros(n, self.actions),
        }

    def probs(self, logits: Tensor) -> Tensor:
        """``[..., G*K]`` logits -> ``[..., G, K]`` unimix probabilities."""
        return unimix_probs(logits.unflatten(-1, (self.stoch, self.classes)), self.unimix)

    def sample(self, probs: Tensor, mode: bool = False) -> Tensor:
        """A straight-through one-hot sample (or the mode), flattened ``[..., G*K]``."""
        if mode:
            z = F.one_hot(probs.argmax(-1), self.classes).to(probs.dtype)
        else:
            z = straight_through(probs)
        return z.flatten(-2)

    def step(self, h: Tensor, z: Tensor, a: Tensor) -> Tensor:
        """h_t = f(h_{t-1}, z_{t-1}, a_{t-1})."""
        return self.gru(self.img_in(torch.cat([z, a], -1)), h)

    def reset(self, state: dict[str, Tensor], first: Tensor) -> dict[str, Tensor]:
        """Rows with ``first`` back to the initial state."""
        keep = (~first.bool()).to(state["h"].dtype)[:, None]
        init = self.initial(first.shape[0])
        return {k: state[k] * keep + init[k] * (1.0 - keep) for k in state}

    def posterior(self, h: Tensor, embed: Tensor) -> Tensor:
        return self.post_net(torch.cat([h, embed], -1))

    def prior(self, h: Tensor) -> Tensor:
        return self.prior_net(h)

    def observe(
        self, embed: Tensor, actions: Tensor, first: Tensor, state: dict[str, Tensor] | None = None
    ) -> dict[str, Tensor]:
        """Posterior rollout over ``[B, T]``: ``actions[:, t]`` is a_{t-1} (zeroed at ``first``).
        Returns h, z ``[B, T, .]`` and the posterior and prior logits ``[B, T, G*K]``."""
        b, t = embed.shape[:2]
        state = state or self.initial(b)
        hs, zs, posts = [], [], []
        for k in range(t):
            s = self.reset({"h": state["h"], "z": state["z"], "a": actions[:, k]}, first[:, k])
            h = self.step(s["h"], s["z"], s["a"])
            post = self.posterior(h, embed[:, k])
            z = self.sample(self.probs(post))
            hs.append(h)
            zs.append(z)
            posts.append(post)
            state = {"h": h, "z": z}
        h_all = torch.stack(hs, 1)
        return {
            "h": h_all,
            "z": torch.stack(zs, 1),
            "post": torch.stack(posts, 1),
            "prior": self.prior(h_all),
        }

    def imagine_step(self, h: Tensor, z: Tensor, a: Tensor) -> tuple[Tensor, Tensor]:
        """One dream step from (h, z) under action a: h' = f(h, z, a), z' ~ p(. | h')."""
        h = self.step(h, z, a)
        return h, self.sample(self.probs(self.prior(h)))
