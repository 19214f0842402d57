"""BYOL-Drive (plugin drivelab-byol): the equations, the recurrence, the closed-loop state and
the errors; each test can fail."""

from __future__ import annotations

import math

import pytest
import torch
from drivelab_byol.encoder import SpatialStateEncoder, split_tokens, tokens_of
from drivelab_byol.gaussian import ema_update, reparameterise, tau_schedule, w2_squared
from drivelab_byol.lift import camera_rays, frustum_points
from drivelab_byol.losses import BEVHead, PredictionW2, WaypointMSE
from drivelab_byol.world_model import BYOLWorldModel

from drivelab.compose import example_chunk_batch
from drivelab.contracts import DataSpec
from drivelab.errors import CompositionError
from drivelab.model import build_model

SPEC = DataSpec(
    image_channels=3,
    image_size=(32, 32),
    ego_dim=5,
    goal_dim=5,
    horizon=4,
    history=2,
    stride=5,
    sensor="front",
)
GRID = [8, 8]
SIZES = dict(widths=[8, 16], blocks=[1, 1], lift_channels=8, bev_channels=8, depth=[2.0, 50.0, 8])
BEV = dict(
    name="byol_bev",
    weight=0.5,
    state_channels=2,
    hidden_dim=32,
    grid=GRID,
    resolution=4.0,
    ahead=32.0,
)


def _model_cfg(predict: bool = True, losses=None) -> dict:
    return {
        "encoder": {
            "name": "byol",
            "image_size": [32, 32],
            "grid": GRID,
            "resolution": 4.0,
            "state_channels": 2,
            **SIZES,
        },
        "temporal": {
            "name": "byol",
            "in_dim": 4,
            "grid": GRID,
            "hidden": 32,
            "embed": 32,
            "predictor_hidden": 32,
            "predict": predict,
        },
        "planner": {
            "name": "mlp",
            "in_dim": 2 * 64 + 32,
            "goal_dim": 5,
            "ego_dim": 5,
            "horizon": 4,
            "pool": "mean",
        },
        "losses": losses
        or [
            {"name": "waypoint_mse", "weight": 0.1},
            BEV,
            {"name": "byol_pred", "weight": 1.0},
        ],
    }


def _batch(chunks: int = 2, length: int = 5, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    b = example_chunk_batch(SPEC, chunks, length)
    ch = b["chunk"]
    ch["image"] = torch.randint(0, 256, ch["image"].shape, generator=g, dtype=torch.uint8)
    ch["bev"] = (torch.rand(ch["bev"].shape, generator=g) > 0.7).to(torch.uint8) * 255
    ch["action_interval"] = torch.rand(ch["action_interval"].shape, generator=g) * 2 - 1
    b["waypoints"] = torch.rand(b["waypoints"].shape, generator=g) * 5
    # each chunk's window mid-chunk: its frame has a next frame (L_pred's pair at a window)
    b["window_index"] = torch.arange(chunks) * length + length // 2
    return b


# ------------------------------------------------------------------ closed forms


def test_w2_between_diagonal_gaussians_matches_a_hand_computation():
    m1, s1 = torch.tensor([[1.0, 2.0]]), torch.tensor([[0.5, 2.0]])
    m2, s2 = torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 1.0]])
    # ||μ1 - μ2||² + ||σ1 - σ2||² = (1 + 4) + (0.25 + 1)
    assert w2_squared(m1, s1, m2, s2, dims=1).item() == pytest.approx(6.25)
    # the same Gaussians: 0; only σ differs: the σ term alone
    assert w2_squared(m1, s1, m1, s1, dims=1).item() == 0.0
    assert w2_squared(m1, s1, m1, s2, dims=1).item() == pytest.approx(1.25)


def test_prediction_loss_is_the_w2_per_cell_over_valid_pairs_only():
    c, length, ch = 1, 3, 2
    shape = (c, length, ch, 2, 2)
    info = {
        "pred_mean": torch.ones(shape),
        "pred_std": torch.full(shape, 2.0),
        "target_mean": torch.zeros(shape),
        "target_std": torch.ones(shape),
        "pred_mask": torch.tensor([[True, False, False]]),
    }
    info["pred_mean"][0, 1] = 100.0  # an invalid pair (next frame of another episode) is ignored
    out = PredictionW2()({}, {"temporal": info})["pred_w2"]
    assert out.item() == pytest.approx(1.0 + 1.0)  # per cell: (1-0)² + (2-1)²
    summed = PredictionW2(per_cell=False)({}, {"temporal": info})["pred_w2"]
    assert summed.item() == pytest.approx(2.0 * ch * 4)


def test_reparameterised_sample_has_the_right_mean_and_std():
    mean = torch.tensor([1.5, -2.0, 0.0])
    std = torch.tensor([0.5, 2.0, 0.1])
    g = torch.Generator().manual_seed(0)
    draws = reparameterise(mean.expand(200_000, 3), std.expand(200_000, 3), generator=g)
    assert torch.allclose(draws.mean(0), mean, atol=0.02)
    assert torch.allclose(draws.std(0), std, rtol=0.02)
    # and it is differentiable in μ and σ
    m, s = mean.clone().requires_grad_(), std.clone().requires_grad_()
    reparameterise(m, s).sum().backward()
    assert torch.equal(m.grad, torch.ones(3)) and s.grad is not None


def test_one_ema_step_moves_the_target_by_exactly_one_minus_tau_times_the_gap():
    online = [torch.tensor([1.0, 4.0]), torch.tensor([[2.0]])]
    target = [torch.tensor([0.0, 0.0]), torch.tensor([[10.0]])]
    before = [t.clone() for t in target]
    ema_update(target, online, tau=0.9)
    for t, b, o in zip(target, before, online, strict=True):
        assert torch.allclose(t - b, 0.1 * (o - b))


def test_tau_follows_byols_cosine_schedule_toward_one():
    assert tau_schedule(0.99, 0.0) == pytest.approx(0.99)
    assert tau_schedule(0.99, 0.5) == pytest.approx(0.995)
    assert tau_schedule(0.99, 1.0) == pytest.approx(1.0)
    assert tau_schedule(0.99, 0.7, "constant") == 0.99


def test_the_target_encoder_never_gets_a_gradient_and_follows_the_ema():
    model, losses = build_model(_model_cfg(), SPEC)
    wm = model.temporal
    assert wm.target is not None and all(not p.requires_grad for p in wm.target.parameters())
    # ξ = θ at the start
    for t, o in zip(wm.target.parameters(), model.encoder.parameters(), strict=True):
        assert torch.equal(t, o)
    model.train()
    b = _batch()
    out = model(b)
    # L_pred alone: its gradient reaches E_θ and U_φ, never E_ξ (stop-gradient on targets)
    pred = losses.losses[losses.names.index("byol_pred")](b, out)["pred_w2"]
    pred.backward()
    assert all(p.grad is None for p in wm.target.parameters())
    assert not out["temporal"]["target_mean"].requires_grad
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in wm.predictor.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.encoder.parameters())
    # an optimiser step moves θ; the hook moves ξ by exactly (1 - τ)(θ - ξ)
    torch.optim.SGD(model.parameters(), lr=0.1).step()
    theta = [p.detach().clone() for p in model.encoder.parameters()]
    xi = [p.detach().clone() for p in wm.target.parameters()]
    model.after_optimizer_step(0.0)
    tau = wm.tau_now
    assert tau == pytest.approx(0.99)
    moved = [
        (new - old, (1 - tau) * (th - old))
        for new, old, th in zip(wm.target.parameters(), xi, theta, strict=True)
    ]
    assert any(want.abs().max() > 0 for _, want in moved)
    for got, want in moved:
        assert torch.allclose(got, want, atol=1e-7)


def test_lambda_weights_reach_the_total_loss():
    model, losses = build_model(_model_cfg(), SPEC)
    assert losses.weights == [0.1, 0.5, 1.0]
    b = _batch()
    out = model(b)
    total, terms = losses(b, out)
    want = 0.1 * terms["policy_mse"] + 0.5 * terms["bev_ce"] + 1.0 * terms["pred_w2"]
    assert total.item() == pytest.approx(want.item(), rel=1e-6)


# ------------------------------------------------------------------ recurrence


def test_the_recurrent_state_resets_at_an_episode_boundary_inside_a_chunk():
    model, _ = build_model(_model_cfg(predict=False, losses=[{"name": "waypoint_mse"}]), SPEC)
    model.eval()
    b = _batch(chunks=1, length=6)
    b["chunk"]["first"][0, 3] = True  # a new episode starts at frame 3
    enc = lambda batch: model.encoder(  # noqa: E731
        batch["chunk"]["image"][0].float() / 255, batch["chunk"]["ego"][0]
    )
    out = model.temporal.forward_sequence(enc(b)[None], b["chunk"], model.encoder)
    hidden = out.info["hidden"][0]
    assert hidden[3].abs().max() == 0 and hidden[2].abs().max() > 0
    # frames before the boundary do not reach the context after it
    other = _batch(chunks=1, length=6, seed=1)
    other["chunk"]["image"][0, 3:] = b["chunk"]["image"][0, 3:]
    other["chunk"]["first"][0, 3] = True
    out2 = model.temporal.forward_sequence(enc(other)[None], other["chunk"], model.encoder)
    assert torch.allclose(out.context[0, 3:], out2.context[0, 3:])
    assert not torch.allclose(out.context[0, :3], out2.context[0, :3])


def test_step_by_step_equals_the_sequence_and_the_agent_resets_per_episode():
    from drivelab.eval.agent import ModelAgent

    model, _ = build_model(_model_cfg(predict=False, losses=[{"name": "waypoint_mse"}]), SPEC)
    model.eval()
    b = _batch(chunks=1, length=5)
    frames = b["chunk"]["image"][0].float() / 255
    tokens = model.encoder(frames, b["chunk"]["ego"][0])
    seq = model.temporal.forward_sequence(tokens[None], b["chunk"], model.encoder).context[0]
    state = model.temporal.initial_state(1, tokens)
    for j in range(5):
        out, state = model.temporal.step(tokens[j : j + 1], state, torch.tensor([j == 0]))
        assert torch.allclose(out.context[0], seq[j], atol=1e-6)

    class _Module:  # what ModelAgent reads of a LightningModule
        def __init__(self):
            self.model, self.spec = model, SPEC

    class _PID:
        def reset(self):
            pass

        def control(self, waypoints, speed):
            return waypoints[0]

    agent = ModelAgent(_Module(), _PID(), plan_every=5)
    assert agent.recurrent and not agent.uses_history
    with pytest.raises(ValueError, match="multiple of 5"):
        ModelAgent(_Module(), _PID(), plan_every=3)
    import numpy as np

    record = {
        "front": (frames[0].numpy() * 255).astype(np.uint8),  # SPEC.sensor's field
        "ego": np.zeros(5, np.float32),
        "command": 1,
        "goal_xy": np.zeros(2, np.float32),
        "pose": np.zeros(3, np.float32),
    }
    for _ in range(11):  # frames at t = 0, 5, 10 advance the state
        agent.act(None, record)
    kept = agent.state.clone()
    assert kept.abs().max() > 0
    agent.reset()
    assert agent.state is None
    agent.act(None, record)  # the first frame of a new episode starts from h = 0
    with torch.no_grad():
        _, fresh = model.temporal.step(
            model.encoder(frames[:1], torch.zeros(1, 5)),
            model.temporal.initial_state(1, tokens),
            torch.tensor([True]),
        )
    assert torch.allclose(agent.state, fresh, atol=1e-6)
    assert not torch.allclose(agent.state, kept)


# ------------------------------------------------------------------ geometry and heads


def test_the_optical_axis_meets_the_ground_where_the_pitch_says():
    ray = camera_rays((64, 64), (1, 1), fov=90.0, pitch=10.0)[0, 0]
    height = 1.5
    lam = height / math.sin(math.radians(10.0))  # depth along the axis to the ground
    pts = frustum_points(
        (64, 64), (1, 1), torch.tensor([lam], dtype=torch.float64), 90.0, 10.0, height
    )[0, 0, 0]
    assert pts[2].item() == pytest.approx(0.0, abs=1e-9)
    assert pts[0].item() == pytest.approx(height / math.tan(math.radians(10.0)))
    assert ray[1].item() == pytest.approx(0.0)
    # the leftmost feature column looks left (+y), at 45 degrees for a 90-degree camera
    left = camera_rays((64, 64), (1, 64), fov=90.0, pitch=0.0)[0, 0]
    assert left[1] > 0 and math.degrees(math.atan2(left[1], left[0])) == pytest.approx(
        math.degrees(math.atan(31.5 / 32)), rel=1e-9
    )


def test_the_encoder_gives_one_positive_std_gaussian_per_cell():
    enc = SpatialStateEncoder(image_size=32, grid=GRID, resolution=4.0, state_channels=2, **SIZES)
    tokens = enc(torch.rand(3, 3, 32, 32), torch.zeros(3, 5))
    assert tokens.shape == (3, 64, 4)
    mean, std = split_tokens(tokens, GRID)
    assert mean.shape == (3, 2, 8, 8) and (std > 0).all()
    assert torch.equal(tokens_of(mean, std), tokens)
    assert enc.lift.coverage > 0.5


def test_bev_labels_are_the_rasters_crop_over_the_state():
    head = BEVHead(**{k: v for k, v in BEV.items() if k not in ("name", "weight")})
    raster = torch.zeros(1, 6, 64, 64, dtype=torch.uint8)
    # a vehicle 20 m ahead on the centre line: raster row 48 - 20 = 28, column 32
    raster[0, 2, 28, 32] = 255
    labels = head.labels(raster)  # crop: rows 16..48 (32 m ahead .. the ego), cols 16..48
    assert labels.shape == (1, 4, 32, 32)
    assert labels[0, 2, 12, 16] == 1 and labels.sum() == 1


def test_policy_mse_ignores_padded_waypoints():
    out = {"waypoints": torch.tensor([[[1.0, 0.0], [5.0, 5.0]]])}
    batch = {
        "waypoints": torch.zeros(1, 2, 2),
        "waypoint_mask": torch.tensor([[True, False]]),
    }
    assert WaypointMSE()(batch, out)["policy_mse"].item() == pytest.approx(1.0)


# ------------------------------------------------------------------ errors


def test_tau_outside_zero_one_is_refused():
    for tau in (1.0, -0.1, 1.5):
        with pytest.raises((CompositionError, ValueError), match="tau"):
            BYOLWorldModel(in_dim=4, grid=GRID, tau=tau)


def test_prediction_loss_without_predictions_names_the_switch():
    cfg = _model_cfg(predict=False, losses=[{"name": "byol_pred"}])
    with pytest.raises(CompositionError, match="predict"):
        build_model(cfg, SPEC)


def test_the_lift_uses_the_front_cameras_geometry():
    """Every frustum point projects back, through drivelab.sim.camera, onto the centre of
    its feature cell: the lift and the sensor share one pinhole model."""
    from drivelab.sim.camera import FrontCamera

    cam = FrontCamera(size=(64, 64), fov=80.0, mount_height=1.7, mount_x=0.5, pitch=7.0)
    depths = torch.tensor([3.0, 11.0, 40.0], dtype=torch.float64)
    pts = frustum_points((64, 64), (8, 8), depths, 80.0, 7.0, 1.7, 0.5).numpy()
    u, v, depth = cam.project(pts)
    centres = (torch.arange(8, dtype=torch.float64) + 0.5) * 8
    assert torch.allclose(torch.from_numpy(u[0, 0]), centres, atol=1e-9)
    assert torch.allclose(torch.from_numpy(v[0, :, 0]), centres, atol=1e-9)
    assert torch.allclose(torch.from_numpy(depth[:, 3, 3]), depths, atol=1e-9)


def test_the_encoder_refuses_a_top_down_image_and_another_camera():
    from dataclasses import replace

    with pytest.raises(CompositionError, match="sensor=front"):
        build_model(_model_cfg(), replace(SPEC, sensor="topdown"))
    other = replace(SPEC, sensor_settings={"fov": 60.0, "pitch": 5.0, "mount_height": 1.5})
    with pytest.raises(CompositionError, match="fov: data 60.0 vs encoder 90.0"):
        build_model(_model_cfg(), other)
    same = replace(SPEC, sensor_settings={"fov": 90.0, "pitch": 5.0, "size": [32, 32]})
    build_model(_model_cfg(), same)


def test_the_sparse_splat_is_the_dense_sum_pooling_forward_and_backward():
    enc = SpatialStateEncoder(image_size=32, grid=GRID, resolution=4.0, state_channels=2, **SIZES)
    lift = enc.lift
    feats = torch.rand(2, lift.net.in_channels, 4, 4, requires_grad=True)
    out = lift(feats)
    raw = lift.net(feats)
    depth, ctx = raw[:, : lift.bins].softmax(1), raw[:, lift.bins :]
    lifted = (depth.unsqueeze(1) * ctx.unsqueeze(2)).flatten(2)
    dense = (lifted @ lift.dense_splat()).view_as(out)
    assert torch.allclose(out, dense, atol=1e-6)
    (g1,) = torch.autograd.grad(out.square().sum(), feats)
    (g2,) = torch.autograd.grad(dense.square().sum(), feats)
    assert torch.allclose(g1, g2, atol=1e-5)
    # each (depth bin, feature cell) spreads weight 1 over its cells, or 0 when it leaves
    # the grid (sum pooling: a cell sums every point that falls in it)
    rows = lift.dense_splat().sum(1)
    assert (rows >= 0).all() and (rows <= 1 + 1e-5).all() and rows.max() > 0.9


def test_without_history_grad_only_the_windows_frames_train_the_encoder():
    for history_grad in (True, False):
        cfg = {**_model_cfg(predict=False, losses=[{"name": "waypoint_mse"}])}
        cfg["history_grad"] = history_grad
        model, _ = build_model(cfg, SPEC)
        model.train()
        b = _batch()
        out = model(b)
        mean = out["temporal"]["mean"]  # [C,L,...]; frame 0 is no window (windows: mid-chunk)
        (g_other,) = torch.autograd.grad(
            mean[:, 0].sum(), model.encoder.mean.weight, retain_graph=True, allow_unused=True
        )
        (g_window,) = torch.autograd.grad(mean[:, 2].sum(), model.encoder.mean.weight)
        assert g_window.abs().sum() > 0
        no_grad = g_other is None or g_other.abs().sum() == 0
        assert no_grad != history_grad
        # the state still reads every frame: the windows' context is the same either way
        assert out["temporal"]["loss_mask"].sum() == 2
