"""SAC's equations (drivelab_stf.sac) and the replay buffer (drivelab.rl.buffer)."""

from __future__ import annotations

import math

import pytest
import torch

from drivelab.rl.buffer import ReplayBuffer
from drivelab_stf.sac import SACPlanner, squashed_log_prob


def planner(**kw) -> SACPlanner:
    torch.manual_seed(0)
    args = dict(in_dim=6, goal_dim=2, ego_dim=2, hidden=[16, 16], batch_size=4)
    return SACPlanner(**{**args, **kw})


def states(b: int = 5) -> torch.Tensor:
    return torch.randn(b, 6 + 2 + 2)


def test_critic_target_is_min_of_target_twins_minus_entropy_term():
    p = planner(gamma=0.9)
    s_next = states()
    reward = torch.randn(5)
    term = torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0])
    torch.manual_seed(1)
    y = p.critic_target(reward, term, s_next)
    torch.manual_seed(1)  # the same a' ~ pi(.|s')
    a_next, logp = p.sample(s_next)
    q1, q2 = p.q(p.target_critics, s_next, a_next)
    soft_v = torch.minimum(q1, q2) - p.alpha * logp
    expected = reward + 0.9 * (1 - term) * soft_v
    torch.testing.assert_close(y, expected)
    # terminated rows do not bootstrap: y = r exactly
    torch.testing.assert_close(y[term.bool()], reward[term.bool()])
    # the twins differ, so the min is a real choice (and max would give another target)
    assert not torch.allclose(q1, q2)


def test_truncation_bootstraps_from_the_real_last_state():
    """Only `terminated` zeroes the bootstrap; a truncated transition keeps gamma * V(s')."""
    p = planner()
    reward = torch.zeros(3)
    torch.manual_seed(2)
    y = p.critic_target(reward, torch.zeros(3), states(3))
    assert (y != 0).all()


def test_critic_target_uses_the_target_networks_not_the_online_ones():
    p = planner()
    s_next = states()
    torch.manual_seed(3)
    before = p.critic_target(torch.zeros(5), torch.zeros(5), s_next)
    with torch.no_grad():  # moving the online critics leaves the target unchanged
        for c in p.critics.parameters():
            c.add_(1.0)
    torch.manual_seed(3)
    torch.testing.assert_close(p.critic_target(torch.zeros(5), torch.zeros(5), s_next), before)


def test_alpha_moves_toward_the_target_entropy():
    p = planner(init_log_alpha=0.0, target_entropy=-2.0)
    opt = torch.optim.SGD([p.log_alpha], lr=0.1)
    # entropy -logp = -5 < -2 (too deterministic): alpha must grow
    loss = p.alpha_loss(torch.full((8,), 5.0))
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert float(p.log_alpha) > 0.0
    # entropy 3 > -2 (too random): alpha must shrink
    p.log_alpha.data.zero_()
    loss = p.alpha_loss(torch.full((8,), -3.0))
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert float(p.log_alpha) < 0.0


def test_tanh_log_prob_matches_a_numerical_change_of_variables():
    """log pi(a) for a = tanh(u): a Gaussian's density over the numerical Jacobian da/du."""
    torch.manual_seed(4)
    mean, log_std = torch.randn(3, 2, dtype=torch.float64), torch.randn(3, 2).double() * 0.3
    u = mean + log_std.exp() * torch.randn(3, 2, dtype=torch.float64)
    got = squashed_log_prob(u, mean, log_std)
    gauss = torch.distributions.Normal(mean, log_std.exp()).log_prob(u).sum(-1)
    eps = 1e-6
    jac = (torch.tanh(u + eps) - torch.tanh(u - eps)) / (2 * eps)  # diagonal Jacobian
    torch.testing.assert_close(got, gauss - jac.log().sum(-1), atol=1e-6, rtol=1e-6)
    # large |u| stays finite (the naive log(1 - tanh^2) gives -inf there)
    big = torch.full((1, 2), 30.0, dtype=torch.float64)
    assert torch.isfinite(squashed_log_prob(big, big, torch.zeros(1, 2).double())).all()


def test_soft_update_moves_targets_by_exactly_tau():
    p = planner(tau=0.25)
    online = [q.detach().clone() for q in p.critics.parameters()]
    before = [q.detach().clone() for q in p.target_critics.parameters()]
    with torch.no_grad():
        for q in p.critics.parameters():
            q.add_(torch.randn_like(q))
    online = [q.detach().clone() for q in p.critics.parameters()]
    p.soft_update()
    for o, b, t in zip(online, before, p.target_critics.parameters(), strict=True):
        torch.testing.assert_close(t, b + 0.25 * (o - b))


def test_update_steps_each_optimiser_and_leaves_critics_out_of_the_actor_step():
    p = planner(batch_size=8)
    opts = {k: torch.optim.Adam(ps, lr=lr) for k, (ps, lr) in p.optimizer_groups().items()}
    ctx = torch.randn(8, 1, 6)
    batch = {
        "obs": {"c": ctx},
        "next": {"c": torch.randn(8, 1, 6)},
        "action": torch.rand(8, 2) * 2 - 1,
        "reward": torch.randn(8),
        "terminated": torch.zeros(8, dtype=torch.bool),
    }

    def features(obs):
        return obs["c"], torch.zeros(8, 2), torch.zeros(8, 2)

    actor = [q.detach().clone() for q in p.actor.parameters()]
    critic = [q.detach().clone() for q in p.critics.parameters()]
    alpha = float(p.log_alpha)
    logs = p.update(batch, features, opts, lambda loss: loss.backward())
    assert {"critic_loss", "actor_loss", "alpha", "entropy"} <= set(logs)
    assert all(not torch.equal(a, b) for a, b in zip(actor, p.actor.parameters(), strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(critic, p.critics.parameters(), strict=True))
    assert float(p.log_alpha) != alpha
    assert all(q.requires_grad for q in p.critics.parameters())  # re-enabled after the actor
    assert p.updates == 1


def test_deterministic_action_is_the_squashed_mean_and_in_range():
    p = planner()
    ctx, goal, ego = torch.randn(4, 1, 6), torch.randn(4, 2), torch.randn(4, 2)
    a = p.act(ctx, goal, ego, deterministic=True)
    mean, _ = p.policy(p.state(ctx, goal, ego))
    torch.testing.assert_close(a, torch.tanh(mean))
    assert (p.act(ctx, goal, ego, deterministic=False).abs() <= 1).all()


def test_bad_hyperparameters_are_refused():
    with pytest.raises(ValueError, match="tau"):
        planner(tau=0.0)
    with pytest.raises(ValueError, match="gamma"):
        planner(gamma=1.0)


def test_paper_defaults():
    p = SACPlanner(in_dim=4, goal_dim=5, ego_dim=5)
    assert p.gamma == 0.98 and p.batch_size == 256 and p.tau == 0.005
    assert p.lrs == {"actor": 1e-4, "critic": 3e-4, "alpha": 3e-4}
    assert math.isclose(float(p.log_alpha), -3.0) and p.target_entropy == -2.0
    widths = [m.out_features for m in p.actor if isinstance(m, torch.nn.Linear)]
    assert widths == [256, 256, 4]


# --------------------------------------------------------------------------- replay


def _add(rb: ReplayBuffer, i: int, n: int = 1) -> None:
    v = torch.arange(i, i + n, dtype=torch.float32)
    rb.add(
        {"ego": v[:, None].repeat(1, 3)},
        v[:, None].repeat(1, 2),
        v,
        {"ego": (v + 1)[:, None].repeat(1, 3)},
        v % 2 == 0,
    )


def test_replay_returns_what_was_stored():
    rb = ReplayBuffer(capacity=10, batch_size=4)
    _add(rb, 0, n=4)
    batch = rb.sample(64)
    r = batch["reward"]
    assert set(r.tolist()) <= {0.0, 1.0, 2.0, 3.0}
    # every field of a sampled row belongs to the same transition
    torch.testing.assert_close(batch["obs"]["ego"][:, 0], r)
    torch.testing.assert_close(batch["next"]["ego"][:, 0], r + 1)
    torch.testing.assert_close(batch["action"][:, 0], r)
    assert torch.equal(batch["terminated"], r % 2 == 0)


def test_replay_wraps_at_capacity_overwriting_the_oldest():
    rb = ReplayBuffer(capacity=5, batch_size=2)
    for i in range(8):
        _add(rb, i)
    assert len(rb) == 5 and rb.added == 8
    assert set(rb.sample(200)["reward"].tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0}


def test_replay_state_round_trip_keeps_contents_and_cursor():
    rb = ReplayBuffer(capacity=5, batch_size=2)
    for i in range(7):
        _add(rb, i)
    again = ReplayBuffer(capacity=5, batch_size=2)
    again.load_state_dict(rb.state_dict())
    _add(rb, 100)
    _add(again, 100)
    assert set(rb.sample(200)["reward"].tolist()) == set(again.sample(200)["reward"].tolist())
    assert 2.0 not in set(again.sample(200)["reward"].tolist())  # 100 overwrote the oldest


def test_replay_smaller_than_a_batch_is_refused():
    from drivelab.errors import DrivelabError

    with pytest.raises(DrivelabError, match="buffer_size=8 is smaller than the batch size 16"):
        ReplayBuffer(capacity=8, batch_size=16)
