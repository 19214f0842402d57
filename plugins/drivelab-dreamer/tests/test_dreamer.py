"""Think2Drive's DreamerV3 (plugins/drivelab-dreamer): the equations, each able to fail."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from drivelab.errors import CompositionError
from drivelab_dreamer.actions import DEFAULT_TABLE, action_table, nearest_index
from drivelab_dreamer.behaviour import ReturnNorm, lambda_returns, trajectory_weights
from drivelab_dreamer.dists import (
    bins,
    categorical_kl,
    straight_through,
    symexp,
    symlog,
    twohot,
    twohot_loss,
    twohot_mean,
    unimix_probs,
)
from drivelab_dreamer.encoder import BEVStateEncoder
from drivelab_dreamer.planner import DreamerPlanner
from drivelab_dreamer.world_model import kl_losses

TINY = dict(deter=16, stoch=4, classes=4, rssm_hidden=16, units=16, layers=1, num_bins=15)


def tiny(**kw):
    enc = BEVStateEncoder(channels=3, size=8, previous=2, multiplier=4, units=8)
    args = {**TINY, "batch_size": 3, "sequence_length": 5, "imagination_horizon": 4, **kw}
    planner = DreamerPlanner(in_dim=enc.out_dim, **args)
    planner.bind_encoder(enc)
    return enc, planner


def seq_batch(planner, b=3, t=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    first = torch.zeros(b, t, dtype=torch.bool)
    first[:, 0] = True
    first[0, 3] = True
    terminal = torch.zeros(b, t, dtype=torch.bool)
    terminal[1, 4] = True
    idx = torch.randint(0, planner.n_actions, (b, t), generator=g)
    action = planner.table[idx] * (~first)[..., None]
    return {
        "obs": {
            "bev": torch.randint(0, 2, (b, t, 3, 8, 8), generator=g).to(torch.uint8) * 255,
            "ego_history": torch.randn(b, t, 6, generator=g),
            "ego": torch.randn(b, t, 5, generator=g),
            "goal": torch.randn(b, t, 5, generator=g),
        },
        "action": action,
        "reward": torch.randn(b, t, generator=g),
        "terminal": terminal,
        "first": first,
    }


def features_of(enc):
    def features(obs):
        return enc(**{f: obs[f] for f in enc.reads}), obs["goal"], obs["ego"]

    return features


def test_symlog_symexp_invert():
    x = torch.tensor([-1e6, -123.4, -1.0, -1e-4, 0.0, 1e-4, 0.5, 7.0, 1e5], dtype=torch.float64)
    assert torch.allclose(symexp(symlog(x)), x, rtol=1e-12, atol=1e-12)
    assert torch.allclose(symlog(symexp(x.clamp(-30, 30))), x.clamp(-30, 30), rtol=1e-9)
    assert symlog(torch.tensor(math.e - 1)).item() == pytest.approx(1.0)


def test_twohot_encodes_and_decodes_exactly():
    b = bins(255).double()
    y = torch.tensor([-5.0, -0.3, 0.0, 0.123, 3.7, 19.99, 20.0], dtype=torch.float64)
    w = twohot(y, b)
    assert torch.allclose(w.sum(-1), torch.ones(len(y), dtype=torch.float64))
    assert ((w > 0).sum(-1) <= 2).all()
    assert torch.allclose((w * b).sum(-1), y, atol=1e-12)
    # a head whose softmax is exactly the two-hot of symlog(x) decodes to x
    x = torch.tensor([-1234.5, -2.0, 0.0, 0.5, 42.0], dtype=torch.float64)
    logits = twohot(symlog(x), b).clamp_min(1e-300).log()
    assert torch.allclose(twohot_mean(logits, b), x, rtol=1e-9)


def test_twohot_loss_is_minimal_at_the_target():
    b = bins(41)
    target = torch.tensor([2.5])
    good = twohot(symlog(target), b).clamp_min(1e-8).log()
    other = twohot(symlog(torch.tensor([9.0])), b).clamp_min(1e-8).log()
    assert twohot_loss(good, target, b) < twohot_loss(other, target, b)


def test_unimix_keeps_every_class_above_its_floor():
    logits = torch.tensor([[50.0, -50.0, -50.0, -50.0], [0.0, 0.0, -1e4, 1e4]])
    p = unimix_probs(logits, 0.01)
    assert (p >= 0.01 / 4 - 1e-9).all()
    assert torch.allclose(p.sum(-1), torch.ones(2))
    assert (unimix_probs(logits, 0.0)[0, 1:] < 1e-20).all()  # without unimix they vanish


def test_straight_through_is_onehot_forward_with_the_probabilities_gradient():
    torch.manual_seed(0)
    logits = torch.randn(6, 4, 5, requires_grad=True)
    probs = logits.softmax(-1)
    sample = straight_through(probs)
    hard = F.one_hot(sample.detach().argmax(-1), 5).float()
    assert torch.allclose(sample.detach(), hard, atol=1e-6)  # one-hot up to rounding
    weights = torch.randn(6, 4, 5)
    (g_st,) = torch.autograd.grad((sample * weights).sum(), logits, retain_graph=True)
    (g_p,) = torch.autograd.grad((probs * weights).sum(), logits)
    assert torch.allclose(g_st, g_p)


def test_free_bits_clip_after_summing_over_latents_per_step():
    # 4 latents, each with KL 0.3 nat: summed 1.2 > 1 (kept); a per-latent clip would give 4
    p = torch.tensor([[0.9, 0.1]]).expand(4, 2)
    q_small = torch.tensor([0.9 - 0.5, 0.1 + 0.5])
    per_latent = (p[0] * (p[0].log() - q_small.log())).sum()
    post = p[None].clone()
    prior = q_small.expand(1, 4, 2).clone()
    dyn, rep, raw = kl_losses(post, prior, free=1.0)
    assert raw.item() == pytest.approx(4 * per_latent.item(), rel=1e-5)
    expect = max(1.0, 4 * per_latent.item())
    assert dyn.item() == pytest.approx(expect, rel=1e-5) and rep.item() == dyn.item()
    # two steps: one under the free bits (clipped to 1), one over (kept): clipped per step
    post2 = torch.stack([prior[0], post[0]])
    prior2 = torch.stack([prior[0], prior[0]])
    dyn2, _, _ = kl_losses(post2, prior2, free=1.0)
    assert dyn2.tolist() == pytest.approx([1.0, expect], rel=1e-5)


def test_no_gradient_from_dyn_into_posterior_nor_from_rep_into_prior():
    post_logits = torch.randn(3, 4, 5, requires_grad=True)
    prior_logits = torch.randn(3, 4, 5, requires_grad=True)
    post, prior = post_logits.softmax(-1), prior_logits.softmax(-1)
    dyn, rep, _ = kl_losses(post, prior, free=0.0)

    def grads(loss):
        out = torch.autograd.grad(
            loss, [post_logits, prior_logits], retain_graph=True, allow_unused=True
        )
        return [0.0 if g is None else g.abs().max().item() for g in out]

    g_post, g_prior = grads(dyn.sum())
    assert g_post == 0 and g_prior > 0
    g_post, g_prior = grads(rep.sum())
    assert g_prior == 0 and g_post > 0


def test_categorical_kl_matches_torch():
    p = torch.randn(2, 3, 6).softmax(-1)
    q = torch.randn(2, 3, 6).softmax(-1)
    want = torch.distributions.kl_divergence(
        torch.distributions.Categorical(probs=p), torch.distributions.Categorical(probs=q)
    ).sum(-1)
    assert torch.allclose(categorical_kl(p, q), want, atol=1e-6)


def test_lambda_return_against_a_hand_computation():
    g, lam = 0.9, 0.5
    r = torch.tensor([[0.0], [1.0], [2.0], [3.0]])  # r at arriving at s_0..s_3
    c = torch.tensor([[1.0], [1.0], [0.0], [1.0]])  # s_2 is terminal
    v = torch.tensor([[10.0], [20.0], [30.0], [40.0]])
    # R_2 = r3 + g c3 v3 = 3 + 0.9*40 = 39
    # R_1 = r2 + g c2 (...) = 2 (c2 = 0)
    # R_0 = r1 + g c1 ((1-lam) v1 + lam R_1) = 1 + 0.9 (10 + 1) = 10.9
    out = lambda_returns(r, c, v, g, lam)[:, 0]
    assert out.tolist() == pytest.approx([10.9, 2.0, 39.0])
    w = trajectory_weights(c, g)[:, 0]
    assert w.tolist() == pytest.approx([1.0, 0.9, 0.0, 0.0])


def test_return_scale_never_falls_below_one():
    norm = ReturnNorm(decay=0.5)
    norm.update(torch.full((100,), 3.0))  # zero range
    assert norm.scale().item() == 1.0
    norm.update(torch.linspace(0, 0.1, 100))
    assert norm.scale().item() == 1.0
    for _ in range(20):
        norm.update(torch.linspace(-50, 50, 101))
    assert norm.scale().item() == pytest.approx(90.0, rel=1e-3)  # P95 - P5 of the range


def test_action_table_is_thirty_pairs_and_refuses_entries_outside_range():
    t = action_table(None)
    assert tuple(t.shape) == (30, 2) and t.abs().max() <= 1.0
    assert [0.0, 0.0] in DEFAULT_TABLE
    assert torch.equal(nearest_index(t, t), torch.arange(30))
    with pytest.raises(CompositionError, match="in \\[-1, 1\\]"):
        action_table([[0.0, 0.0], [1.5, 0.0]])


def test_imagination_horizon_zero_is_refused():
    with pytest.raises(CompositionError, match="imagination_horizon=0"):
        tiny(imagination_horizon=0)


def test_observe_resets_the_state_at_first():
    torch.manual_seed(0)
    enc, planner = tiny()
    rssm = planner.rssm
    embed = torch.randn(2, 6, enc.out_dim)
    a = torch.zeros(2, 6, planner.n_actions)
    first = torch.zeros(2, 6, dtype=torch.bool)
    first[:, 0] = True
    first[1, 3] = True
    roll = rssm.observe(embed, a, first)
    # row 1 at step 3 equals a fresh rollout's start (later steps draw other samples)
    fresh = rssm.observe(embed[1:, 3:], a[1:, 3:], first[1:, 3:])
    assert torch.allclose(roll["h"][1, 3], fresh["h"][0, 0], atol=1e-6)
    assert torch.allclose(roll["post"][1, 3], fresh["post"][0, 0], atol=1e-6)
    assert not torch.allclose(roll["h"][0, 3], fresh["h"][0, 0])


def _params(m):
    return {n: p.detach().clone() for n, p in m.named_parameters()}


def test_update_trains_every_part_and_the_slow_critic_follows_by_its_rate():
    torch.manual_seed(0)
    enc, planner = tiny(slow_critic_rate=0.25)
    groups = planner.optimizer_groups()
    opts = {
        name: torch.optim.Adam(g[0] + (list(enc.parameters()) if name == "model" else []), lr=g[1])
        for name, g in groups.items()
    }
    # make the critic non-trivial first, so the slow copy differs from it
    with torch.no_grad():
        for p in planner.critic.parameters():
            p.add_(0.1 * torch.randn_like(p))
    slow_before = _params(planner.slow_critic)
    before = {k: _params(getattr(planner, k)) for k in ("rssm", "actor", "critic", "heads")}
    enc_before = _params(enc)
    logs = planner.update(seq_batch(planner), features_of(enc), opts, lambda loss: loss.backward())
    for k, old in before.items():
        moved = any(not torch.equal(p, old[n]) for n, p in getattr(planner, k).named_parameters())
        assert moved, k
    assert any(not torch.equal(p, enc_before[n]) for n, p in enc.named_parameters())
    for n, p in planner.slow_critic.named_parameters():
        critic = dict(planner.critic.named_parameters())[n]
        assert torch.allclose(p, slow_before[n] + 0.25 * (critic - slow_before[n]), atol=1e-6)
    for key in ("wm_loss", "kl", "imagined_return", "actor_loss", "critic_loss", "wm_bev"):
        assert torch.isfinite(logs[key]), key
    assert int(planner.grad_steps) == 1


def test_world_model_loss_sends_no_gradient_into_actor_or_critic():
    enc, planner = tiny()
    loss, _, _ = planner.world_model_loss(seq_batch(planner), features_of(enc))
    loss.backward()
    assert all(p.grad is None for p in planner.actor.parameters())
    assert all(p.grad is None for p in planner.critic.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())


def test_actor_loss_sends_no_gradient_into_the_world_model():
    enc, planner = tiny()
    _, roll, _ = planner.world_model_loss(seq_batch(planner), features_of(enc))
    feats, acts = planner.imagine(
        roll["h"].detach().flatten(0, 1), roll["z"].detach().flatten(0, 1)
    )
    actor, critic, _ = planner.behaviour_losses(feats, acts, torch.ones(feats.shape[1]))
    (actor + critic).backward()
    assert all(p.grad is None for p in planner.rssm.parameters())
    assert all(p.grad is None for p in planner.heads.parameters())
    assert any(p.grad is not None for p in planner.actor.parameters())


def test_reset_brick_reinitialises_only_the_named_parts_and_their_moments():
    torch.manual_seed(0)
    enc, planner = tiny(reset_every=1, reset_parts=["actor"])
    groups = planner.optimizer_groups()
    opts = {n: torch.optim.Adam(g[0], lr=1e-2) for n, g in groups.items()}
    planner.update(seq_batch(planner), features_of(enc), opts, lambda loss: loss.backward())
    last = planner.actor[-1]
    # the reset actor's output layer is back to its initialisation (std 0.01, zero bias)
    assert torch.equal(last.bias, torch.zeros_like(last.bias)) and last.weight.std() < 0.02
    assert not any(p in opts["actor"].state for p in planner.actor.parameters())
    assert any(p in opts["critic"].state for p in planner.critic.parameters())
    with pytest.raises(CompositionError, match="reset_parts"):
        tiny(reset_parts=["decoder"])


def test_act_step_resets_rows_that_start_and_returns_table_actions():
    torch.manual_seed(0)
    enc, planner = tiny()
    obs = {k: v[:2, 0] for k, v in seq_batch(planner)["obs"].items()}
    ctx = enc(**{f: obs[f] for f in enc.reads})
    state = planner.initial_state(2)
    a1, s1 = planner.act_step(
        ctx, obs["goal"], obs["ego"], state, torch.ones(2, dtype=torch.bool), True
    )
    assert all(any(torch.equal(row, t) for t in planner.table) for row in a1)
    a2, s2 = planner.act_step(ctx, obs["goal"], obs["ego"], s1, torch.tensor([True, False]), True)
    # the row that starts again equals the first call; the other carried its state
    assert torch.allclose(s2["h"][0], s1["h"][0]) and not torch.allclose(s2["h"][1], s1["h"][1])
    one_hot = F.one_hot(nearest_index(planner.table, a1), planner.n_actions).float()
    assert torch.equal(s1["a"], one_hot)


def test_sample_index_draws_the_categorical():
    from drivelab_dreamer.dists import sample_index

    torch.manual_seed(0)
    p = torch.tensor([0.1, 0.0, 0.6, 0.3])
    idx = sample_index(p.expand(200_000, 4))
    freq = torch.bincount(idx, minlength=4).float() / len(idx)
    assert torch.allclose(freq, p, atol=0.005)
