"""Open X-AV planners (plugin drivelab-oxav): DiffusionLTF's equations, ensembling, LTF, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from drivelab_oxav.diffusion import DiffusionLTFPlanner, ddim_scheduler, ddim_timesteps
from drivelab_oxav.ensemble import ensemble
from drivelab_oxav.losses import DiffusionLoss, TrajectoryL1, positive_index, soft_target
from drivelab_oxav.ltf import LTFPlanner
from drivelab_oxav.vocab import furthest_point_sampling, kmeans, load_vocab

from drivelab.errors import CompositionError, DataError

D, G, E, H, K = 16, 5, 5, 4, 6


def _vocab(tmp_path: Path, k: int = K) -> Path:
    """A hand-written vocabulary file (no dataset: the fingerprint check is skipped)."""
    anchors = np.stack(
        [
            np.stack([np.arange(1, H + 1) * s, np.full(H, lat)], -1)
            for s, lat in zip(np.linspace(1, 6, k), np.linspace(-3, 3, k), strict=True)
        ]
    ).astype(np.float32)
    path = tmp_path / f"fps-k{k}.npz"
    np.savez(
        path,
        anchors=anchors,
        center=np.array([10.0, 0.0], np.float32),
        half=np.array([15.0, 5.0], np.float32),
    )
    import hashlib

    meta = {
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "dataset": "x",
        "dataset_fingerprint": "none",
    }
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path


def _planner(tmp_path: Path, **kw) -> DiffusionLTFPlanner:
    torch.manual_seed(0)
    args = dict(
        in_dim=D,
        goal_dim=G,
        ego_dim=E,
        horizon=H,
        vocab=str(_vocab(tmp_path)),
        num_anchors=K,
        heads=2,
        encoder_layers=1,
        decoder_layers=1,
        token_grid=2,
    )
    args.update(kw)
    return DiffusionLTFPlanner(**args)


def _inputs(b: int = 3):
    g = torch.Generator().manual_seed(1)
    return (
        torch.randn(b, 4, D, generator=g),
        torch.randn(b, G, generator=g),
        torch.randn(b, E, generator=g),
    )


def test_training_noise_goes_on_the_anchors_at_a_truncated_timestep(tmp_path, monkeypatch):
    planner = _planner(tmp_path, truncation=10, inference_start=10).train()
    noise = torch.randn(64, K, H, 2)
    monkeypatch.setattr(planner, "_noise", lambda b, like: noise[:b])
    out = planner(*_inputs(64))
    t = out.extras["timestep"]
    assert int(t.max()) < 10 and int(t.min()) >= 0 and len(t.unique()) > 1
    # x_t = sqrt(abar_t) a + sqrt(1 - abar_t) eps on the normalised anchors a, clamped
    abar = ddim_scheduler(1000).alphas_cumprod[t].view(-1, 1, 1, 1)
    a = planner.normalise(planner.anchors)[None]
    expected = (abar.sqrt() * a + (1 - abar).sqrt() * noise).clamp(-1, 1)
    torch.testing.assert_close(
        planner.normalise(out.extras["corrupted"]), expected, rtol=1e-5, atol=1e-5
    )


def test_eq1_soft_target_sums_to_one_and_peaks_at_the_nearest_candidate():
    gt = torch.tensor([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]]])
    cand = torch.stack([gt[0] + 3.0, gt[0] + 0.1, gt[0] - 1.0], 0)[None]  # [1,3,H,2]
    y = soft_target(cand, gt)
    torch.testing.assert_close(y.sum(-1), torch.ones(1))
    assert int(y.argmax()) == 1
    err = (cand - gt[:, None]).norm(dim=-1).mean(-1)
    torch.testing.assert_close(y, torch.exp(-err) / torch.exp(-err).sum())


def test_the_positive_is_the_nearest_corrupted_anchor_not_the_nearest_candidate():
    gt = torch.zeros(1, H, 2)
    corrupted = torch.stack(
        [torch.full((H, 2), 5.0), torch.full((H, 2), 0.5), torch.full((H, 2), 2.0)]
    )[None]
    # candidate 2 lies nearest to the ground truth, but anchor 1 was the nearest corrupted one
    cand = torch.stack([torch.full((H, 2), 4.0), torch.full((H, 2), 1.5), torch.full((H, 2), 0.1)])[
        None
    ]
    assert int(positive_index(corrupted, gt)) == 1
    logits = torch.zeros(1, 3)
    terms = DiffusionLoss()(
        {"waypoints": gt},
        {"planner": {"candidates": cand, "logits": logits, "corrupted": corrupted}},
    )
    pos = cand[0, 1]
    avg = torch.nn.functional.smooth_l1_loss(pos, gt[0])
    fin = torch.nn.functional.smooth_l1_loss(pos[-1], gt[0, -1])
    torch.testing.assert_close(terms["denoise"], avg + fin)
    y = soft_target(cand, gt)
    torch.testing.assert_close(terms["cls"], -(y * logits.log_softmax(-1)).sum())


def test_ddim_steps_are_evenly_spaced_and_match_the_schedulers_own_step():
    assert ddim_timesteps(20, 2, 1000) == ([20, 10], 100)
    assert ddim_timesteps(20, 5, 1000) == ([20, 16, 12, 8, 4], 250)
    with pytest.raises(CompositionError, match="multiple"):
        ddim_timesteps(20, 3, 1000)
    sched = ddim_scheduler(1000)
    _, n = ddim_timesteps(20, 1, 1000)  # one step over the full truncated span: 20 -> 0
    sched.set_timesteps(n)
    g = torch.Generator().manual_seed(0)
    x_t, x0 = torch.randn(5, H, 2, generator=g), torch.randn(5, H, 2, generator=g)
    prev = sched.step(x0, 20, x_t, eta=0.0).prev_sample
    ab = sched.alphas_cumprod
    eps = (x_t - ab[20].sqrt() * x0) / (1 - ab[20]).sqrt()
    torch.testing.assert_close(prev, ab[0].sqrt() * x0 + (1 - ab[0]).sqrt() * eps)


def test_sampler_feeds_each_step_the_schedulers_update(tmp_path, monkeypatch):
    planner = _planner(tmp_path, inference_start=20, inference_steps=2).eval()
    seen = []
    x0_fixed = torch.rand(3, K, H, 2) - 0.5

    class Fixed(torch.nn.Module):  # predicts the same x0 at every step
        def forward(self, noisy, t, keys, shared=False):
            seen.append((noisy.clone(), int(t[0])))
            return x0_fixed, torch.zeros(noisy.shape[0], K)

    planner.denoiser = Fixed()
    with torch.no_grad():
        planner(*_inputs(3))
    assert [t for _, t in seen] == [20, 10]
    sched = ddim_scheduler(1000)
    sched.set_timesteps(100)
    expected = sched.step(x0_fixed, 20, seen[0][0], eta=0.0).prev_sample
    torch.testing.assert_close(seen[1][0], expected)


def test_n1_without_blend_is_the_single_best_proposal(tmp_path):
    planner = _planner(tmp_path, proposals=1, ltf_blend=0.0).eval()
    with torch.no_grad():
        out = planner(*_inputs(4))
    best = out.extras["logits"].argmax(-1)
    torch.testing.assert_close(out.waypoints, out.extras["candidates"][torch.arange(4), best])
    cand, logits = torch.randn(2, 5, H, 2), torch.randn(2, 5)
    mean, _ = ensemble(cand, logits, 1, 100.0)
    torch.testing.assert_close(mean, cand[torch.arange(2), logits.argmax(-1)])


def test_grouping_sums_scores_within_a_mode_and_averages_it():
    # proposal 0 scores best alone, but 1 and 2 share a mode whose summed probability wins
    base = torch.zeros(H, 2)
    cand = torch.stack([base + 10.0, base, base + 0.2, base - 20.0])[None]
    logits = torch.tensor([[1.0, 0.8, 0.7, -5.0]])
    mean, info = ensemble(cand, logits, 3, radius=0.5)
    torch.testing.assert_close(mean[0], base + 0.1)
    assert info["group_size"].tolist() == [2]
    assert info["groups"][0].tolist() == [0, 1, 1]
    # a radius that merges nothing: the single best proposal again
    mean, _ = ensemble(cand, logits, 3, radius=0.01)
    torch.testing.assert_close(mean[0], base + 10.0)


def test_ltf_blend_averages_the_best_group_with_the_ltf_head(tmp_path):
    planner = _planner(tmp_path, proposals=3, group_radius=2.0, ltf_blend=0.5).eval()
    with torch.no_grad():
        out = planner(*_inputs(2))
        planner.set_inference(ltf_blend=0.0)
        alone = planner(*_inputs(2))
    torch.testing.assert_close(
        out.waypoints, 0.5 * alone.waypoints + 0.5 * out.extras["ltf_waypoints"]
    )


def test_fixed_inference_noise_is_deterministic_and_batch_invariant(tmp_path):
    planner = _planner(tmp_path).eval()
    ctx, goal, ego = _inputs(3)
    with torch.no_grad():
        a = planner(ctx, goal, ego).waypoints
        b = planner(ctx[1:2], goal[1:2], ego[1:2]).waypoints
    torch.testing.assert_close(a[1:2], b, rtol=1e-5, atol=1e-5)


def test_the_shared_first_step_equals_the_per_row_one(tmp_path):
    # the first DDIM step from the fixed noise runs its key-free part once for the batch
    planner = _planner(tmp_path, decoder_layers=2).eval()
    ctx, goal, ego = _inputs(4)
    calls = []
    forward = planner.denoiser.forward
    planner.denoiser.forward = lambda *a, **kw: calls.append(kw.get("shared")) or forward(*a, **kw)
    with torch.no_grad():
        keys = planner.status(ctx, goal, ego)
        t = torch.full((4,), planner.timesteps[0])
        noisy = planner.corrupt(t, planner._noise(4, keys))
        assert torch.equal(noisy, noisy[:1].expand_as(noisy))
        per_row = forward(noisy, t, keys)
        shared = forward(noisy, t, keys, shared=True)
        planner(ctx, goal, ego)
    for a, b in zip(per_row, shared, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
    assert calls == [True, False]  # the sampler shares step 1 only (step 2's input differs)
    planner.set_inference(inference_steps=2)
    planner.inference_noise = "random"  # rows differ: nothing is shared
    calls.clear()
    with torch.no_grad():
        planner(ctx, goal, ego)
    assert calls == [False, False]


def test_more_proposals_than_anchors_is_an_error(tmp_path):
    with pytest.raises(CompositionError, match=f"1 <= N <= {K}"):
        _planner(tmp_path, proposals=K + 1)
    planner = _planner(tmp_path)
    with pytest.raises(CompositionError, match="vocab.k"):
        planner.set_inference(proposals=K + 1)
    with pytest.raises(CompositionError, match="truncation"):
        planner.set_inference(inference_start=60)


def test_training_without_a_vocabulary_says_how_to_build_it(tmp_path):
    planner = _planner(tmp_path, vocab=str(tmp_path / "missing.npz")).train()
    with pytest.raises(DataError, match="drivelab_oxav.vocab"):
        planner(*_inputs(2))


def test_a_vocabulary_from_another_dataset_is_refused(tmp_path):
    from drivelab.data.manifest import Manifest

    path = _vocab(tmp_path)
    other = tmp_path / "other"
    Manifest.load_or_create(other, image_size=16, bev_size=8, horizon=4, collection={}).save()
    with pytest.raises(DataError, match="another dataset"):
        load_vocab(path, other)
    with pytest.raises(DataError, match="another dataset"):
        _planner(tmp_path, dataset=str(other))
    path.write_bytes(path.read_bytes()[:-3] + b"abc")
    with pytest.raises(DataError, match="sha256"):
        load_vocab(path)


def test_vocab_num_anchors_mismatch(tmp_path):
    with pytest.raises(DataError, match="num_anchors"):
        _planner(tmp_path, vocab=str(_vocab(tmp_path, k=K + 2)))


def test_furthest_point_sampling_and_kmeans():
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    trajs = np.concatenate(
        [np.repeat(c[None, None], 30, 0) + rng.normal(0, 0.1, (30, H, 2)) for c in centres]
    ).astype(np.float32)
    picked = trajs[furthest_point_sampling(trajs, 3)]
    # one anchor per cluster
    owners = {int(np.argmin(np.linalg.norm(centres - p.mean(0), axis=1))) for p in picked}
    assert owners == {0, 1, 2}
    means = kmeans(trajs, 3, seed=0)
    assert sorted(int(np.argmin(np.linalg.norm(centres - m.mean(0), axis=1))) for m in means) == [
        0,
        1,
        2,
    ]
    with pytest.raises(DataError, match="at least"):
        furthest_point_sampling(trajs[:2], 3)


def test_ltf_planner_and_l1_masks_rows_without_trajectory():
    torch.manual_seed(0)
    planner = LTFPlanner(D, G, E, H, token_grid=2, heads=2, layers=1)
    ctx, goal, ego = _inputs(3)
    wp = planner(ctx, goal, ego).waypoints
    assert wp.shape == (3, H, 2)
    gt = torch.zeros(3, H, 2)
    has = torch.tensor([True, False, True])
    terms = TrajectoryL1()({"waypoints": gt, "has_trajectory": has}, {"waypoints": wp})
    torch.testing.assert_close(terms["trajectory_l1"], wp[has].abs().mean())
    with pytest.raises(ValueError, match="token_grid"):
        planner(torch.randn(3, 9, D), goal, ego)


def test_the_agent_samples_only_at_planning_steps(tmp_path):
    """2 Hz planning: the held plan is re-timed between plans, never re-sampled."""
    from types import SimpleNamespace

    from drivelab_oxav.encoder import LatentTransFuserEncoder

    from drivelab.contracts import DataSpec
    from drivelab.eval.agent import ModelAgent
    from drivelab.model import DrivingModel
    from drivelab.sim.control import PIDController
    from drivelab_basic.temporal import CurrentFrameOnly

    planner = _planner(tmp_path, inference_steps=2).eval()
    calls = []
    planner.denoiser.register_forward_hook(lambda *a: calls.append(1))
    encoder = LatentTransFuserEncoder(
        3, E, out_dim=D, widths=[8], blocks=[1], heads=2, bev_grid=2, fusion_layers=1
    )
    spec = DataSpec(
        image_channels=3, image_size=(16, 16), ego_dim=E, goal_dim=G, horizon=H, history=4, stride=5
    )
    model = DrivingModel(encoder, CurrentFrameOnly(D), planner)
    agent = ModelAgent(SimpleNamespace(model=model, spec=spec), PIDController(), plan_every=5)
    agent.reset()
    for t in range(12):
        record = {
            "image": np.zeros((3, 16, 16), np.uint8),
            "command": np.int8(1),
            "ego": np.array([10.0, 0, 0, 0, 0], np.float32),
            "goal_xy": np.array([30.0, 0.0], np.float32),
            "pose": np.array([1.0 * t, 0.0, 0.0], np.float32),
        }
        agent.act(None, record)
    assert len(calls) == 3 * 2  # plans at t = 0, 5, 10, two DDIM steps each


def test_planner_overrides_reach_a_checkpoints_planner_and_bad_ones_are_named(tmp_path, smoke_run):
    """``smoke_run`` (drivelab.testing's session fixture): a finished smoke training of the
    default model, whose checkpoint's weights this test rebuilds around an LTF planner."""
    from drivelab.training.checkpoint import load_model
    from drivelab.training.imitation import ImitationModule

    model = {
        "encoder": {
            "name": "ltf",
            "in_channels": 3,
            "ego_dim": E,
            "out_dim": D,
            "widths": [8],
            "blocks": [1],
            "heads": 2,
            "bev_grid": 2,
            "fusion_layers": 1,
        },
        "temporal": {"name": "none", "dim": D},
        "planner": {
            "name": "diffusion",
            "in_dim": D,
            "goal_dim": G,
            "ego_dim": E,
            "horizon": H,
            "vocab": str(_vocab(tmp_path)),
            "num_anchors": K,
            "heads": 2,
            "encoder_layers": 1,
            "decoder_layers": 1,
            "token_grid": 2,
        },
        "losses": [{"name": "diffusion"}],
    }
    spec = {
        "image_channels": 3,
        "image_size": 16,
        "ego_dim": E,
        "goal_dim": G,
        "horizon": H,
        "history": 0,
        "stride": 5,
    }
    module = ImitationModule(model=model, spec=spec, optimizer={})
    path = tmp_path / "m.ckpt"
    torch.save(
        {
            "state_dict": module.state_dict(),
            "hyper_parameters": {"model": model, "spec": spec, "optimizer": {}},
        },
        path,
    )
    loaded = load_model(path, {"proposals": 4, "ltf_blend": 0.5})
    assert loaded.model.planner.proposals == 4 and loaded.model.planner.ltf_blend == 0.5
    torch.testing.assert_close(loaded.model.planner.anchors, module.model.planner.anchors)
    with pytest.raises(CompositionError, match="planner_overrides"):
        load_model(path, {"propsals": 4})
    with pytest.raises(CompositionError, match="no inference-time arguments"):
        load_model(smoke_run / "checkpoints" / "last.ckpt", {"proposals": 2})
