"""The closed-loop Agent's FIFO feature buffer: K1 frames, one every `stride` steps."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch
from torch import nn

from drivelab.contracts import (
    DataSpec,
    Encoder,
    Planner,
    PlannerOutput,
    TemporalModule,
    TemporalOutput,
)
from drivelab.eval.agent import ModelAgent, model_inputs
from drivelab.model import DrivingModel
from drivelab.schema import EGO_SCALE, GOAL_SCALE


class FrameIdEncoder(Encoder):
    """Test encoder: one token holding the frame's pixel value (the frame id) and a counter."""

    def __init__(self):
        super().__init__()
        self.in_channels, self.ego_dim, self.out_dim, self.num_tokens = 3, 5, 1, 1
        self.calls = 0

    def forward(self, image, ego):
        self.calls += image.shape[0]
        return image.mean(dim=(1, 2, 3)).view(-1, 1, 1) * 255.0


class RecordingTemporal(TemporalModule):
    """Test temporal module: remembers the history and mask it was given."""

    def __init__(self):
        super().__init__()
        self.in_dim = self.out_dim = 1
        self.seen: list[tuple[list[float], list[bool]]] = []

    def forward(self, current, history, history_mask):
        self.seen.append((history[0, :, 0, 0].tolist(), history_mask[0].tolist()))
        return TemporalOutput(context=current, info={"selected": torch.tensor([[0]])})


class StraightPlanner(Planner):
    def __init__(self):
        super().__init__()
        self.in_dim, self.goal_dim, self.ego_dim, self.horizon = 1, 5, 5, 4
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, context, goal, ego):
        wp = torch.stack([torch.arange(1, 5.0), torch.zeros(4)], dim=-1).unsqueeze(0)
        return PlannerOutput(
            waypoints=wp.expand(context.shape[0], -1, -1),
            extras={"routing": torch.ones(context.shape[0], 2) / 2},
        )


class FakeController:
    def __init__(self):
        self.calls = []

    def reset(self):
        self.calls.clear()

    def control(self, waypoints, speed):
        self.calls.append((waypoints.copy(), speed))
        return np.array([0.1, 0.0], np.float32)


def _agent(k1=3, stride=2):
    spec = _tiny_spec(k1, stride)
    model = DrivingModel(FrameIdEncoder(), RecordingTemporal(), StraightPlanner())
    return ModelAgent(SimpleNamespace(model=model, spec=spec), FakeController()), model


def _record(frame: int) -> dict[str, np.ndarray]:
    return {
        "image": np.full((3, 4, 4), frame, np.uint8),
        "ego": np.array([10.0, 0, 0, 0, 0], np.float32),
        "command": np.int8(1),
        "goal_xy": np.array([30.0, -3.0], np.float32),
    }


def test_history_holds_frames_every_stride_steps_oldest_first():
    agent, model = _agent(k1=3, stride=2)
    agent.reset()
    for t in range(8):
        action = agent.act(None, _record(t))
    assert action.shape == (2,)
    hist, mask = model.temporal.seen[-1]  # at t = 7: frames 1, 3, 5
    assert hist == [1.0, 3.0, 5.0] and mask == [True, True, True]
    hist, mask = model.temporal.seen[2]  # at t = 2: only frame 0 (t - 2) exists
    assert mask == [False, False, True] and hist[2] == 0.0
    hist, mask = model.temporal.seen[0]
    assert mask == [False, False, False]
    assert model.encoder.calls == 8  # each frame encoded once: the buffer keeps features
    assert "planner/routing" in agent.extras and "temporal/selected" in agent.extras


def test_reset_clears_the_buffer():
    agent, model = _agent(k1=2, stride=1)
    for t in range(5):
        agent.act(None, _record(t))
    agent.reset()
    agent.act(None, _record(9))
    assert model.temporal.seen[-1][1] == [False, False]


def test_model_inputs_normalise_like_the_training_windows():
    image, ego, goal = model_inputs(_record(51))
    assert image.shape == (1, 3, 4, 4) and torch.allclose(image, torch.full_like(image, 0.2))
    assert ego[0, 0].item() == 10.0 / EGO_SCALE[0]
    assert goal[0].tolist()[:3] == [0.0, 1.0, 0.0]
    assert goal[0, 3].item() == 1.0 and goal[0, 4].item() == np.float32(-3.0 / GOAL_SCALE)


# --- plan_every > 1: planning at 2 Hz, encoding only the frames a plan reads, holding ------


class LinearEncoder(Encoder):
    """Test encoder with random weights: one d=3 token from image and ego; logs frame ids."""

    def __init__(self):
        super().__init__()
        self.in_channels, self.ego_dim, self.out_dim, self.num_tokens = 3, 5, 3, 1
        self.img, self.ego = nn.Linear(48, 3), nn.Linear(5, 3)
        self.frames: list[int] = []
        self.threads: list[int] = []

    def forward(self, image, ego):
        self.frames += [round(v) for v in (image.mean(dim=(1, 2, 3)) * 255).tolist()]
        self.threads.append(torch.get_num_threads())
        return (self.img(image.flatten(1)) + self.ego(ego)).unsqueeze(1)


class MeanHistoryTemporal(TemporalModule):
    """Test temporal module: current + mean of the real history frames; keeps what it saw."""

    def __init__(self, uses_history: bool = True):
        super().__init__()
        self.in_dim = self.out_dim = 3
        self.uses_history = uses_history
        self.seen: list[tuple[torch.Tensor, torch.Tensor]] = []

    def forward(self, current, history, history_mask):
        self.seen.append((history.clone(), history_mask.clone()))
        w = history_mask.float()[..., None, None]
        context = current + (history * w).sum(1) / w.sum(1).clamp(min=1.0)
        return TemporalOutput(context=context, info={"weights": history_mask.float()})


class LinearPlanner(Planner):
    """Test planner: waypoints a random linear map of context, goal and ego; counts calls."""

    def __init__(self):
        super().__init__()
        self.in_dim, self.goal_dim, self.ego_dim, self.horizon = 3, 5, 5, 4
        self.head = nn.Linear(3 + 5 + 5, 8)
        self.calls = 0

    def forward(self, context, goal, ego):
        self.calls += 1
        wp = self.head(torch.cat([context[:, 0], goal, ego], -1)).view(-1, 4, 2)
        return PlannerOutput(waypoints=wp, extras={"routing": wp.mean(1).softmax(-1)})


def _tiny_spec(k1: int, stride: int) -> DataSpec:
    """The 4x4-image spec of the linear test models, K1 history frames ``stride`` apart."""
    return DataSpec(
        image_channels=3,
        image_size=(4, 4),
        ego_dim=5,
        goal_dim=5,
        horizon=4,
        history=k1,
        stride=stride,
    )


def _linear_agent(k1=3, stride=2, plan_every=5, uses_history=True, controller=None):
    torch.manual_seed(0)
    spec = _tiny_spec(k1, stride)
    model = DrivingModel(LinearEncoder(), MeanHistoryTemporal(uses_history), LinearPlanner())
    agent = ModelAgent(
        SimpleNamespace(model=model, spec=spec),
        controller or FakeController(),
        plan_every=plan_every,
    )
    agent.reset()
    return agent, model


def _frame(frame: int) -> dict[str, np.ndarray]:
    """A step whose image and ego both depend on the frame (so features differ per frame)."""
    record = _record(frame)
    record["ego"] = np.array([10.0 + frame, 0.01 * frame, 0, 0.1 * frame, 0], np.float32)
    record["goal_xy"] = np.array([30.0 - frame, -3.0], np.float32)
    return record


def _env(x=0.0, y=0.0, heading=0.0):
    """A fake env exposing only the ego's odometry (what the agent may read)."""
    return SimpleNamespace(
        unwrapped=SimpleNamespace(
            vehicle=SimpleNamespace(position=np.array([x, y]), heading=heading)
        )
    )


def test_plan_every_5_plans_once_per_5_steps_and_encodes_only_the_frames_read():
    agent, model = _linear_agent(k1=3, stride=2, plan_every=5)
    env = _env()
    for t in range(20):
        agent.act(env, _frame(t))
    assert model.planner.calls == 4  # t = 0, 5, 10, 15
    # plan t reads t, t-2, t-4, t-6; 16, 18 are for the plan at t = 20, 19 for t = 25;
    # 2, 7, 12, 17 are read by no plan
    assert model.encoder.frames == [0, 1, 3, 4, 5, 6, 8, 9, 10, 11, 13, 14, 15, 16, 18, 19]
    assert len(agent.features) <= 3 * 2 + 1
    # without history only the planning frames go through the encoder
    agent, model = _linear_agent(k1=3, stride=2, plan_every=5, uses_history=False)
    for t in range(20):
        agent.act(env, _frame(t))
    assert model.planner.calls == 4 and model.encoder.frames == [0, 5, 10, 15]
    assert all(h.shape[1] == 0 for h, _ in model.temporal.seen)


def test_history_at_a_plan_step_is_the_encoding_of_frames_t_minus_stride_i():
    k1, stride = 3, 2
    agent, model = _linear_agent(k1=k1, stride=stride, plan_every=5)
    env = _env()
    for t in range(16):
        agent.act(env, _frame(t))
    history, mask = model.temporal.seen[-1]  # the plan at t = 15: frames 9, 11, 13
    with torch.no_grad():
        direct = [model.encode(*model_inputs(_frame(f))[:2]) for f in (9, 11, 13)]
    assert mask.tolist() == [[True, True, True]]
    torch.testing.assert_close(history[0], torch.cat(direct), rtol=0, atol=0)
    history, mask = model.temporal.seen[1]  # t = 5: frames -1 (none), 1, 3
    assert mask.tolist() == [[False, True, True]] and history[0, 0].abs().sum() == 0
    torch.testing.assert_close(history[0, 2], model.encode(*model_inputs(_frame(3))[:2])[0])


def test_plan_every_1_is_the_training_forward_on_the_same_frames():
    k1, stride = 2, 3
    agent, model = _linear_agent(k1=k1, stride=stride, plan_every=1)
    frames = [_frame(t) for t in range(12)]
    for record in frames:
        agent.act(None, record)
    assert model.planner.calls == 12 and model.encoder.frames == list(range(12))
    for t in range(stride * k1, 12):  # full history: the training window of step t
        image, ego, goal = model_inputs(frames[t])
        past = [model_inputs(frames[t - stride * (k1 - i)]) for i in range(k1)]
        batch = {
            "image": image,
            "ego": ego,
            "goal": goal,
            "history_image": torch.stack([p[0][0] for p in past])[None],
            "history_ego": torch.stack([p[1][0] for p in past])[None],
            "history_mask": torch.ones(1, k1, dtype=torch.bool),
        }
        with torch.no_grad():
            expected = model(batch)["waypoints"][0].numpy()
        sent, speed = agent.controller.calls[t]
        np.testing.assert_allclose(sent, expected, rtol=0, atol=1e-6)
        assert speed == frames[t]["ego"][0]


def test_held_waypoints_are_the_planned_world_points_in_the_moved_ego_frame():
    from drivelab.sim.base import world_to_ego

    agent, model = _linear_agent(k1=2, stride=5, plan_every=10)
    env = _env(100.0, 50.0, 0.3)
    agent.act(env, _frame(0))
    planned = agent.controller.calls[-1][0]  # s = 0: the planner's own waypoints
    world = ModelAgent.ego_to_world(planned, np.array([100.0, 50.0]), 0.3)
    np.testing.assert_allclose(
        world_to_ego(world, np.array([100.0, 50.0]), 0.3), planned, atol=1e-9
    )
    for s in range(1, 6):  # the ego drives somewhere else and turns
        vehicle = env.unwrapped.vehicle
        vehicle.position, vehicle.heading = vehicle.position + [1.5, -0.4], 0.3 + 0.05 * s
        agent.act(env, _frame(s))
    sent = agent.controller.calls[-1][0]  # s = 5: w_1 (0.5 s) is passed in time, dropped
    pos, head = env.unwrapped.vehicle.position, env.unwrapped.vehicle.heading
    back = ModelAgent.ego_to_world(sent, pos, head)
    np.testing.assert_allclose(back[:3], world[1:], atol=1e-4)  # float32 waypoints
    np.testing.assert_allclose(sent[:3], world_to_ego(world[1:], pos, head), atol=1e-5)
    np.testing.assert_allclose(back[3], 2 * world[3] - world[2], atol=1e-4)  # extrapolated
    assert model.planner.calls == 1


def test_held_constant_speed_plan_is_the_same_plan_for_an_ego_on_it_and_does_not_brake():
    """Re-timing keeps the PID's 0.5 s spacing: a car following a 20 m/s plan sees it still."""
    from drivelab.sim.control import PIDController

    agent, model = _linear_agent(k1=0, stride=1, plan_every=5, controller=PIDController())
    heading, v = 0.4, 20.0
    plan = np.stack([v * 0.5 * np.arange(1, 5), np.zeros(4)], -1).astype(np.float32)
    with torch.no_grad():
        model.planner.head.weight.zero_()
        model.planner.head.bias.copy_(torch.from_numpy(plan.reshape(-1)))
    env = _env(10.0, -5.0, heading)
    for s in range(5):
        env.unwrapped.vehicle.position = np.array([10.0, -5.0]) + v * 0.1 * s * np.array(
            [np.cos(heading), np.sin(heading)]
        )
        record = _frame(s)
        record["ego"][0] = v
        agent.act(env, record)
        np.testing.assert_allclose(agent.waypoints, plan, atol=1e-4)
        assert not agent.controller.info["brake"]
    assert model.planner.calls == 1


def test_extras_are_kept_between_plans_and_refreshed_at_each_plan():
    agent, model = _linear_agent(k1=2, stride=1, plan_every=5)
    env = _env()
    seen, planned = [], []
    for t in range(7):
        agent.act(env, _frame(t))
        seen.append(agent.extras)
        planned.append(agent.planned)
    assert planned == [True, False, False, False, False, True, False]
    assert {"planner/routing", "temporal/weights"} <= set(seen[3])
    assert seen[1] is seen[4] and seen[5] is not seen[4]
    np.testing.assert_array_equal(seen[0]["temporal/weights"], [0.0, 0.0])
    np.testing.assert_array_equal(seen[5]["temporal/weights"], [1.0, 1.0])


def test_pose_comes_from_the_record_without_env_and_is_required_to_hold():
    import pytest

    from drivelab.errors import DrivelabError

    agent, _ = _linear_agent(plan_every=5)
    with pytest.raises(DrivelabError, match="pose"):
        agent.act(None, _frame(0))
    agent.reset()
    for t in range(3):
        record = _frame(t)
        record["pose"] = np.array([5.0 + t, 2.0, 0.1], np.float32)
        agent.act(None, record)
    with pytest.raises(ValueError, match="plan_every"):
        _linear_agent(plan_every=0)


def test_agent_runs_torch_with_one_thread_and_restores_the_setting():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        agent, model = _linear_agent(plan_every=1)
        agent.act(None, _frame(0))
        assert model.encoder.threads == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_ego_to_world_inverts_world_to_ego():
    from drivelab.sim.base import world_to_ego

    rng = np.random.default_rng(0)
    for _ in range(20):
        points, xy, heading = (
            rng.normal(size=(4, 2)) * 20,
            rng.normal(size=2) * 500,
            rng.uniform(-4, 4),
        )
        world = ModelAgent.ego_to_world(points, xy, heading)
        np.testing.assert_allclose(world_to_ego(world, xy, heading), points, atol=1e-9)
    # heading pi/2 faces world +y: ego forward -> +y, ego left (y) -> +x, as world_to_ego reads
    np.testing.assert_allclose(
        ModelAgent.ego_to_world([[1.0, 0.0], [0.0, 1.0]], 0.0, np.pi / 2),
        [[0.0, 1.0], [1.0, 0.0]],
        atol=1e-12,
    )


# --- act_batch: several agents sharing one model, one encode and one plan call per step ----


def _lockstep_frame(agent_id: int, t: int) -> dict[str, np.ndarray]:
    record = _frame(t + 40 * agent_id)  # different images and egos per agent
    record["pose"] = np.array([3.0 * t + agent_id, 0.2 * agent_id, 0.01 * t], np.float32)
    return record


def test_act_batch_gives_each_agent_its_own_act_and_batches_the_model_calls():
    """Three agents, one joining 3 steps late (so encode and plan sets differ per step),
    driven through act_batch: same waypoints and actions as three agents acting alone, with
    one encode call per step that encodes and one plan call per step that plans."""
    from drivelab.sim.control import PIDController

    k1, stride, plan_every, steps, late = 3, 2, 5, 14, 3
    alone = [_linear_agent(k1, stride, plan_every, controller=PIDController())[0] for _ in range(3)]
    shared, model = _linear_agent(k1, stride, plan_every, controller=PIDController())
    together = [shared] + [
        ModelAgent(
            SimpleNamespace(model=model, spec=shared.spec), PIDController(), plan_every=plan_every
        )
        for _ in range(2)
    ]
    for a in together:
        a.reset()
    for t in range(steps):
        ids = [i for i in range(3) if i != 2 or t >= late]
        local = [t if i != 2 else t - late for i in ids]
        recs = [_lockstep_frame(i, s) for i, s in zip(ids, local, strict=True)]
        batch = [together[i] for i in ids]
        will_plan = [a.plan_waypoints is None or a.t % plan_every == 0 for a in batch]
        will_encode = [
            p or a.needed[a.t % plan_every] for a, p in zip(batch, will_plan, strict=True)
        ]
        calls_before = (len(model.encoder.threads), model.planner.calls)
        actions = ModelAgent.act_batch(batch, [None] * len(ids), recs)
        for i, rec, action in zip(ids, recs, actions, strict=True):
            expected = alone[i].act(None, rec)
            np.testing.assert_allclose(action, expected, rtol=0, atol=1e-6)
            np.testing.assert_allclose(together[i].waypoints, alone[i].waypoints, atol=1e-5)
            assert together[i].planned == alone[i].planned
        assert len(model.encoder.threads) - calls_before[0] == int(any(will_encode))
        assert model.planner.calls - calls_before[1] == int(any(will_plan))
    # the late agent's history came from its own frames only
    np.testing.assert_allclose(
        together[2].extras["temporal/weights"], alone[2].extras["temporal/weights"]
    )


def test_act_batch_needs_one_shared_model():
    import pytest

    a, _ = _linear_agent()
    b, _ = _linear_agent()
    with pytest.raises(ValueError, match="share one model"):
        ModelAgent.act_batch([a, b], [None, None], [_lockstep_frame(0, 0)] * 2)
    assert ModelAgent.act_batch([], [], []) == []


def test_act_batch_rows_match_batch_one_for_the_default_model():
    """The default encoder/planner treat batch rows independently: a batch of 6 envs gives
    each env the waypoints its own batch-1 call gives (float rounding only)."""
    from omegaconf import OmegaConf

    from drivelab.config import compose
    from drivelab.training.imitation import ImitationModule

    torch.manual_seed(0)
    cfg = compose(["scale=smoke", "data=synthetic"])
    module = ImitationModule(
        model=OmegaConf.to_container(cfg.model, resolve=True),
        spec=OmegaConf.to_container(cfg.data.spec, resolve=True),
        optimizer={},
    ).eval()
    size = cfg.data.spec.image_size
    rng = np.random.default_rng(0)
    recs = [
        {
            "image": rng.integers(0, 256, (3, size, size), dtype=np.uint8),
            "ego": rng.normal(size=5).astype(np.float32) * 5,
            "command": np.int8(i % 3),
            "goal_xy": rng.normal(size=2).astype(np.float32) * 30,
            "pose": np.zeros(3, np.float32),
        }
        for i in range(6)
    ]
    batched = [ModelAgent(module, FakeController(), plan_every=5) for _ in recs]
    ModelAgent.act_batch(batched, [None] * len(recs), recs)
    for agent, rec in zip(batched, recs, strict=True):
        single = ModelAgent(module, FakeController(), plan_every=5)
        single.act(None, rec)
        np.testing.assert_allclose(agent.plan_waypoints, single.plan_waypoints, atol=1e-4)
        assert set(agent.extras) == set(single.extras)
    assert not np.allclose(batched[0].plan_waypoints, batched[1].plan_waypoints)


# --- the optimised agent against the recorded actions of the agent before it --------------

#: actions and waypoints of :func:`_lockstep_drive`'s cases as the agent of commit ef50e7b
#: (before the batched input conversion, history stack and hold) gave them on this machine
GOLDEN = Path(__file__).parent / "data" / "agent_lockstep_golden.npz"


class PastLinearPlanner(LinearPlanner):
    """Test planner that also reads the past states (Planner.reads), like LTF's."""

    reads = ("ego_past", "ego_past_mask")

    def __init__(self):
        super().__init__()
        self.past = nn.Linear(4 * 3, 8)

    def forward(self, context, goal, ego, ego_past, ego_past_mask):
        out = super().forward(context, goal, ego)
        past = (ego_past * ego_past_mask[..., None]).flatten(1)
        return PlannerOutput(waypoints=out.waypoints + self.past(past).view(-1, 4, 2), extras={})


def _lockstep_drive(case: str) -> dict[str, np.ndarray]:
    """Three agents sharing one model, the third joining 3 steps late, through act_batch for
    14 steps on frames with moving poses (no env: the held plans read the record's pose),
    with the real PID; every step's actions and waypoints, ``[T, 3, ...]`` (NaN: not live).
    ``case``: the model and plan rate (history, no history, every step, past states,
    the constant-velocity reference)."""
    from drivelab.compose import build_component
    from drivelab.sim.control import PIDController

    k1, stride, plan_every = {"no_history": (0, 2, 5), "every_step": (3, 2, 1)}.get(case, (3, 2, 5))
    torch.manual_seed(0)
    spec = _tiny_spec(k1, stride)
    planner = {
        "past_states": PastLinearPlanner,
        "constant_velocity": lambda: build_component(
            "planner",
            {"name": "constant_velocity", "in_dim": 3, "goal_dim": 5, "ego_dim": 5, "horizon": 4},
        ),
    }.get(case, LinearPlanner)()
    if isinstance(planner, LinearPlanner):  # a ~12 m/s plan near the lane, so the PID's
        with torch.no_grad():  # actions stay inside their limits and show every difference
            straight = torch.stack([6.0 * torch.arange(1, 5.0), torch.zeros(4)], -1)
            planner.head.weight.mul_(0.05)
            planner.head.bias.copy_(straight.flatten())
    model = DrivingModel(LinearEncoder(), MeanHistoryTemporal(), planner)
    module = SimpleNamespace(model=model, spec=spec)
    agents = [ModelAgent(module, PIDController(), plan_every=plan_every) for _ in range(3)]
    steps, late = 14, 3
    actions = np.full((steps, 3, 2), np.nan, np.float32)
    waypoints = np.full((steps, 3, 4, 2), np.nan, np.float32)
    for t in range(steps):
        ids = [i for i in range(3) if i != 2 or t >= late]
        recs = [_lockstep_frame(i, t if i != 2 else t - late) for i in ids]
        out = ModelAgent.act_batch([agents[i] for i in ids], [None] * len(ids), recs)
        for i, action in zip(ids, out, strict=True):
            actions[t, i], waypoints[t, i] = action, agents[i].waypoints
    return {"actions": actions, "waypoints": waypoints, "frames": np.array(model.encoder.frames)}


LOCKSTEP_CASES = ("history", "no_history", "every_step", "past_states", "constant_velocity")


def test_lockstep_actions_and_waypoints_equal_the_agent_before_the_optimisation():
    """Batched input conversion, one history stack, one hold per phase, no encoder for the
    constant-velocity planner: the same actions and waypoints as before, bit for bit here
    (1e-6 on another CPU, whose float kernels may round the linear layers differently)."""
    golden = np.load(GOLDEN)
    for case in LOCKSTEP_CASES:
        got = _lockstep_drive(case)
        for key in ("actions", "waypoints"):
            np.testing.assert_allclose(
                got[key], golden[f"{case}/{key}"], rtol=0, atol=1e-6, err_msg=f"{case} {key}"
            )
        if case == "constant_velocity":  # it reads no context: nothing is encoded now
            assert got["frames"].size == 0 and golden[f"{case}/frames"].size > 0
        else:
            np.testing.assert_array_equal(got["frames"], golden[f"{case}/frames"])


def _policy_lockstep(module, steps: int = 12, late: int = 3):
    """Three PolicyAgents of ``module`` on three envs, the third joining ``late`` steps later,
    through act_batch, and the same three acting alone: both runs' actions ``[T, 3, 2]``."""
    from drivelab.eval.agent import PolicyAgent
    from drivelab.sim.suite import make_env

    runs = []
    for batched in (True, False):
        agents = [PolicyAgent(module) for _ in range(3)]
        envs = [make_env(s, render=False) for s in ("overtake", "hard_brake", "cut_in")]
        actions = np.full((steps, 3, 2), np.nan, np.float32)
        for t in range(steps):
            if t in (0, late):
                for i in [0, 1] if t == 0 else [2]:
                    envs[i].reset(seed=7 + i)
                    agents[i].reset(envs[i])
            ids = [i for i in range(3) if i != 2 or t >= late]
            if batched:
                out = PolicyAgent.act_batch(
                    [agents[i] for i in ids], [envs[i] for i in ids], [{}] * 3
                )
            else:
                out = [agents[i].act(envs[i], {}) for i in ids]
            for i, action in zip(ids, out, strict=True):
                actions[t, i] = action
                envs[i].step(action)
        for env in envs:
            env.close()
        runs.append(actions)
    return runs


def test_policy_agents_in_lockstep_act_as_each_alone():
    """SAC's deterministic action for three lockstep envs in one batched call: each env's own
    action up to float rounding (the policy's rows are independent)."""
    from drivelab.commands.rl import build_module
    from drivelab.config import compose

    torch.manual_seed(0)
    module = build_module(compose(["scale=smoke"], config_name="rl"))
    together, alone = _policy_lockstep(module)
    assert not np.isnan(together[3:]).any()
    np.testing.assert_allclose(together, alone, rtol=0, atol=1e-5)
