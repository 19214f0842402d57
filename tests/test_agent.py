"""The closed-loop Agent's FIFO feature buffer: K1 frames, one every `stride` steps."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch
from torch import nn

from drivelab.agent import ModelAgent, model_inputs
from drivelab.contracts import (
    DataSpec,
    Encoder,
    Planner,
    PlannerOutput,
    TemporalModule,
    TemporalOutput,
)
from drivelab.data.schema import EGO_SCALE, GOAL_SCALE
from drivelab.model import DrivingModel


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
        return PlannerOutput(waypoints=wp.expand(context.shape[0], -1, -1),
                             extras={"routing": torch.ones(context.shape[0], 2) / 2})


class FakeController:
    def __init__(self):
        self.calls = []

    def reset(self):
        self.calls.clear()

    def control(self, waypoints, speed):
        self.calls.append((waypoints.copy(), speed))
        return np.array([0.1, 0.0], np.float32)


def _agent(k1=3, stride=2):
    spec = DataSpec(image_channels=3, image_size=(4, 4), ego_dim=5, goal_dim=5, horizon=4,
                    history=k1, stride=stride)
    model = DrivingModel(FrameIdEncoder(), RecordingTemporal(), StraightPlanner())
    return ModelAgent(SimpleNamespace(model=model, spec=spec), FakeController()), model


def _record(frame: int) -> dict[str, np.ndarray]:
    return {"image": np.full((3, 4, 4), frame, np.uint8),
            "ego": np.array([10.0, 0, 0, 0, 0], np.float32), "command": np.int8(1),
            "goal_xy": np.array([30.0, -3.0], np.float32)}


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
