"""Closed-loop agents: a trained model behind a FIFO feature buffer and PID, plus references.

:class:`ModelAgent` (shared/DESIGN.md "Closed loop") encodes each frame once, keeps the
encoded features of the last ``K1 * stride`` steps (the TEX-Drive historical feature
buffer: K1 frames, one every ``stride`` steps), plans ego-frame waypoints and turns them
into highway-env ContinuousAction with the PID controller. The references drive the same
controller (waypoint oracle) or act directly (expert).
"""

from __future__ import annotations

import copy
from collections import deque
from typing import Any

import numpy as np
import torch

from drivelab.data.schema import WAYPOINT_STEPS, ego_goal_vectors
from drivelab.sim.base import world_to_ego


def model_inputs(record: dict[str, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One recorded step -> the model's ``image [1,3,H,W]``, ``ego [1,E]``, ``goal [1,G]``.

    The same normalisation the training windows use (:mod:`drivelab.data.schema`).
    """
    image = torch.from_numpy(np.ascontiguousarray(record["image"])).float().div_(255.0)
    ego, goal = ego_goal_vectors(record["ego"], record["command"], record["goal_xy"])
    return image.unsqueeze(0), torch.from_numpy(ego).unsqueeze(0), torch.from_numpy(goal)[None]


class ModelAgent:
    """A trained DrivingModel in the loop: FIFO buffer of K1 features, planner, PID."""

    kind = "model"
    needs_observation = True  # the recorded image/ego/goal of each step

    def __init__(self, module: Any, controller: Any, plan_every: int = 1):
        self.model = module.model.eval()
        self.spec = module.spec
        self.controller = controller
        self.plan_every = max(1, int(plan_every))
        self.k1, self.stride = int(self.spec.history), int(self.spec.stride)
        self.buffer: deque[torch.Tensor] = deque(maxlen=self.k1 * self.stride + 1)
        self.t = 0
        self.waypoints: np.ndarray | None = None
        self.extras: dict[str, np.ndarray] = {}

    def reset(self, env: Any = None) -> None:
        self.buffer.clear()
        self.controller.reset()
        self.t, self.waypoints, self.extras = 0, None, {}

    def _history(self, current: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Features of frames t - stride*K1 ... t - stride (oldest first) and their mask."""
        hist = current.new_zeros(1, self.k1, *current.shape[1:])
        mask = torch.zeros(1, self.k1, dtype=torch.bool)
        for i in range(self.k1):
            back = self.stride * (self.k1 - i)  # steps before now
            if back < len(self.buffer):
                hist[0, i] = self.buffer[-1 - back][0]
                mask[0, i] = True
        return hist, mask

    @torch.no_grad()
    def act(self, env: Any, record: dict[str, np.ndarray]) -> np.ndarray:
        image, ego, goal = model_inputs(record)
        tokens = self.model.encode(image, ego)
        self.buffer.append(tokens)
        if self.waypoints is None or self.t % self.plan_every == 0:
            if self.model.temporal.uses_history:
                history, mask = self._history(tokens)
            else:
                history = tokens.new_zeros(1, 0, *tokens.shape[1:])
                mask = torch.zeros(1, 0, dtype=torch.bool)
            out = self.model.plan(tokens, history, mask, goal, ego)
            self.waypoints = out["waypoints"][0].numpy()
            self.extras = {f"planner/{k}": v[0].numpy() for k, v in out["planner"].items()
                           if torch.is_tensor(v)}
            self.extras.update({f"temporal/{k}": v[0].numpy()
                                for k, v in out["temporal"].items() if torch.is_tensor(v)})
        self.t += 1
        return self.controller.control(self.waypoints, float(record["ego"][0]))


class ExpertAgent:
    """The privileged expert itself (the reference row every report carries)."""

    kind = "expert"
    needs_observation = False  # reads the simulator directly

    def __init__(self):
        self.expert = None
        self.extras: dict[str, np.ndarray] = {}

    def reset(self, env: Any) -> None:
        from drivelab.sim.expert import make_expert

        self.expert = make_expert(env)
        self.expert.reset(env)

    def act(self, env: Any, record: dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(self.expert.act(env), np.float32)


class WaypointOracle:
    """The expert's own future waypoints through the PID: the ceiling of waypoint planners.

    Every ``replan_every`` steps the expert drives a deep copy of the simulator (its RNG
    included, so the future is the one the real env would see) for ``H * 5 + replan_every``
    steps; the ego poses of that shadow rollout are re-expressed in the current ego frame
    at every step (2 Hz samples, H of them) and fed to the same controller as the models.
    A real expert runs alongside on the real env (its action unused) so that its internal
    state (MOBIL's lane-change timer, the search's current choice) is the one copied into
    each shadow rollout: a fresh expert per rollout would postpone every lane change forever.
    """

    kind = "oracle"
    needs_observation = False

    def __init__(self, controller: Any, horizon: int = 4, replan_every: int = 5):
        self.controller, self.horizon = controller, int(horizon)
        self.replan_every = max(1, int(replan_every))
        self.plan: np.ndarray | None = None  # [L, 2] future world positions, 10 Hz
        self.since = 0
        self.extras: dict[str, np.ndarray] = {}

    def reset(self, env: Any) -> None:
        from drivelab.sim.expert import make_expert

        self.expert = make_expert(env)
        self.expert.reset(env)
        self.controller.reset()
        self.plan, self.since = None, 0

    def _shadow(self, env: Any) -> np.ndarray:
        # one deepcopy for both, so the expert's references into the env map to the copy
        sim, expert = copy.deepcopy((env.unwrapped, self.expert))
        poses = []
        for _ in range(self.horizon * WAYPOINT_STEPS + self.replan_every):
            action = expert.act(sim)
            sim.step(np.asarray(action, np.float32))
            poses.append(np.array(sim.vehicle.position, dtype=np.float64))
            if sim.vehicle.crashed:
                break
        return np.stack(poses)

    def act(self, env: Any, record: dict[str, np.ndarray]) -> np.ndarray:
        if self.plan is None or self.since >= self.replan_every:
            self.plan, self.since = self._shadow(env), 0
        ego = env.unwrapped.vehicle
        idx = [min(self.since + WAYPOINT_STEPS * (k + 1) - 1, len(self.plan) - 1)
               for k in range(self.horizon)]
        waypoints = world_to_ego(self.plan[idx], np.asarray(ego.position), float(ego.heading))
        self.since += 1
        self.expert.act(env)  # advance the real expert's state as if it drove this step
        return self.controller.control(waypoints.astype(np.float32), float(ego.speed))
