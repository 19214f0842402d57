"""TEX-Drive planners (plugin drivelab-tex): single decoder, gated MoE and E-MoE (Sec. 3.3).

Each test checks one equation or contract against an independent computation: FiLM (Eq. 3),
routing (Eq. 4), the momentum memory update (Eq. 5), gated fusion (Eq. 6), autoregressive
decoding (Eq. 7, against a full-prefix recomputation), sparse top-K3 dispatch, the Switch
load balance, checkpointing of the memories and composition with drivelab's model builder.
"""

from __future__ import annotations

import copy
import io
import math

import pytest
import torch
import torch.nn.functional as F

from drivelab.compose import build_component
from drivelab.contracts import DataSpec
from drivelab.errors import CompositionError
from drivelab.model import build_model
from drivelab_tex.decoder import GoalFiLM, TrajDecoder, run_experts
from drivelab_tex.emoe import ExperienceMoEPlanner
from drivelab_tex.losses import MoELoadBalance
from drivelab_tex.planners import GatedMoEPlanner, SingleDecoderPlanner

D, G, E, T, NTOK = 16, 5, 5, 4, 5
SMALL = dict(heads=2, film_hidden=16, head_hidden=16)


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny tensors: one intra-op thread is faster, and on a shared 2-core machine OpenMP's
    spinning threads make every op of a multi-threaded run many times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def inputs(b: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return (
        torch.randn(b, NTOK, D, generator=gen),
        torch.randn(b, G, generator=gen),
        torch.randn(b, E, generator=gen),
    )


def emoe(seed: int = 0, **kw) -> ExperienceMoEPlanner:
    torch.manual_seed(seed)
    args = {**SMALL, "num_experts": 8, "top_k": 2, **kw}
    return ExperienceMoEPlanner(D, G, E, T, **args)


def moe(seed: int = 0, **kw) -> GatedMoEPlanner:
    torch.manual_seed(seed)
    return GatedMoEPlanner(D, G, E, T, **{**SMALL, "num_experts": 8, "top_k": 2, **kw})


def perturb(module: torch.nn.Module, std: float = 0.3) -> None:
    """Random values in every parameter (zero-initialised layers would hide bugs)."""
    with torch.no_grad():
        for p in module.parameters():
            p.normal_(0.0, std)


def balance(out) -> torch.Tensor:
    return MoELoadBalance()({}, {"planner": out.extras, "waypoints": out.waypoints})["moe_balance"]


# --------------------------------------------------------------------------- Eq. 3


def test_film_is_gamma_times_f_plus_beta():
    torch.manual_seed(0)
    film = GoalFiLM(G, D, hidden=8)
    goal, feat, tokens = torch.randn(3, G), torch.randn(3, D), torch.randn(3, NTOK, D)
    # an untrained block is the identity: gamma = 1, beta = 0
    assert torch.equal(film(feat, goal), feat)
    perturb(film)
    l1, l2 = film.mlp[0], film.mlp[2]
    out = F.linear(
        F.gelu(F.linear(goal, l1.weight, l1.bias), approximate="tanh"), l2.weight, l2.bias
    )
    gamma, beta = 1.0 + out[:, :D], out[:, D:]
    torch.testing.assert_close(film(feat, goal), gamma * feat + beta)
    torch.testing.assert_close(film(tokens, goal), gamma[:, None] * tokens + beta[:, None])


def test_mean_pool_film_tokens_and_conditioning_inputs():
    planner = emoe(pool="mean", dim=8).eval()  # dim != in_dim: a token projection first
    perturb(planner.film)
    ctx, goal, ego = inputs(3)
    with torch.no_grad():
        parts = planner.forward_parts(ctx, goal, ego)
        tokens = planner.film(planner.in_proj(ctx), goal)
        torch.testing.assert_close(parts["tokens"], tokens)
        torch.testing.assert_close(parts["z"], tokens.mean(dim=1))
        assert parts["waypoints"].shape == (3, T, 2) and planner.memory.shape == (8, 8)
        # film_input='goal' (Eq. 3): the ego vector does not enter the planner at all
        other = planner.forward_parts(ctx, goal, ego + 1.0)["waypoints"]
        assert torch.equal(other, parts["waypoints"])
    both = emoe(film_input="goal+ego").eval()
    perturb(both.film)
    with torch.no_grad():
        a = both.forward_parts(ctx, goal, ego)["z"]
        b = both.forward_parts(ctx, goal, ego + 1.0)["z"]
    assert not torch.allclose(a, b)


# --------------------------------------------------------------------------- Eq. 4


def test_routing_is_softmax_of_scaled_memory_similarity():
    planner = emoe().eval()
    ctx, goal, ego = inputs(6)
    with torch.no_grad():
        parts = planner.forward_parts(ctx, goal, ego)
    z, mem = parts["z"], planner.memory
    s = (z @ planner.w_q.weight.T) @ (mem @ planner.w_k.weight.T).T / math.sqrt(D)
    routing = parts["extras"]["routing"]
    torch.testing.assert_close(routing, s.softmax(dim=-1))
    torch.testing.assert_close(routing.sum(-1), torch.ones(6))
    active, weights = parts["extras"]["active"], parts["extras"]["weights"]
    assert active.dtype == torch.long and active.shape == (6, 2)
    top = routing.topk(2, dim=-1)
    assert torch.equal(active, top.indices)  # best first: active[:, 0] is the top-1
    torch.testing.assert_close(weights, top.values / top.values.sum(-1, keepdim=True))
    torch.testing.assert_close(weights.sum(-1), torch.ones(6))


@pytest.mark.parametrize("tau", [0.25, 2.0])
def test_routing_temperature_divides_the_scores(tau):
    """R = softmax(s / tau); tau = 1 is Eq. 4 as written (the test above)."""
    plain, sharp = emoe().eval(), emoe(temperature=tau).eval()
    ctx, goal, ego = inputs(6)
    with torch.no_grad():
        a = plain.forward_parts(ctx, goal, ego)
        b = sharp.forward_parts(ctx, goal, ego)
    s = (a["z"] @ plain.w_q.weight.T) @ (plain.memory @ plain.w_k.weight.T).T / math.sqrt(D)
    torch.testing.assert_close(b["extras"]["routing"], (s / tau).softmax(dim=-1))
    h = lambda r: -(r * r.log()).sum(-1)  # noqa: E731 - entropy per sample
    ha, hb = h(a["extras"]["routing"]), h(b["extras"]["routing"])
    assert (hb < ha).all() if tau < 1 else (hb > ha).all()
    with pytest.raises(ValueError, match="temperature"):
        emoe(temperature=0.0)


def test_training_stats_report_memory_diversity_and_rows_never_moved():
    planner = emoe(num_experts=4, top_k=1).train()
    stats = planner.training_stats()
    assert stats["memory_never_updated"] == 4  # nothing moved yet
    torch.testing.assert_close(
        stats["memory_cos_mean"], torch.tensor(0.0), atol=1e-5, rtol=0
    )  # orthogonal rows
    torch.testing.assert_close(stats["memory_norm_min"], torch.tensor(math.sqrt(D)))
    ctx, goal, ego = inputs(1)
    top1 = planner.forward_parts(ctx, goal, ego)["extras"]["active"][0, 0].item()
    assert planner.updates.tolist() == [int(i == top1) for i in range(4)]
    assert planner.training_stats()["memory_never_updated"] == 3
    with torch.no_grad():  # two equal rows: the largest cosine is 1
        planner.memory[1] = planner.memory[0] * 2.0
    stats = planner.training_stats()
    torch.testing.assert_close(stats["memory_cos_max"], torch.tensor(1.0))
    assert "updates" not in planner.state_dict()  # diagnostics only, checkpoints unchanged


def test_restart_reseeds_a_memory_nobody_chose_for_r_updates():
    planner = emoe(num_experts=4, top_k=1, restart=3).train()
    ctx, goal, ego = inputs(5)
    start = planner.memory.clone()
    winners = set()
    for _ in range(3):  # the same batch: the same winners, the other rows idle
        parts = planner.forward_parts(ctx, goal, ego)
        winners |= set(parts["extras"]["active"][:, 0].tolist())
    losers = [i for i in range(4) if i not in winners]
    assert losers, "every row won: the test needs an idle row"
    targets = planner.f_proj(parts["z"].detach())
    for i in losers:  # re-seeded with some sample's f_proj(Z~) on the third update
        assert any(torch.allclose(planner.memory[i], t) for t in targets), i
        assert not torch.equal(planner.memory[i], start[i])
    assert (planner.idle[losers] == 0).all()
    off = emoe(num_experts=4, top_k=1).train()
    start = off.memory.clone()  # the same seed as above: the same initial memories
    for _ in range(3):
        off.forward_parts(ctx, goal, ego)
    won = set(off.updates.nonzero().flatten().tolist())
    for i in set(range(4)) - won:  # the paper: a row nobody chose never moves
        assert torch.equal(off.memory[i], start[i])


def test_moe_gate_routing():
    planner = moe().eval()
    ctx, goal, ego = inputs(4)
    with torch.no_grad():
        parts = planner.forward_parts(ctx, goal, ego)
    routing = parts["extras"]["routing"]
    torch.testing.assert_close(routing, planner.gate(parts["z"]).softmax(-1))
    torch.testing.assert_close(routing.sum(-1), torch.ones(4))
    assert torch.equal(parts["extras"]["active"], routing.topk(2, dim=-1).indices)


def test_top_k_must_not_exceed_num_experts():
    with pytest.raises(ValueError, match=r"top_k \(K3\) = 3 .* num_experts \(N\) = 2"):
        ExperienceMoEPlanner(D, G, E, T, num_experts=2, top_k=3, **SMALL)
    with pytest.raises(ValueError, match=r"top_k \(K3\) = 0"):
        GatedMoEPlanner(D, G, E, T, num_experts=2, top_k=0, **SMALL)
    node = {
        "name": "emoe",
        "in_dim": D,
        "goal_dim": G,
        "ego_dim": E,
        "horizon": T,
        "num_experts": 4,
        "top_k": 5,
    }
    with pytest.raises(CompositionError, match="lower top_k or raise num_experts"):
        build_component("planner", node)
    node = {**node, "top_k": 2, "momentm": 0.1}  # explicit signature: a typo is named
    with pytest.raises(CompositionError, match="did you mean 'momentum'"):
        build_component("planner", node)


# --------------------------------------------------------------------------- Eq. 5


def expected_memory(planner: ExperienceMoEPlanner, ctx, goal, ego) -> tuple[torch.Tensor, set]:
    """Eq. 5 computed here: per top-1 expert, M_i + mu (mean f_proj(Z~) - M_i)."""
    ref = copy.deepcopy(planner).eval()  # eval: the reference forward moves nothing
    with torch.no_grad():
        parts = ref.forward_parts(ctx, goal, ego)
    z, top1 = parts["z"], parts["extras"]["active"][:, 0]
    proj = z if planner.proj == "identity" else z @ planner.proj_weight.T
    mem = planner.memory.clone()
    mu = planner.momentum
    for i in top1.unique().tolist():
        target = proj[top1 == i].mean(dim=0)
        mem[i] = (1 - mu) * mem[i] + mu * target
    return mem, set(top1.tolist())


@pytest.mark.parametrize("proj", ["identity", "random"])
@pytest.mark.parametrize("batch", [1, 6])
def test_one_training_step_moves_only_the_top1_memories(batch, proj):
    planner = emoe(proj=proj, momentum=0.1)
    perturb(planner.w_q, 1.0)  # sharp, varied routing so several experts are top-1
    ctx, goal, ego = inputs(batch, seed=3)
    before = planner.memory.clone()
    expected, moved = expected_memory(planner, ctx, goal, ego)
    if batch > 1:
        assert len(moved) >= 2 and len(moved) < planner.num_experts  # the test means something
    opt = torch.optim.AdamW(planner.parameters(), lr=1e-2, weight_decay=0.1)
    planner.train()
    out = planner(ctx, goal, ego)
    (out.waypoints.abs().mean() + balance(out)).backward()
    opt.step()
    after = planner.memory
    torch.testing.assert_close(after, expected, rtol=0, atol=1e-6)
    for i in range(planner.num_experts):
        changed = not torch.equal(after[i], before[i])
        assert changed == (i in moved), i  # untouched rows are bit-identical
    if batch == 1:
        assert len(moved) == 1  # exactly one memory moves
    # memories are a buffer: no gradient, not a parameter, not seen by the optimiser
    assert not after.requires_grad and after.grad is None
    assert all(p is not planner.memory for p in planner.parameters())
    assert "memory" in dict(planner.named_buffers())
    assert planner.w_q.weight.grad is not None  # the router itself did train


def test_batch_of_one_moves_one_memory_by_mu_times_the_difference():
    planner = emoe(momentum=0.25).train()
    ctx, goal, ego = inputs(1, seed=5)
    before = planner.memory.clone()
    with torch.no_grad():
        parts = copy.deepcopy(planner).eval().forward_parts(ctx, goal, ego)
    i = int(parts["extras"]["active"][0, 0])
    planner(ctx, goal, ego)
    delta = planner.memory - before
    torch.testing.assert_close(delta[i], 0.25 * (parts["z"][0] - before[i]))
    assert delta.abs().sum(dim=1).nonzero().flatten().tolist() == [i]


@pytest.mark.parametrize(
    "mode,training,moves",
    [
        ("train", False, False),
        ("train", True, True),
        ("never", True, False),
        ("always", False, True),
    ],
)
def test_memory_update_modes(mode, training, moves):
    planner = emoe(memory_update=mode).train(training)
    before = planner.memory.clone()
    ctx, goal, ego = inputs(3)
    with torch.no_grad():
        planner(ctx, goal, ego)
        planner(ctx, goal, ego)
    assert (not torch.equal(planner.memory, before)) == moves


def test_memories_are_checkpointed():
    planner = emoe(proj="random")
    planner.train()(*inputs(4))  # move the memories away from their initial values
    state = planner.state_dict()
    assert {"memory", "proj_weight"} <= set(state)
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    fresh = emoe(seed=1, proj="random")
    assert not torch.equal(fresh.memory, planner.memory)
    fresh.load_state_dict(torch.load(buf, weights_only=True))
    assert torch.equal(fresh.memory, planner.memory)
    assert torch.equal(fresh.proj_weight, planner.proj_weight)
    ctx, goal, ego = inputs(2, seed=9)
    with torch.no_grad():
        a, b = planner.eval()(ctx, goal, ego), fresh.eval()(ctx, goal, ego)
    torch.testing.assert_close(a.waypoints, b.waypoints)


# --------------------------------------------------------------------------- Eq. 6


def test_gated_fusion_end_points_and_interpolation():
    planner = emoe()
    perturb(planner.fusion.norm, 0.5)
    fusion, norm = planner.fusion, planner.fusion.norm
    z, mem = torch.randn(3, D), torch.randn(3, 2, D)

    def ln(x):
        return F.layer_norm(x, (D,), norm.weight, norm.bias)

    with torch.no_grad():
        fusion.gate.weight.zero_()
        fusion.gate.bias.fill_(-1e4)  # alpha = sigmoid(-1e4) = 0
        h, alpha = fusion(z, mem)
        assert torch.equal(alpha, torch.zeros(3, 2))
        torch.testing.assert_close(h, ln(z).unsqueeze(1).expand(3, 2, D))
        fusion.gate.bias.fill_(1e4)  # alpha = 1
        h, alpha = fusion(z, mem)
        assert torch.equal(alpha, torch.ones(3, 2))
        torch.testing.assert_close(h, ln(mem))
        perturb(fusion.gate)
        h, alpha = fusion(z, mem)
    w, b = fusion.gate.weight[0], fusion.gate.bias[0]
    pair = torch.cat([z.unsqueeze(1).expand_as(mem), mem], dim=-1)
    torch.testing.assert_close(alpha, torch.sigmoid(pair @ w + b))
    a = alpha.unsqueeze(-1)
    torch.testing.assert_close(h, ln(z.unsqueeze(1) + a * (mem - z.unsqueeze(1))))


# --------------------------------------------------------------------------- Eq. 7


def reference_decode(dec: TrajDecoder, h: torch.Tensor, context: torch.Tensor | None):
    """Eq. 7 without the KV cache or single-key shortcuts: every step re-runs the whole prefix
    through standard causal self-attention and cross-attention."""
    memory = h.unsqueeze(1) if context is None else torch.cat([h.unsqueeze(1), context], 1)
    seq, ys = [h + dec.step_emb[0]], []
    b, d, nh = h.shape[0], dec.dim, dec.layers[0].heads

    def heads(x):
        return x.view(b, x.shape[1], nh, d // nh).transpose(1, 2)

    def merge(x):
        return x.transpose(1, 2).reshape(b, -1, d)

    for tau in range(dec.horizon):
        x = torch.stack(seq, dim=1)
        for layer in dec.layers:
            q, k, v = layer.qkv(layer.ln1(x)).split(d, dim=-1)
            a = F.scaled_dot_product_attention(heads(q), heads(k), heads(v), is_causal=True)
            x = x + layer.self_out(merge(a))
            mv = layer.cross_v(memory)
            if context is None:  # any query and key: one memory token
                q, mk = torch.randn_like(x), torch.randn_like(mv)
            else:
                q, mk = layer.cross_q(layer.ln2(x)), layer.cross_k(memory)
            a = F.scaled_dot_product_attention(heads(q), heads(mk), heads(mv))
            x = x + layer.cross_out(merge(a))
            x = x + layer.ffn_out(F.gelu(layer.ffn_in(layer.ln3(x)), approximate="tanh"))
        y = dec.out(dec.ln_out(x[:, -1]))
        ys.append(y)
        if tau + 1 < dec.horizon:
            seq.append(dec.y_in(y) + dec.step_emb[tau + 1])
    y = torch.stack(ys, dim=1)
    return (y.cumsum(dim=1) if dec.cumulative else y) * dec.step_scale


@pytest.mark.parametrize("cross_context", [False, True])
def test_autoregressive_decoder_matches_full_prefix_recomputation(cross_context):
    torch.manual_seed(0)
    dec = TrajDecoder(D, horizon=4, heads=2, layers=2, cross_context=cross_context)
    perturb(dec, 0.2)
    h = torch.randn(3, D)
    ctx = torch.randn(3, NTOK, D) if cross_context else None
    with torch.no_grad():
        got = dec(h, ctx)
        torch.testing.assert_close(got, reference_decode(dec, h, ctx), rtol=1e-4, atol=1e-5)
        # the fed-back waypoints matter (autoregressive, not parallel regression)
        dec.y_in.weight.mul_(3.0)
        assert not torch.allclose(dec(h, ctx)[:, 1:], got[:, 1:])
        torch.testing.assert_close(dec(h, ctx)[:, 0], got[:, 0])  # step 1 sees only H_i


def test_decoder_checks_its_context():
    dec = TrajDecoder(D, horizon=4, heads=2)
    with pytest.raises(ValueError, match="cross_context"):
        dec(torch.randn(1, D), torch.randn(1, NTOK, D))


# --------------------------------------------------------------------------- sparse experts


def count_rows(experts) -> list[int]:
    rows = [0] * len(experts)
    for i, dec in enumerate(experts):
        dec.register_forward_hook(
            lambda m, args, out, i=i: rows.__setitem__(i, rows[i] + args[0].shape[0])
        )
    return rows


@pytest.mark.parametrize("make", [emoe, moe], ids=["emoe", "moe"])
@pytest.mark.parametrize("batch,training", [(1, False), (5, False), (5, True)])
def test_only_the_k3_active_experts_run(make, batch, training):
    planner = make(cross_attend="H+context").train(training)
    rows = count_rows(planner.experts)
    out = planner(*inputs(batch, seed=2))
    active = out.extras["active"]
    assert sum(rows) == batch * planner.top_k
    for e in range(planner.num_experts):
        assert rows[e] == int((active == e).sum()), e


def test_sparse_dispatch_matches_per_slot_decoding():
    torch.manual_seed(0)
    decs = [TrajDecoder(D, 4, heads=2, cross_context=True) for _ in range(4)]
    for dec in decs:
        perturb(dec, 0.2)
    h, ctx = torch.randn(6, 2, D), torch.randn(6, NTOK, D)
    active = torch.tensor([[0, 3], [3, 1], [1, 0], [2, 3], [0, 1], [3, 2]])
    with torch.no_grad():
        got = run_experts(decs, h, active, ctx)
        for b in range(6):
            for k in range(2):
                e = int(active[b, k])
                want = decs[e](h[b, k : k + 1], ctx[b : b + 1])[0]
                torch.testing.assert_close(got[b, k], want, rtol=1e-5, atol=1e-6)


def test_uniform_routing_averages_every_expert():
    planner = emoe(num_experts=4, top_k=4)
    for dec in planner.experts:
        perturb(dec, 0.2)
    perturb(planner.head)  # the aggregate is taken before the head
    with torch.no_grad():
        planner.w_q.weight.zero_()  # s_t^i = 0 for every expert -> R uniform
    planner.eval()
    ctx, goal, ego = inputs(3)
    with torch.no_grad():
        parts = planner.forward_parts(ctx, goal, ego)
        torch.testing.assert_close(parts["extras"]["routing"], torch.full((3, 4), 0.25))
        torch.testing.assert_close(parts["extras"]["weights"], torch.full((3, 4), 0.25))
        z = parts["z"]
        each = []
        for i, dec in enumerate(planner.experts):
            m = planner.memory[i].expand(3, 1, D)
            h, _ = planner.fusion(z, m)
            each.append(dec(h[:, 0]))
        torch.testing.assert_close(
            parts["aggregated"], torch.stack(each).mean(0), rtol=1e-5, atol=1e-5
        )
        assert not torch.allclose(parts["waypoints"], parts["aggregated"])


def test_top1_routing_weight_is_straight_through():
    planner = emoe(top_k=1).train()
    out = planner(*inputs(4))
    assert torch.equal(out.extras["weights"], torch.ones(4, 1))
    out.waypoints.abs().mean().backward()  # no balance loss: the gradient comes via R_top1
    assert planner.w_q.weight.grad.abs().sum() > 0


# --------------------------------------------------------------------------- load balance


@pytest.mark.parametrize("assign", ["top1", "topk"])
def test_load_balance_is_one_when_uniform_and_n_when_collapsed(assign):
    n, b = 8, 16
    loss = MoELoadBalance(assign=assign)
    uniform = torch.full((b, n), 1.0 / n)
    active = torch.stack([torch.arange(b) % n, (torch.arange(b) + 1) % n], dim=1)
    value = loss({}, {"planner": {"routing": uniform, "active": active}})["moe_balance"]
    assert value.item() == pytest.approx(1.0)
    collapsed = torch.full((b, n), 1e-3)
    collapsed[:, 0] = 1.0 - 1e-3 * (n - 1)
    stuck = torch.zeros(b, 2, dtype=torch.long)
    stuck[:, 1] = 1
    value = loss({}, {"planner": {"routing": collapsed, "active": stuck}})["moe_balance"]
    f0 = 1.0 if assign == "top1" else 0.5
    f1 = 0.0 if assign == "top1" else 0.5
    assert value.item() == pytest.approx(n * (f0 * collapsed[0, 0] + f1 * 1e-3).item())
    assert value.item() > 0.45 * n  # N (top1), N/K3 (topk: K3 distinct experts per sample)


def test_load_balance_formula_and_gradient():
    torch.manual_seed(0)
    logits = torch.randn(10, 4, requires_grad=True)
    routing = logits.softmax(-1)
    active = routing.topk(2, dim=-1).indices
    got = MoELoadBalance()({}, {"planner": {"routing": routing, "active": active}})
    f = torch.bincount(active[:, 0], minlength=4).float() / 10
    want = 4 * (f * routing.mean(0)).sum()
    torch.testing.assert_close(got["moe_balance"], want)
    got["moe_balance"].backward()
    assert logits.grad.abs().sum() > 0


def test_load_balance_without_routing_is_a_zero_term():
    wp = torch.zeros(2, T, 2)
    terms = MoELoadBalance()({}, {"planner": {}, "waypoints": wp})
    assert list(terms) == ["moe_balance"] and terms["moe_balance"].item() == 0.0
    planner = SingleDecoderPlanner(D, G, E, T, **SMALL)
    out = planner(*inputs(2))
    assert balance(out).item() == 0.0 and out.extras == {}


# --------------------------------------------------------------------------- composition

SPEC = DataSpec(
    image_channels=3, image_size=(32, 32), ego_dim=5, goal_dim=5, horizon=4, history=4, stride=5
)


def node(planner: str, **extra) -> dict:
    return {
        "encoder": {
            "name": "cnn",
            "in_channels": 3,
            "ego_dim": 5,
            "out_dim": D,
            "channels": [8, 16],
            "token_grid": 2,
        },
        "temporal": {"name": "none", "dim": D},
        "planner": {
            "name": planner,
            "in_dim": D,
            "goal_dim": 5,
            "ego_dim": 5,
            "horizon": 4,
            "heads": 2,
            **extra,
        },
        "losses": [{"name": "waypoint_l1", "weight": 1.0}, {"name": "moe_balance", "weight": 0.01}],
    }


@pytest.mark.parametrize(
    "planner,extra",
    [
        ("emoe", {"num_experts": 4, "top_k": 2}),
        ("moe", {"num_experts": 4, "top_k": 2}),
        ("single", {}),
    ],
)
def test_builds_with_drivelab_model(planner, extra):
    model, losses = build_model(node(planner, **extra), SPEC)  # includes the dry run
    assert model.planner.plugin_name == planner
    batch = SPEC.example_batch(3)
    batch["image"] = torch.rand_like(batch["image"])
    batch["waypoints"] = torch.randn(3, 4, 2)
    out = model.train()(batch)
    total, terms = losses(batch, out)
    assert set(terms) == {"waypoint_l1", "moe_balance"}
    total.backward()
    assert model.encoder.proj.weight.grad is not None
    if planner != "single":
        assert terms["moe_balance"].item() >= 1.0 - 1e-6
        assert out["planner"]["routing"].shape == (3, 4)
        assert out["planner"]["active"].shape == (3, 2)
        model.eval()
        with torch.no_grad():  # what the closed-loop agent stores per step
            extras = {k: v[0].numpy() for k, v in model(batch)["planner"].items()}
        assert extras["routing"].shape == (4,) and extras["active"].dtype.kind == "i"


@pytest.mark.parametrize("option", ["single", "moe", "emoe"])
def test_yaml_composes_and_builds(option):
    from drivelab.config import compose

    cfg = compose(["scale=smoke", "data=synthetic", f"model/planner={option}"])
    spec = dict(cfg.data.spec)
    size = spec["image_size"]
    spec["image_size"] = (size, size) if isinstance(size, int) else tuple(size)
    model, _ = build_model(cfg.model, DataSpec(**spec))
    assert model.planner.plugin_name == option
    assert model.planner.in_dim == cfg.model.width


def test_emoe_overfits_a_fixed_batch():
    torch.manual_seed(0)
    planner = ExperienceMoEPlanner(D, G, E, T, num_experts=4, top_k=2, **SMALL).train()
    ctx, goal, ego = inputs(8, seed=4)
    target = torch.randn(8, T, 2).cumsum(dim=1) * 3.0
    opt = torch.optim.Adam(planner.parameters(), lr=3e-3)
    losses = []
    for _ in range(100):
        out = planner(ctx, goal, ego)
        loss = (out.waypoints - target).abs().mean()
        opt.zero_grad()
        (loss + 0.01 * balance(out)).backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 5, (losses[0], losses[-1])
