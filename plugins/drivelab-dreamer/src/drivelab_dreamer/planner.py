"""The ``dreamer`` planner: Think2Drive's world model and its actor-critic (DreamerV3, Hafner
et al. 2023; Think2Drive Li et al. 2024, Sec. 3 Eq. 2-6).

One :meth:`DreamerPlanner.update` is one gradient step of each part, from a replayed batch of
B sequences of length T:

1. world model (drivelab_dreamer.world_model, Eq. 3-4): the encoder's embeddings e_t run the
   RSSM's posterior rollout (drivelab_dreamer.rssm), the heads score x_t, r_t, c_t, and the
   KL terms train the prior and regularise the posterior; one Adam step on the encoder, the
   RSSM and the heads;
2. imagination: from every posterior state (B x T starts, no gradient into the world model)
   the actor dreams ``imagination_horizon`` steps through the prior;
3. critic (Eq. 5) and actor (Eq. 6, REINFORCE over the discrete action table) on the dream
   (drivelab_dreamer.behaviour), each its own Adam step; the slow critic follows by EMA.

Acting keeps (h, z, a) per environment (:meth:`act_step`): h advances with the last latent and
action, z is the posterior of the new observation, and the actor picks a table row.

Defaults are DreamerV3's 2023 config (notes: the one easy to port to PyTorch): model Adam lr
1e-4, eps 1e-8, gradient clip 1000; actor and critic lr 3e-5, eps 1e-5, clip 100; β_pred 1,
β_dyn 0.5, β_rep 0.1, free bits 1; γ = 1 - 1/333, λ 0.95, horizon 15, entropy 3e-4, slow critic
rate 0.02 and regulariser 1, unimix 1 %, 255 bins; batch 16 x 64. The bricks (Think2Drive
Fig. 3) that live here: ``reset_every`` gradient steps, re-initialise ``reset_parts`` (actor,
critic and/or model: the RSSM and heads) and drop their optimiser moments (plasticity, as
Think2Drive's resetting; 0 = off). Every value is a YAML argument
(conf/model/planner/dreamer.yaml).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from drivelab.contracts import RecurrentActingPlanner
from drivelab.errors import CompositionError
from drivelab.schema import EGO_DIM, GOAL_DIM
from drivelab_dreamer.actions import action_table, nearest_index
from drivelab_dreamer.behaviour import ReturnNorm, lambda_returns, trajectory_weights
from drivelab_dreamer.dists import bins, sample_index, twohot_loss, twohot_mean, unimix_probs
from drivelab_dreamer.networks import head
from drivelab_dreamer.rssm import RSSM
from drivelab_dreamer.world_model import Heads, kl_losses

RESETTABLE = ("actor", "critic", "model")


class DreamerPlanner(RecurrentActingPlanner):
    """DreamerV3 on the embedding of drivelab_dreamer.encoder.BEVStateEncoder."""

    feature_group: ClassVar[str] = "model"

    def __init__(
        self,
        in_dim: int,
        goal_dim: int = GOAL_DIM,
        ego_dim: int = EGO_DIM,
        actions: Sequence[Sequence[float]] | None = None,
        deter: int = 256,
        stoch: int = 32,
        classes: int = 32,
        rssm_hidden: int = 256,
        units: int = 256,
        layers: int = 2,
        imagination_horizon: int = 15,
        gamma: float = 1.0 - 1.0 / 333.0,
        lam: float = 0.95,
        free_bits: float = 1.0,
        beta_pred: float = 1.0,
        beta_dyn: float = 0.5,
        beta_rep: float = 0.1,
        reward_scale: float = 1.0,
        entropy: float = 3e-4,
        slow_critic_rate: float = 0.02,
        slow_reg: float = 1.0,
        unimix: float = 0.01,
        num_bins: int = 255,
        return_decay: float = 0.99,
        model_lr: float = 1e-4,
        actor_lr: float = 3e-5,
        critic_lr: float = 3e-5,
        model_eps: float = 1e-8,
        ac_eps: float = 1e-5,
        model_clip: float = 1000.0,
        ac_clip: float = 100.0,
        batch_size: int = 16,
        sequence_length: int = 64,
        reset_every: int = 0,
        reset_parts: Sequence[str] = ("actor", "critic"),
    ):
        super().__init__()
        if int(imagination_horizon) < 1:
            raise CompositionError(
                f"model.planner.imagination_horizon={imagination_horizon}: the actor-critic "
                f"learns from imagined rollouts of at least 1 step (DreamerV3: 15)."
            )
        if int(sequence_length) < 2 or int(batch_size) < 1:
            raise CompositionError(
                f"model.planner: batch_size={batch_size} x sequence_length={sequence_length}; "
                f"the world model needs sequences of at least 2 steps."
            )
        bad = sorted(set(reset_parts) - set(RESETTABLE))
        if bad:
            raise CompositionError(f"model.planner.reset_parts {bad}: choose from {RESETTABLE}.")
        self.in_dim, self.goal_dim, self.ego_dim, self.horizon = int(in_dim), goal_dim, ego_dim, 0
        self.action_dim = 2
        self.register_buffer("table", action_table(actions), persistent=True)
        self.n_actions = int(self.table.shape[0])
        self.imagination_horizon = int(imagination_horizon)
        self.gamma, self.lam, self.free_bits = float(gamma), float(lam), float(free_bits)
        self.beta = (float(beta_pred), float(beta_dyn), float(beta_rep))
        self.reward_scale, self.entropy = float(reward_scale), float(entropy)
        self.slow_rate, self.slow_reg, self.unimix = (
            float(slow_critic_rate),
            float(slow_reg),
            unimix,
        )
        self.lrs = {"model": float(model_lr), "actor": float(actor_lr), "critic": float(critic_lr)}
        self.eps = {"model": float(model_eps), "actor": float(ac_eps), "critic": float(ac_eps)}
        self.clips = {"model": float(model_clip), "actor": float(ac_clip), "critic": float(ac_clip)}
        self.batch_size, self.sequence_length = int(batch_size), int(sequence_length)
        self.reset_every, self.reset_parts = int(reset_every), tuple(reset_parts)
        self._sizes = dict(units=int(units), layers=int(layers), bins=int(num_bins))
        self._rssm_args = dict(
            embed=self.in_dim,
            actions=self.n_actions,
            deter=deter,
            stoch=stoch,
            classes=classes,
            hidden=rssm_hidden,
            unimix=unimix,
        )
        self.rssm = RSSM(**self._rssm_args)
        self.actor = self._make_actor()
        self.critic = self._make_critic()
        self.slow_critic = self._make_critic().requires_grad_(False)
        self.slow_critic.load_state_dict(self.critic.state_dict())
        self.heads: Heads | None = None
        self._vector: Any = None
        self.retnorm = ReturnNorm(decay=return_decay)
        self.register_buffer("bins", bins(num_bins), persistent=False)
        self.register_buffer("grad_steps", torch.zeros((), dtype=torch.long))

    # ------------------------------------------------------------------ parts
    def _make_actor(self) -> nn.Module:
        s = self._sizes
        net = head(self.rssm.feat_dim, s["units"], s["layers"], self.n_actions)
        nn.init.normal_(net[-1].weight, std=0.01)  # DreamerV3's policy outscale 0.01
        nn.init.zeros_(net[-1].bias)
        return net

    def _make_critic(self) -> nn.Module:
        s = self._sizes
        return head(self.rssm.feat_dim, s["units"], s["layers"], s["bins"], zero=True)

    def bind_encoder(self, encoder: nn.Module) -> None:
        """Build the decoder heads for the encoder's inputs (BEV shape, vector width)."""
        missing = [
            a
            for a in ("bev_channels", "bev_size", "vector_dim", "vector")
            if not hasattr(encoder, a)
        ]
        if missing:
            raise CompositionError(
                f"the dreamer planner reconstructs its encoder's inputs and needs an encoder "
                f"that declares them (model/encoder=dreamer_bev); "
                f"'{getattr(encoder, 'plugin_name', type(encoder).__name__)}' lacks {missing}."
            )
        self._heads_args = (
            self.rssm.feat_dim,
            self._sizes["units"],
            self._sizes["layers"],
            encoder.bev_channels,
            encoder.bev_size,
            encoder.multiplier,
            encoder.vector_dim,
            self._sizes["bins"],
        )
        self.heads = Heads(*self._heads_args)
        self._vector = encoder.vector

    def optimizer_groups(self) -> dict[str, tuple[list[nn.Parameter], float, dict[str, float]]]:
        if self.heads is None:
            raise CompositionError("dreamer: bind_encoder(encoder) must run before training.")
        model = [*self.rssm.parameters(), *self.heads.parameters()]
        return {
            "model": (model, self.lrs["model"], {"eps": self.eps["model"]}),
            "actor": (list(self.actor.parameters()), self.lrs["actor"], {"eps": self.eps["actor"]}),
            "critic": (
                list(self.critic.parameters()),
                self.lrs["critic"],
                {"eps": self.eps["critic"]},
            ),
        }

    # ------------------------------------------------------------------ acting
    def initial_state(self, n: int) -> dict[str, Tensor]:
        return {k: v.clone() for k, v in self.rssm.initial(n).items()}

    def random_actions(self, n: int) -> Tensor:
        # drawn on the CPU, as the base class's: the same warm-up on any device
        idx = torch.randint(0, self.n_actions, (int(n),), device="cpu")
        return self.table[idx.to(self.table.device)]

    def policy(self, feat: Tensor) -> Tensor:
        """π(. | s) ``[..., A]`` with unimix."""
        return unimix_probs(self.actor(feat), float(self.unimix))

    def act_step(
        self,
        context: Tensor,
        goal: Tensor,
        ego: Tensor,
        state: dict[str, Tensor],
        first: Tensor,
        deterministic: bool,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        s = self.rssm.reset(state, first)
        h = self.rssm.step(s["h"], s["z"], s["a"])
        z = self.rssm.sample(self.rssm.probs(self.rssm.posterior(h, context[:, 0])), deterministic)
        probs = self.policy(torch.cat([h, z], -1))
        idx = probs.argmax(-1) if deterministic else sample_index(probs)
        a = F.one_hot(idx, self.n_actions).to(h.dtype)
        return self.table[idx], {"h": h, "z": z, "a": a}

    # ------------------------------------------------------------------ learning
    def world_model_loss(
        self, batch: dict[str, Any], features: Any
    ) -> tuple[Tensor, dict[str, Tensor], dict[str, Tensor]]:
        """Eq. 4 on a sequence batch: (loss, the posterior rollout, logs)."""
        assert self.heads is not None
        obs, first = batch["obs"], batch["first"].bool()
        b, t = first.shape
        flat = {k: v.flatten(0, 1) for k, v in obs.items()}
        context, _, _ = features(flat)
        embed = context[:, 0].unflatten(0, (b, t))
        onehot = F.one_hot(nearest_index(self.table, batch["action"]), self.n_actions).float()
        onehot = onehot * (~first)[..., None]
        roll = self.rssm.observe(embed, onehot, first)
        feat = torch.cat([roll["h"], roll["z"]], -1).flatten(0, 1)
        dyn, rep, kl = kl_losses(
            self.rssm.probs(roll["post"]), self.rssm.probs(roll["prior"]), self.free_bits
        )
        bev = flat["bev"].float() / 255.0 if "bev" in flat else None
        vector = self._vector(flat["ego_history"], flat["ego"], flat["goal"])
        terms = self.heads.loss(
            feat,
            bev,
            vector,
            batch["reward"].flatten(),
            batch["terminal"].flatten(),
            self.reward_scale,
        )
        pred = sum(terms.values())
        bp, bd, br = self.beta
        loss = (bp * pred + bd * dyn.flatten() + br * rep.flatten()).mean()
        logs = {f"wm_{k}": v.mean().detach() for k, v in terms.items()}
        logs.update(wm_loss=loss.detach(), kl=kl.mean(), dyn=dyn.mean().detach())
        return loss, roll, logs

    @torch.no_grad()
    def imagine(self, h: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """Dream ``imagination_horizon`` steps from (h, z): features ``[H+1, N, F]`` and the
        one-hot actions taken ``[H, N, A]``."""
        feats, acts = [torch.cat([h, z], -1)], []
        for _ in range(self.imagination_horizon):
            idx = sample_index(self.policy(feats[-1]))
            a = F.one_hot(idx, self.n_actions).to(h.dtype)
            h, z = self.rssm.imagine_step(h, z, a)
            feats.append(torch.cat([h, z], -1))
            acts.append(a)
        return torch.stack(feats), torch.stack(acts)

    def behaviour_losses(
        self, feats: Tensor, acts: Tensor, start_cont: Tensor
    ) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """(actor loss Eq. 6, critic loss Eq. 5, logs) on an imagined trajectory."""
        assert self.heads is not None
        with torch.no_grad():
            reward = twohot_mean(self.heads.reward(feats), self.bins)
            cont = (self.heads.cont(feats).squeeze(-1) > 0).float()
            cont[0] = start_cont
            value = twohot_mean(self.critic(feats), self.bins)
            ret = lambda_returns(reward, cont, value, self.gamma, self.lam)
            weight = trajectory_weights(cont, self.gamma)[:-1]
            self.retnorm.update(ret)
            scale = self.retnorm.scale()
            adv = (ret - value[:-1]) / scale
            slow = twohot_mean(self.slow_critic(feats[:-1]), self.bins)
        probs = self.policy(feats[:-1])
        logp = (probs.log() * acts).sum(-1)
        ent = -(probs * probs.log()).sum(-1)
        actor = -(weight * (logp * adv + self.entropy * ent)).mean()
        logits = self.critic(feats[:-1])
        critic = twohot_loss(logits, ret, self.bins) + self.slow_reg * twohot_loss(
            logits, slow, self.bins
        )
        critic = (weight * critic).mean()
        logs = {
            "imagined_return": ret[0].mean(),
            "return_scale": scale,
            "entropy": ent.mean().detach(),
            "value": value.mean(),
        }
        return actor, critic, logs

    def train_world_model(
        self, batch: dict[str, Any], features: Any, opt: Any, backward: Any
    ) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """Step 1 of :meth:`update`: Eq. 4 and one model optimiser step; (rollout, logs)."""
        wm, roll, logs = self.world_model_loss(batch, features)
        self._step(opt, wm, backward, self.clips["model"])
        return roll, logs

    def train_behaviour(
        self, roll: dict[str, Tensor], terminal: Tensor, optimizers: dict[str, Any], backward: Any
    ) -> dict[str, Tensor]:
        """Steps 2-3 of :meth:`update`: imagine from every posterior state, one actor and one
        critic step, the slow critic's EMA; the logs."""
        feats, acts = self.imagine(
            roll["h"].detach().flatten(0, 1), roll["z"].detach().flatten(0, 1)
        )
        actor, critic, logs = self.behaviour_losses(feats, acts, 1.0 - terminal.flatten().float())
        self._step(optimizers["actor"], actor, backward, self.clips["actor"])
        self._step(optimizers["critic"], critic, backward, self.clips["critic"])
        with torch.no_grad():
            for p, q in zip(self.slow_critic.parameters(), self.critic.parameters(), strict=True):
                p.lerp_(q, self.slow_rate)
        logs.update(actor_loss=actor.detach(), critic_loss=critic.detach())
        return logs

    def update(
        self, batch: dict[str, Any], features: Any, optimizers: dict[str, Any], backward: Any
    ) -> dict[str, Tensor]:
        roll, logs = self.train_world_model(batch, features, optimizers["model"], backward)
        logs.update(self.train_behaviour(roll, batch["terminal"], optimizers, backward))
        self.grad_steps += 1
        if self.reset_every and int(self.grad_steps) % self.reset_every == 0:
            self.reset_weights(optimizers)
        return logs

    @staticmethod
    def _step(opt: Any, loss: Tensor, backward: Any, clip: float) -> None:
        opt.zero_grad(set_to_none=True)
        backward(loss)
        params = [p for g in opt.param_groups for p in g["params"] if p.grad is not None]
        torch.nn.utils.clip_grad_norm_(params, clip)
        opt.step()

    def reset_weights(self, optimizers: dict[str, Any] | None = None) -> None:
        """Think2Drive's resetting brick: fresh weights for ``reset_parts`` (the model part:
        the RSSM and the heads, not the encoder) and no stale Adam moments for them."""
        fresh = {
            "actor": (self.actor, self._make_actor),
            "critic": (self.critic, self._make_critic),
            "model": (self.rssm, lambda: RSSM(**self._rssm_args)),
        }
        reset: list[nn.Module] = []
        with torch.no_grad():
            for part in self.reset_parts:  # only the named parts are built afresh
                module, make = fresh[part]
                module.load_state_dict(make().state_dict())
                reset.append(module)
                if part == "critic":
                    self.slow_critic.load_state_dict(self.critic.state_dict())
                if part == "model" and self.heads is not None:
                    self.heads.load_state_dict(Heads(*self._heads_args).state_dict())
                    reset.append(self.heads)
        stale = {id(p) for m in reset for p in m.parameters()}
        for opt in (optimizers or {}).values():
            state = getattr(opt, "optimizer", opt).state
            for p in [p for p in state if id(p) in stale]:
                del state[p]
