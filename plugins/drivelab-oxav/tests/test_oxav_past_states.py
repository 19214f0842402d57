"""Past states as status tokens (Open X-AV Table 5 row 5, ``model.planner.past_states``): the
window rule, the closed-loop agent giving the planner exactly what the windows hold, the two
extra tokens reading only the P most recent real states, and the errors."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from drivelab_oxav.ltf import LTFPlanner
from drivelab_oxav.status import StatusContext

from drivelab.data.labels import episode_past_states, past_steps
from drivelab.errors import DataError
from drivelab.schema import EGO_SCALE, PAST_SCALE, PAST_STATES, WAYPOINT_STEPS

D, G, E, H = 16, 5, 5, 4


def _model(planner):
    """A tiny DrivingModel (LTF encoder, no history) around ``planner``, and its data spec."""
    from drivelab_oxav.encoder import LatentTransFuserEncoder

    from drivelab.contracts import DataSpec
    from drivelab.model import DrivingModel
    from drivelab_basic.temporal import CurrentFrameOnly

    encoder = LatentTransFuserEncoder(
        3, E, out_dim=D, widths=[8], blocks=[1], heads=2, bev_grid=2, fusion_layers=1
    )
    spec = DataSpec(
        image_channels=3, image_size=(16, 16), ego_dim=E, goal_dim=G, horizon=H, history=0
    )
    return DrivingModel(encoder, CurrentFrameOnly(D), planner), spec


def _inputs(b: int = 3, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    past = torch.randn(b, PAST_STATES, 3, generator=g)
    mask = torch.ones(b, PAST_STATES, dtype=torch.bool)
    return (
        torch.randn(b, 4, D, generator=g),
        torch.randn(b, G, generator=g),
        torch.randn(b, E, generator=g),
        past,
        mask,
    )


def test_the_window_rule_on_a_hand_episode():
    """x = 2 m per step along heading 0, speed 20 m/s: at t = 12 the past steps are -8, -3,
    2, 7; the first two are before the start (masked, zero), the others 20 m and 10 m behind."""
    steps = np.arange(30)
    pose = np.stack([2.0 * steps, np.zeros(30), np.zeros(30)], -1)
    ego = np.zeros((30, 5), np.float32)
    ego[:, 0] = 20.0
    assert past_steps(12).tolist() == [12 - WAYPOINT_STEPS * k for k in (4, 3, 2, 1)]
    past, mask = episode_past_states(pose, ego, 12)
    assert mask.tolist() == [False, False, True, True]
    np.testing.assert_allclose(past[:2], 0.0)
    np.testing.assert_allclose(past[2:, 0], [-20.0 / PAST_SCALE, -10.0 / PAST_SCALE], rtol=1e-6)
    np.testing.assert_allclose(past[2:, 1], 0.0, atol=1e-7)
    np.testing.assert_allclose(past[2:, 2], 20.0 / EGO_SCALE[0])
    # heading pi/2 (driving +y in the world): the same trail is still straight behind (x < 0)
    turned = np.stack([np.zeros(30), 2.0 * steps, np.full(30, np.pi / 2)], -1)
    past_t, _ = episode_past_states(turned, ego, 12)
    np.testing.assert_allclose(past_t, past, atol=1e-6)


def test_status_tokens_read_only_the_p_most_recent_real_states():
    torch.manual_seed(0)
    status = StatusContext(D, G, E, num_tokens=4, past_states=2)
    ctx, goal, ego, past, mask = _inputs()
    keys = status(ctx, goal, ego, past, mask)
    assert keys.shape == (3, 4 + 5, D)  # N + command, goal, ego, past positions, past speeds
    older = past.clone()
    older[:, :2] += 5.0  # the two oldest of 4: outside P = 2
    torch.testing.assert_close(status(ctx, goal, ego, older, mask), keys)
    newer = past.clone()
    newer[:, -1, 2] += 1.0  # the latest speed
    assert not torch.allclose(status(ctx, goal, ego, newer, mask), keys)
    masked = mask.clone()
    masked[:, -2] = False  # a state before the episode start: its values do not count
    base = status(ctx, goal, ego, past, masked)
    moved = past.clone()
    moved[:, -2] += 3.0
    torch.testing.assert_close(status(ctx, goal, ego, moved, masked), base)
    assert not torch.allclose(base, keys)  # the mask itself is an input
    without = StatusContext(D, G, E, num_tokens=4)
    assert without(ctx, goal, ego).shape == (3, 4 + 3, D)


def test_ltf_reads_past_states_only_when_asked():
    torch.manual_seed(0)
    off = LTFPlanner(D, G, E, H, token_grid=2, heads=2, layers=1)
    on = LTFPlanner(D, G, E, H, token_grid=2, heads=2, layers=1, past_states=4)
    assert off.reads == () and on.reads == ("ego_past", "ego_past_mask")
    ctx, goal, ego, past, mask = _inputs()
    wp = on(ctx, goal, ego, past, mask).waypoints
    assert not torch.allclose(on(ctx, goal, ego, past + 1.0, mask).waypoints, wp)
    with pytest.raises(ValueError, match="ego_past"):
        on(ctx, goal, ego)
    with pytest.raises(ValueError, match="past_states=5"):
        LTFPlanner(D, G, E, H, past_states=PAST_STATES + 1)


def test_a_batch_without_past_states_names_the_planner():
    model, spec = _model(LTFPlanner(D, G, E, H, token_grid=2, heads=2, layers=1, past_states=2))
    batch = spec.example_batch(2)
    assert model(batch)["waypoints"].shape == (2, H, 2)
    del batch["ego_past"]
    with pytest.raises(DataError, match="planner 'LTFPlanner' reads \\['ego_past'\\]"):
        model(batch)


def test_the_agent_gives_the_planner_what_the_training_windows_hold():
    """Drive an LTF agent (2 Hz plans) along a curving recorded trail: at every plan step the
    planner's ego_past equals the dataset window rule on the same episode arrays."""
    from drivelab.eval.agent import ModelAgent
    from drivelab.sim.control import PIDController

    torch.manual_seed(0)
    planner = LTFPlanner(D, G, E, H, token_grid=2, heads=2, layers=1, past_states=4).eval()
    seen: list[dict] = []
    planner.register_forward_pre_hook(
        lambda mod, args, kwargs: seen.append({k: v.clone() for k, v in kwargs.items()}),
        with_kwargs=True,
    )
    model, spec = _model(planner)
    agent = ModelAgent(SimpleNamespace(model=model, spec=spec), PIDController(), plan_every=5)
    n = 33
    heading = 0.02 * np.arange(n)
    pose = np.stack([np.cumsum(np.cos(heading)), np.cumsum(np.sin(heading)), heading], -1)
    ego = np.zeros((n, 5), np.float32)
    ego[:, 0] = 8.0 + 0.1 * np.arange(n)
    agent.reset()
    for t in range(n):
        record = {
            "image": np.zeros((3, 16, 16), np.uint8),
            "command": np.int8(1),
            "ego": ego[t],
            "goal_xy": np.array([30.0, 0.0], np.float32),
            "pose": pose[t].astype(np.float32),
        }
        agent.act(None, record)
    plan_steps = list(range(0, n, 5))
    assert len(seen) == len(plan_steps)
    for t, got in zip(plan_steps, seen, strict=True):
        want, mask = episode_past_states(pose.astype(np.float32), ego, t)
        assert got["ego_past_mask"][0].tolist() == mask.tolist(), t
        np.testing.assert_allclose(got["ego_past"][0].numpy(), want, atol=1e-5, err_msg=str(t))
    assert seen[-1]["ego_past_mask"].all()  # the late plans see 2 s of real states
    assert len(agent.trail) <= WAYPOINT_STEPS * PAST_STATES + 1  # no unbounded memory


def test_the_agent_refuses_a_planner_input_the_loop_cannot_give():
    from drivelab.eval.agent import ModelAgent
    from drivelab.sim.control import PIDController

    planner = LTFPlanner(D, G, E, H, token_grid=2, heads=2, layers=1)
    planner.reads = ("lidar",)
    model, spec = _model(planner)
    with pytest.raises(ValueError, match="lidar"):
        ModelAgent(SimpleNamespace(model=model, spec=spec), PIDController(), plan_every=5)


def test_synthetic_windows_carry_real_past_states_behind_the_ego():
    from drivelab.data.synthetic import SyntheticSource

    spec = dict(image_channels=3, image_size=16, ego_dim=E, goal_dim=G, horizon=H, history=0)
    window = SyntheticSource(spec, train_windows=4, val_windows=2).dataset("train")[0]
    past = window["ego_past"]
    assert past.shape == (PAST_STATES, 3) and bool(window["ego_past_mask"].all())
    assert (past[:, 0] <= 0).all() and bool((past[1:, 0] >= past[:-1, 0]).all())  # behind, in order
