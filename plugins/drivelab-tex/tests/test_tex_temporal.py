"""TEX-Drive temporal modules: KTP's Eq. 1 and Eq. 2, and the TP / RNN baselines' masking.

History is ordered oldest first (frame i = 1..K1 is ``history[:, i-1]``, i = K1 the most
recent); ``history_mask`` False marks padding at the episode start.
"""

from __future__ import annotations

import math

import pytest
import torch

from drivelab.contracts import DataSpec
from drivelab.model import build_model
from drivelab_tex.ktp import KeyFrameTemporalPerception
from drivelab_tex.temporal import GRUHistory, UnfilteredHistory

D, N = 16, 5


def ktp(k1: int = 8, k2: int = 3, lam: float = 1.0, seed: int = 0, **kw):
    """A KTP whose quality head is random (its last layer starts at zero in the module)."""
    torch.manual_seed(seed)
    m = KeyFrameTemporalPerception(D, history=k1, k2=k2, lam=lam, heads=2, **kw)
    torch.nn.init.normal_(m.quality_head[-1].weight, std=0.5)
    torch.nn.init.normal_(m.quality_head[-1].bias, std=0.5)
    return m.eval()


def inputs(b: int = 3, k1: int = 8, seed: int = 1, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    cur = torch.randn(b, N, D, generator=g, dtype=dtype)
    hist = torch.randn(b, k1, N, D, generator=g, dtype=dtype)
    return cur, hist, torch.ones(b, k1, dtype=torch.bool)


def bias(k1: int) -> torch.Tensor:
    """TemporalBias(i) = exp(-(K1 - i)), i = 1..K1."""
    return torch.tensor([math.exp(-(k1 - i)) for i in range(1, k1 + 1)], dtype=torch.float64)


def reference_scores(m: KeyFrameTemporalPerception, cur, hist, mask):
    """Eq. 1 written out pair by pair, in float64: returns s_r, s_q, s."""
    m = m.double()
    cur, hist = cur.double(), hist.double()
    b, k1 = mask.shape
    wq, wk = m.w_q.weight, m.w_k.weight
    dk = wq.shape[0]
    s_r = torch.zeros(b, k1, dtype=torch.float64)
    for bi in range(b):
        valid = [i for i in range(k1) if mask[bi, i]]
        logits = {i: (cur[bi] @ wq.T) @ (hist[bi, i] @ wk.T).T / math.sqrt(dk) for i in valid}
        denom = sum(torch.exp(logits[j]) for j in valid)  # softmax over candidates, per (m, n)
        for i in valid:
            s_r[bi, i] = (torch.exp(logits[i]) / denom).mean()  # mean over token pairs
    s_q = torch.sigmoid(m.quality_head(hist.mean(dim=2)).squeeze(-1))
    return s_r, s_q, s_q + s_r + m.lam * bias(k1)


# --------------------------------------------------------------------------- KTP, Eq. 1


def test_scores_match_eq1_written_out():
    m = ktp(k1=6, lam=0.7)
    cur, hist, mask = inputs(k1=6)
    mask[1, :2] = False
    with torch.no_grad():
        info = m(cur, hist, mask).info
        s_r, s_q, s = reference_scores(m, cur, hist, mask)
    torch.testing.assert_close(info["s_r"].double(), s_r, atol=1e-5, rtol=0)
    torch.testing.assert_close(info["s_q"].double(), s_q, atol=1e-5, rtol=0)
    torch.testing.assert_close(info["scores"].double(), s, atol=1e-5, rtol=0)


def test_routing_softmax_runs_over_history_candidates():
    m = ktp(k1=8)
    cur, hist, mask = inputs(k1=8)
    with torch.no_grad():
        s_r = m(cur, hist, mask).info["s_r"]
        # every (m, n) softmax sums to 1 over i, so the mean over pairs does too
        torch.testing.assert_close(s_r.sum(1), torch.ones(3), atol=1e-5, rtol=0)
        assert (s_r > 0).all() and (s_r < 1).all()
        hist2 = hist.clone()
        hist2[:, 2] = 3 * torch.randn(3, N, D)  # change candidate 3 only
        s_r2 = m(cur, hist2, mask).info["s_r"]
    others = [i for i in range(8) if i != 2]
    assert (s_r2[:, others] - s_r[:, others]).abs().max() > 1e-3  # the others' s_r moved
    torch.testing.assert_close(s_r2.sum(1), torch.ones(3), atol=1e-5, rtol=0)


def test_padding_is_no_candidate_and_all_padding_is_finite():
    m = ktp(k1=8)
    cur, hist, mask = inputs(k1=8)
    mask[0, :5] = False
    mask[2] = False
    with torch.no_grad():
        out = m(cur, hist, mask)
    s_r = out.info["s_r"]
    assert (s_r[0, :5] == 0).all() and (s_r[2] == 0).all()
    torch.testing.assert_close(s_r[:2].sum(1), torch.ones(2), atol=1e-5, rtol=0)
    assert torch.isfinite(out.context).all() and torch.isfinite(out.info["scores"]).all()
    assert not out.info["selected_mask"][2].any() and (out.info["weights"][2] == 0).all()


@pytest.mark.parametrize("lam", [1.0, 0.3])
def test_temporal_bias_prefers_recent_frames_at_equal_content(lam):
    k1, k2 = 20, 3
    m = ktp(k1=k1, k2=k2, lam=lam)
    cur, hist, mask = inputs(b=2, k1=k1)
    hist[:] = hist[:, :1]  # identical history frames
    with torch.no_grad():
        info = m(cur, hist, mask).info
    s = info["scores"].double()
    torch.testing.assert_close(info["s_r"], torch.full((2, k1), 1 / k1), atol=1e-6, rtol=0)
    tb = bias(k1)
    torch.testing.assert_close(
        s[:, 1:] - s[:, :-1], (lam * (tb[1:] - tb[:-1])).expand(2, -1), atol=1e-6, rtol=0
    )
    assert info["selected"].tolist() == [[19, 18, 17]] * 2  # the K2 most recent


def test_top_k2_is_the_k2_highest_real_scores():
    k1, k2 = 8, 3
    m = ktp(k1=k1, k2=k2, lam=0.2)
    cur, hist, mask = inputs(b=6, k1=k1, seed=3)
    mask[1, :4] = False
    mask[2, [0, 3, 6]] = False
    mask[3, :6] = False  # 2 real frames < K2
    mask[4, :] = False
    with torch.no_grad():
        info = m(cur, hist, mask).info
    s, sel = info["scores"], info["selected"]
    assert sel.dtype == torch.long and sel.shape == (6, k2)
    for b in range(6):
        real = sorted((i for i in range(k1) if mask[b, i]), key=lambda i: -float(s[b, i]))
        n_real = min(k2, len(real))
        assert sel[b, :n_real].tolist() == real[:n_real]  # brute force, descending score
        assert mask[b, sel[b, n_real:]].logical_not().all()  # padding only once reals run out
        assert info["selected_mask"][b].tolist() == [True] * n_real + [False] * (k2 - n_real)
        assert len(set(sel[b].tolist())) == k2


def test_weights_follow_eq2():
    k1, lam = 8, 0.8
    m = ktp(k1=k1, k2=4, lam=lam)
    cur, hist, mask = inputs(k1=k1)
    mask[0, :6] = False  # 2 real frames: the last two slots are padding with w = 0
    with torch.no_grad():
        info = m(cur, hist, mask).info
    i = info["selected"].double() + 1  # paper index, 1..K1
    w = torch.exp(-lam * (1 - torch.exp(-(k1 - i)))) * info["selected_mask"]
    torch.testing.assert_close(info["weights"].double(), w, atol=1e-6, rtol=0)
    assert info["weights"][0, 2:].eq(0).all() and info["weights"][1:].gt(math.exp(-lam)).all()


def test_only_selected_real_frames_reach_the_fused_tokens():
    m = ktp(k1=8, k2=3)
    cur, hist, mask = inputs(k1=8)
    mask[0, :2] = False
    with torch.no_grad():
        out = m(cur, hist, mask)
        sel = out.info["selected"]
        hist2 = hist.clone()
        hist2[0, :2] = 100 * torch.randn(2, N, D)  # padding content
        out2 = m(cur, hist2, mask)
        # a real frame that stays unselected: scaled towards zero it keeps a low score
        unsel = [i for i in range(8) if mask[1, i] and i not in sel[1]][0]
        hist3 = hist.clone()
        hist3[1, unsel] *= 0.999
        out3 = m(cur, hist3, mask)
    torch.testing.assert_close(out2.context, out.context, atol=1e-6, rtol=0)
    assert torch.equal(out3.info["selected"], sel)
    torch.testing.assert_close(out3.context, out.context, atol=1e-6, rtol=0)
    hist4 = hist.clone()
    hist4[1, sel[1, 0]] += torch.randn(N, D)
    with torch.no_grad():
        assert (m(cur, hist4, mask).context[1] - out.context[1]).abs().max() > 1e-3


# --------------------------------------------------------------------------- score gradients


def _grads(score_grad: str):
    m = ktp(k1=8, k2=3, score_grad=score_grad).train()
    cur, hist, mask = inputs(k1=8)
    out = m(cur, hist, mask)
    target = torch.randn(out.context.shape, generator=torch.Generator().manual_seed(5))
    (out.context * target).sum().backward()
    heads = {"quality_head": m.quality_head[0].weight, "w_q": m.w_q.weight, "w_k": m.w_k.weight}
    return (
        out,
        {k: (0.0 if p.grad is None else float(p.grad.abs().sum())) for k, p in heads.items()},
        m.blocks[0].attn.q.weight.grad,
    )


@pytest.mark.parametrize("score_grad", ["straight_through", "residual"])
def test_score_heads_get_gradient(score_grad):
    _, grads, fusion_grad = _grads(score_grad)
    assert all(g > 0 for g in grads.values()), grads
    assert fusion_grad is not None and fusion_grad.abs().sum() > 0


def test_no_score_gradient_under_none():
    _, grads, fusion_grad = _grads("none")
    assert all(g == 0 for g in grads.values()), grads
    assert fusion_grad is not None and fusion_grad.abs().sum() > 0


def test_score_grad_leaves_the_forward_unchanged():
    outs = [_grads(g)[0] for g in ("none", "straight_through", "residual")]
    for out in outs[1:]:
        assert torch.equal(out.context, outs[0].context)
        assert torch.equal(out.info["selected"], outs[0].info["selected"])


# --------------------------------------------------------------------------- KTP arguments


def test_history_length_mismatch_names_both_numbers():
    m = ktp(k1=20)
    cur, hist, mask = inputs(k1=8)
    with pytest.raises(ValueError, match=r"history=20.*got 8 history frames"):
        m(cur, hist, mask)


def test_k2_larger_than_k1_is_rejected():
    with pytest.raises(ValueError, match=r"k2=5 with history=4"):
        KeyFrameTemporalPerception(D, history=4, k2=5)
    with pytest.raises(ValueError, match="score_grad"):
        KeyFrameTemporalPerception(D, history=4, score_grad="soft")


# --------------------------------------------------------------------------- TP and RNN


@pytest.mark.parametrize(
    "make",
    [
        lambda k1: UnfilteredHistory(D, history=k1, heads=2),
        lambda k1: GRUHistory(D),
    ],
    ids=["tp", "rnn"],
)
def test_baselines_honour_the_mask(make):
    k1 = 6
    torch.manual_seed(0)
    m = make(k1).eval()
    cur, hist, mask = inputs(b=3, k1=k1)
    mask[0, :3] = False
    mask[1, [1, 4]] = False  # holes in the middle too
    mask[2] = False
    with torch.no_grad():
        out = m(cur, hist, mask)
        hist2 = hist.clone()
        hist2[~mask] = 50 * torch.randn(int((~mask).sum()), N, D)
        out2 = m(cur, hist2, mask)
        assert torch.isfinite(out.context).all()
        torch.testing.assert_close(out2.context, out.context, atol=1e-6, rtol=0)
        for b, i in [(0, 3), (0, 5), (1, 0), (1, 2), (1, 5)]:  # every real frame matters
            hist3 = hist.clone()
            hist3[b, i] += torch.randn(N, D)
            assert (m(cur, hist3, mask).context[b] - out.context[b]).abs().max() > 1e-4
    assert out.context.shape == cur.shape


def test_tp_attends_to_every_real_frame():
    m = UnfilteredHistory(D, history=6, heads=2).eval()
    cur, hist, mask = inputs(b=2, k1=6)
    mask[0, :2] = False
    with torch.no_grad():
        att = m(cur, hist, mask).info["frame_attention"]
    assert (att[mask] > 0).all() and (att[~mask] == 0).all()
    assert (att.sum(1) < 1).all()  # the rest goes to the current frame's own tokens
    with pytest.raises(ValueError, match=r"history=6.*got 4 history frames"):
        m(cur, hist[:, :4], mask[:, :4])


# --------------------------------------------------------------------------- composition


def test_tex_encoder_ktp_and_mlp_planner_compose():
    spec = DataSpec(
        image_channels=3,
        image_size=(32, 32),
        ego_dim=5,
        goal_dim=5,
        horizon=4,
        history=20,
        stride=5,
    )
    w = 16
    node = {
        "encoder": {
            "name": "tex",
            "in_channels": 3,
            "ego_dim": 5,
            "out_dim": w,
            "widths": [8, 16],
            "blocks": [1, 1],
            "heads": 2,
        },
        "temporal": {"name": "ktp", "dim": w, "history": 20, "k2": 3, "heads": 2},
        "planner": {
            "name": "mlp",
            "in_dim": w,
            "goal_dim": 5,
            "ego_dim": 5,
            "horizon": 4,
            "hidden": w,
            "layers": 1,
            "heads": 2,
        },
        "losses": [{"name": "waypoint_l1", "weight": 1.0}],
    }
    model, losses = build_model(node, spec)  # includes the dry run
    batch = spec.example_batch(2)
    batch["history_mask"][0, :18] = False
    out = model(batch)
    assert out["temporal"]["selected"].shape == (2, 3)
    assert out["temporal"]["selected_mask"][0].tolist() == [True, True, False]
    total, _ = losses(batch, out)
    total.backward()
    assert model.encoder.backbone[0].weight.grad is not None
