"""Closed-loop agents: a trained model behind a FIFO feature buffer and PID, plus references.

:class:`ModelAgent` (README.md "Closed loop") encodes each frame a plan reads once,
keeps those features (the TEX-Drive historical feature buffer: K1 frames, one every
``stride`` steps), plans ego-frame waypoints every ``plan_every`` steps, holds them in the
world frame in between and turns them into highway-env ContinuousAction with the PID.
The references drive the same controller (waypoint oracle) or act directly (expert).
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from drivelab.data.labels import past_states, past_steps
from drivelab.errors import DrivelabError
from drivelab.rl.observation import StateBuilder
from drivelab.schema import (
    EGO_FIELDS,
    PAST_FIELDS,
    PAST_STATES,
    SENSORS,
    WAYPOINT_STEPS,
    ego_goal_vectors,
)
from drivelab.sim.base import world_to_ego
from drivelab.sim.expert import make_expert


def device_of(module: Any) -> torch.device:
    """Where a module's weights live (the CPU for one without any): the agent's inputs,
    made from numpy records, move there."""
    for tensor in (*module.parameters(), *module.buffers()):
        return tensor.device
    return torch.device("cpu")


def model_inputs(
    record: dict[str, np.ndarray],
    ego_inputs: tuple[str, ...] = EGO_FIELDS,
    field: str = "image",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One recorded step -> the model's ``image [1,3,H,W]``, ``ego [1,E]``, ``goal [1,G]``.

    The same normalisation the training windows use (:mod:`drivelab.schema`). ``field``:
    the record's frame the model sees, ``SENSORS[spec.sensor]`` (``image``: top-down,
    ``front``: the front camera).
    """
    image = torch.from_numpy(np.ascontiguousarray(record[field])).float().div_(255.0)
    ego, goal = ego_goal_vectors(record["ego"], record["command"], record["goal_xy"], ego_inputs)
    return image.unsqueeze(0), torch.from_numpy(ego).unsqueeze(0), torch.from_numpy(goal)[None]


def batch_inputs(
    records: Sequence[dict[str, np.ndarray]],
    ego_inputs: tuple[str, ...] = EGO_FIELDS,
    field: str | None = "image",
) -> tuple[torch.Tensor | None, torch.Tensor, torch.Tensor]:
    """Several recorded steps -> ``image [B,3,H,W]``, ``ego [B,E]``, ``goal [B,G]``: the rows
    :func:`model_inputs` gives each, converted in one stacked call per field (the same
    values; a third of the per-record conversions' time at 8 records). ``field`` None: no
    image (a planner that reads no context)."""
    ego, goal = ego_goal_vectors(
        np.stack([r["ego"] for r in records]),
        np.array([r["command"] for r in records]),
        np.stack([r["goal_xy"] for r in records]),
        ego_inputs,
    )
    image = None
    if field is not None:
        image = torch.from_numpy(np.stack([r[field] for r in records])).float().div_(255.0)
    return image, torch.from_numpy(ego), torch.from_numpy(goal)


class ModelAgent:
    """A trained DrivingModel in the loop: FIFO buffer of K1 features, a plan every
    ``plan_every`` steps, the held plan re-expressed in the ego frame in between, PID.

    Planning: at steps t = 0, P, 2P, ... (P = ``plan_every``; TEX-Drive predicts at 2 Hz,
    i.e. P = 5 at drivelab's 10 Hz) the temporal module gets the features of frames
    ``t - stride*K1 ... t - stride`` (oldest first; mask False, features zero, before the
    episode start: the training windows mask those frames too) and the planner returns the
    ego-frame waypoints ``w_1 .. w_H`` at ``k * 0.5 s``. Only frames some plan step reads
    are encoded: frame t iff ``t + stride*i`` is a plan step for some i in 0..K1 (i = 0
    only, when the temporal module has ``uses_history = False``); features are dropped once
    no later plan can read them. Each frame is encoded once: a plan reads the buffered
    features of its history frames, never re-encodes them. A planner with
    ``reads_context = False`` (the constant-velocity reference) plans from ego and goal
    alone: nothing is encoded and the temporal module does not run.

    Holding (P > 1): the plan is stored in the world frame with the ego position at planning
    time, ``p_0`` (the ego's own odometry: ``env.unwrapped.vehicle``, else the record's
    ``pose``), as the trajectory ``p_0, w_1 .. w_H`` at times 0, 0.5, ..., H * 0.5 s. s steps
    later the PID gets that trajectory sampled at ``s * 0.1 + k * 0.5 s``, k = 1..H,
    re-expressed in the current ego frame (:func:`drivelab.sim.base.world_to_ego`): the part
    already passed *in time* is dropped; the remaining planned waypoints are used exactly
    where a sample falls on one (s a multiple of 5), linearly interpolated in between, and
    past w_H the last segment is extrapolated at its own velocity, so the PID always gets H
    points. Choice: the PID reads ``|w_1| / 0.5 s`` as the plan's speed and
    ``|w_2 - w_1| / 0.5 s`` as the desired one (sim/control.py), so the raw remaining points
    would, 4 steps after a 20 m/s plan, read 4 m/s "now" and fire the brake-ratio rule;
    re-timing keeps its 2 Hz spacing. With P = 1 the planner's waypoints go to the PID as is.

    ``torch_threads`` (1; None leaves torch's setting): threads for the encode/plan calls,
    restored afterwards; measured on 2 cores, 1 thread is faster (bench/closed_loop.py).

    Past states (a planner that ``reads`` ``ego_past``, e.g. LTF with ``past_states``): the
    agent remembers its own pose and speed at every step of the episode it may still need
    and gives the planner ``ego_past`` at steps t - 5k by the training windows' rule
    (:func:`drivelab.data.labels.past_states`), masked before the episode start.

    Batching: :meth:`act_batch` steps several agents that share one model (one per env, the
    lockstep evaluation of drivelab.eval.rollout) with one input conversion, one encode and
    one plan call for all, and re-times the held plans of all of them in one array
    operation; :meth:`act` is that call with one agent, so both paths run the same code.
    """

    kind = "model"
    needs_observation = True  # the recorded image/ego/goal of each step

    def __init__(
        self, module: Any, controller: Any, plan_every: int = 1, torch_threads: int | None = 1
    ):
        if int(plan_every) < 1:
            raise ValueError(
                f"plan_every={plan_every}: it counts control steps between "
                f"planner calls and must be >= 1 (5 = TEX-Drive's 2 Hz)."
            )
        self.model = module.model.eval()
        self.device = device_of(self.model)
        self.spec = module.spec
        self.controller = controller
        self.plan_every = int(plan_every)
        self.torch_threads = None if torch_threads is None else int(torch_threads)
        self.k1, self.stride = int(self.spec.history), int(self.spec.stride)
        self.field = SENSORS[getattr(self.spec, "sensor", "topdown")]  # the frame it sees
        #: False: the planner ignores the context (Planner.reads_context), nothing is encoded
        self.encodes = bool(getattr(self.model.planner, "reads_context", True))
        #: a recurrent temporal module: one state per episode, updated at every frame of the
        #: chunk rate it trained at (every ``stride`` steps), planning from the latest state
        self.recurrent = self.encodes and bool(getattr(self.model.temporal, "recurrent", False))
        if self.recurrent and self.plan_every % self.stride:
            raise ValueError(
                f"plan_every={plan_every}: the recurrent temporal module updates its state "
                f"every data.spec.stride={self.stride} steps (its training frame rate), so "
                f"plans must fall on those frames: use a multiple of {self.stride}."
            )
        self.uses_history = (
            self.encodes
            and bool(self.model.temporal.uses_history)
            and self.k1 > 0
            and not self.recurrent
        )
        lags = range(self.k1 + 1) if self.uses_history else range(1)
        #: needed[t % P]: whether frame t is encoded although its step may not plan (a later
        #: plan reads it, t + stride*i, i in lags; or the recurrent state takes it)
        self.needed = [
            self.encodes
            and (
                (r % self.stride == 0)
                if self.recurrent
                else any((r + self.stride * i) % self.plan_every == 0 for i in lags)
            )
            for r in range(self.plan_every)
        ]
        #: the planner's other inputs (Planner.reads): the loop has the past states (PAST_FIELDS)
        self.reads = tuple(getattr(self.model.planner, "reads", ()))
        unknown = [k for k in self.reads if k not in PAST_FIELDS]
        if unknown:
            raise ValueError(
                f"the planner reads {unknown}; in closed loop the agent provides only "
                f"{list(PAST_FIELDS)} besides the image, ego and goal."
            )
        self.state: torch.Tensor | None = None  # the recurrent state after the last frame
        #: step -> tokens [N,d] of the encoded frames a later plan still reads, oldest first
        self.features: dict[int, torch.Tensor] = {}
        self._resample: dict[int, np.ndarray] = {}  # s -> sampling weights over the plan
        self.reset()

    def reset(self, env: Any = None) -> None:
        self.features.clear()
        self.trail: dict[int, tuple[np.ndarray, float]] = {}  # step -> (pose [3], speed m/s)
        self.state = None  # the next frame is an episode's first: the state starts afresh
        self.controller.reset()
        self.t, self.plan_step = 0, 0
        self.planned = False  # whether this step called the planner (evaluate logs it)
        self.plan_waypoints: np.ndarray | None = None  # [H,2] planner output, at plan_step
        self.plan_world: np.ndarray | None = None  # [H+1,2] world p_0, w_1..w_H (P > 1)
        self.waypoints: np.ndarray | None = None  # [H,2] handed to the PID this step
        self.extras: dict[str, np.ndarray] = {}

    def _remember(self, env: Any, record: dict[str, np.ndarray]) -> None:
        """This step's pose and speed, for the past states of later plans (kept 5P steps)."""
        xy, heading = self.ego_pose(env, record)
        self.trail[self.t] = (np.array([xy[0], xy[1], heading]), float(record["ego"][0]))
        self.trail.pop(self.t - WAYPOINT_STEPS * PAST_STATES - 1, None)

    def _past(self) -> tuple[np.ndarray, np.ndarray]:
        """``ego_past [P,3]`` and its mask at this step (the training windows' rule)."""
        steps = past_steps(self.t)
        mask = np.array([int(s) in self.trail for s in steps])
        poses = np.zeros((len(steps), 3))
        speeds = np.zeros(len(steps))
        for i, s in enumerate(steps):
            if mask[i]:
                poses[i], speeds[i] = self.trail[int(s)]
        return past_states(poses, speeds, mask, self.trail[self.t][0]), mask

    @staticmethod
    def _planner_extra(agents: Sequence[ModelAgent], plans: Sequence[int]) -> dict[str, Any]:
        """The planner's ``reads`` for the agents that plan this step, batched."""
        if not agents[0].reads:
            return {}
        rows = [agents[j]._past() for j in plans]
        past, mask = PAST_FIELDS
        device = agents[0].device
        extra = {
            past: torch.from_numpy(np.stack([p for p, _ in rows])).to(device),
            mask: torch.from_numpy(np.stack([m for _, m in rows])).to(device),
        }
        return {k: extra[k] for k in agents[0].reads}

    @staticmethod
    def _histories(
        agents: Sequence[ModelAgent], like: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``history [B,K1,N,d]`` (features of frames t - stride*K1 ... t - stride, oldest
        first; zeros where not stored) and ``mask [B,K1]`` of the planning agents, in one
        stack; ``like``: one frame's tokens ``[N,d]``."""
        n = len(agents)
        if not agents[0].uses_history:
            empty = torch.zeros(n, 0, dtype=torch.bool, device=like.device)
            return like.new_zeros(n, 0, *like.shape), empty
        k1, stride = agents[0].k1, agents[0].stride
        zero = like.new_zeros(like.shape)
        frames, mask = [], []
        for a in agents:
            for i in range(k1):
                feature = a.features.get(a.t - stride * (k1 - i))
                mask.append(feature is not None)
                frames.append(zero if feature is None else feature)
        history = torch.stack(frames).view(n, k1, *like.shape)
        return history, torch.tensor(mask, dtype=torch.bool, device=like.device).view(n, k1)

    @staticmethod
    def _infer_batch(
        agents: Sequence[ModelAgent], records: Sequence[dict[str, np.ndarray]]
    ) -> None:
        """Encode each agent's frame ``t`` in one ``encode`` call (kept if a later plan of that
        agent reads it) and plan, in one ``plan`` call, for the agents whose step plans."""
        lead = agents[0]
        model = lead.model
        if not lead.encodes:  # the planner reads no context: ego and goal alone, no encoder
            _, ego, goal = batch_inputs(records, lead.spec.ego_inputs, None)
            ego, goal = ego.to(lead.device), goal.to(lead.device)
            plans = list(range(len(agents)))  # here only the agents that plan are busy
            context = ego.new_zeros(len(agents), 0, int(model.planner.in_dim))
            extra = ModelAgent._planner_extra(agents, plans)
            p_out = model.planner(context, goal, ego, **extra)
            ModelAgent._store_plans(agents, plans, p_out.waypoints, p_out.extras, {})
            return
        image, ego, goal = (
            x.to(lead.device) for x in batch_inputs(records, lead.spec.ego_inputs, lead.field)
        )
        tokens = model.encode(image, ego)
        if lead.recurrent:
            ModelAgent._step_recurrent(agents, tokens, goal, ego)
            return
        rows = tokens.unbind(0)  # [N,d] views, one per agent
        for a, row in zip(agents, rows, strict=True):
            if a.uses_history:
                oldest = a.t - a.stride * a.k1  # plans at steps >= t read no earlier frame
                features = a.features
                while features and (first := next(iter(features))) < oldest:
                    del features[first]
                features[a.t] = row
        plans = [j for j, a in enumerate(agents) if a.planned]
        if not plans:
            return
        if len(plans) < len(agents):
            idx = torch.tensor(plans, device=tokens.device)
            tokens, goal, ego = tokens[idx], goal[idx], ego[idx]
        history, mask = ModelAgent._histories([agents[j] for j in plans], rows[0])
        out = model.plan(tokens, history, mask, goal, ego, ModelAgent._planner_extra(agents, plans))
        ModelAgent._store_plans(agents, plans, out["waypoints"], out["planner"], out["temporal"])

    @staticmethod
    def _store_plans(
        agents: Sequence[ModelAgent],
        plans: Sequence[int],
        waypoints: torch.Tensor,
        planner: dict[str, Any],
        temporal: dict[str, Any],
    ) -> None:
        """Row r of the plan call's outputs (waypoints, the planner's and the temporal
        module's per-row tensors) to agent ``plans[r]``."""
        extras = {
            f"{part}/{k}": v.cpu().numpy()
            for part, values in (("planner", planner), ("temporal", temporal))
            for k, v in values.items()
            if torch.is_tensor(v) and v.dim() > 0 and v.shape[0] == len(plans)
        }
        wp = waypoints.cpu().numpy()
        for row, j in enumerate(plans):
            agents[j].plan_waypoints = wp[row]
            agents[j].extras = {k: v[row] for k, v in extras.items()}

    @staticmethod
    def _step_recurrent(
        agents: Sequence[ModelAgent], tokens: torch.Tensor, goal: torch.Tensor, ego: torch.Tensor
    ) -> None:
        """Recurrent temporal module: every agent's state takes this frame in one ``step`` call
        (reset where the episode starts), then the agents whose step plans plan from it."""
        model = agents[0].model
        temporal = model.temporal
        first = torch.tensor([a.state is None for a in agents], device=tokens.device)
        states = [temporal.initial_state(1, tokens) if a.state is None else a.state for a in agents]
        state = torch.cat(states) if len(states) > 1 else states[0]
        out, state = temporal.step(tokens, state, first)
        for j, a in enumerate(agents):
            a.state = state[j : j + 1]
        plans = [j for j, a in enumerate(agents) if a.planned]
        if not plans:
            return
        idx = torch.tensor(plans, device=tokens.device)
        extra = ModelAgent._planner_extra(agents, plans)
        p_out = model.planner(out.context[idx], goal[idx], ego[idx], **extra)
        info = {  # the module's per-agent info, for the agents that plan
            k: v[idx]
            for k, v in out.info.items()
            if torch.is_tensor(v) and v.dim() > 0 and v.shape[0] == len(agents)
        }
        ModelAgent._store_plans(agents, plans, p_out.waypoints, p_out.extras, info)

    @staticmethod
    def ego_pose(env: Any, record: dict[str, np.ndarray]) -> tuple[np.ndarray, float]:
        """The ego's own world pose (x, y), heading: its odometry, no other scene state."""
        vehicle = getattr(getattr(env, "unwrapped", env), "vehicle", None)
        if vehicle is not None:
            return np.asarray(vehicle.position, dtype=np.float64), float(vehicle.heading)
        if "pose" in record:
            pose = np.asarray(record["pose"], dtype=np.float64)
            return pose[:2], float(pose[2])

        raise DrivelabError(
            "ModelAgent with plan_every > 1 holds its plan in the world frame "
            "and needs the ego pose: pass the env (env.unwrapped.vehicle) or "
            "a record with 'pose' (StepRecorder records it), or plan_every=1."
        )

    @staticmethod
    def ego_to_world(points: np.ndarray, ego_xy: np.ndarray, heading: float) -> np.ndarray:
        """Ego frame (x forward, y left) ``[..., 2]`` -> world xy: inverse of world_to_ego."""
        c, s = np.cos(heading), np.sin(heading)
        # world = ego_xy + R(heading) (x, -y): x_w = c x + s y, y_w = s x - c y (y left)
        return np.asarray(points, dtype=np.float64) @ np.array([[c, s], [s, -c]]) + ego_xy

    def _weights(self, s: int) -> np.ndarray:
        """``[H, H+1]``: the held plan ``p_0, w_1..w_H`` -> its samples ``s + 5 k`` steps
        after planning, k = 1..H (linear interpolation, extrapolation past w_H)."""
        weights = self._resample.get(s)
        if weights is None:
            h = len(self.plan_world) - 1
            j = (s + WAYPOINT_STEPS * np.arange(1, h + 1)) / WAYPOINT_STEPS  # in 0.5 s units
            idx = np.minimum(np.floor(j).astype(np.int64), h - 1)
            weights = np.zeros((h, h + 1))
            weights[np.arange(h), idx] = 1.0 - (j - idx)
            weights[np.arange(h), idx + 1] = j - idx
            self._resample[s] = weights
        return weights

    def held_waypoints(self, s: int, ego_xy: np.ndarray, heading: float) -> np.ndarray:
        """The held plan ``s`` steps after planning, sampled at s + 5 (k+1) steps, ego frame."""
        return world_to_ego(self._weights(s) @ self.plan_world, ego_xy, heading).astype(np.float32)

    @staticmethod
    def _hold(
        agents: Sequence[ModelAgent], s: int, poses: Sequence[tuple[np.ndarray, float]]
    ) -> None:
        """:meth:`held_waypoints` of several agents ``s`` steps after their plans, in one
        array operation (elementwise the same arithmetic, so the same values)."""
        if len(agents) == 1:
            agents[0].waypoints = agents[0].held_waypoints(s, *poses[0])
            return
        world = agents[0]._weights(s) @ np.stack([a.plan_world for a in agents])  # [B,H,2]
        xy = np.stack([p[0] for p in poses])[:, None]  # [B,1,2]
        heading = np.array([p[1] for p in poses])[:, None]  # [B,1]
        held = world_to_ego(world, xy, heading).astype(np.float32)
        for a, w in zip(agents, held, strict=True):
            a.waypoints = w

    def act(self, env: Any, record: dict[str, np.ndarray]) -> np.ndarray:
        """One control step: ``[acc, steer]`` from the record (and the env's ego pose)."""
        return self.act_batch([self], [env], [record])[0]

    @staticmethod
    def act_batch(
        agents: Sequence[ModelAgent], envs: Sequence[Any], records: Sequence[dict[str, np.ndarray]]
    ) -> list[np.ndarray]:
        """One control step of several agents that share one model, each in its own env.

        The frames the agents encode this step go through one ``encode`` call and their plans
        through one ``plan`` call, so torch's fixed cost per call, which dominates a batch-1
        forward of a small model after a simulator step (docs/closed-loop.md "Speed"), is
        paid once per step for all of them (evaluation drives ``eval.batch_envs`` episodes in
        lockstep, drivelab.eval.rollout). Each agent keeps its own buffer, plan and PID; its
        result is its own :meth:`act`'s up to float rounding, as the model treats batch rows
        independently (GroupNorm, per-sample routing; not E-MoE's ``memory_update: always``,
        whose momentum update averages over the batch).
        """
        if not agents:
            return []
        lead = agents[0]
        if any(a.model is not lead.model for a in agents):
            raise ValueError(
                "act_batch: the agents must share one model (build them from "
                "the same module); act() drives agents with different models."
            )
        for a, env, rec in zip(agents, envs, records, strict=True):
            a.planned = a.plan_waypoints is None or a.t % a.plan_every == 0
            if a.reads:
                a._remember(env, rec)
        busy = [j for j, a in enumerate(agents) if a.planned or a.needed[a.t % a.plan_every]]
        if busy:
            threads = torch.get_num_threads()
            if lead.torch_threads is not None and threads != lead.torch_threads:
                torch.set_num_threads(lead.torch_threads)
            try:
                with torch.inference_mode():
                    if len(busy) == len(agents):
                        ModelAgent._infer_batch(agents, records)
                    else:
                        ModelAgent._infer_batch(
                            [agents[j] for j in busy], [records[j] for j in busy]
                        )
            finally:
                if torch.get_num_threads() != threads:
                    torch.set_num_threads(threads)
        return ModelAgent._control(agents, envs, records)

    @staticmethod
    def _control(
        agents: Sequence[ModelAgent], envs: Sequence[Any], records: Sequence[dict[str, np.ndarray]]
    ) -> list[np.ndarray]:
        """Each agent's waypoints of this step (the new plan, or the held one re-timed: one
        array operation per hold phase) -> its PID's action."""
        held: dict[int, list[tuple[ModelAgent, tuple[np.ndarray, float]]]] = {}
        for a, env, rec in zip(agents, envs, records, strict=True):
            if a.plan_every == 1:
                a.waypoints = a.plan_waypoints
            elif a.planned:
                a.plan_step, a.waypoints = a.t, a.plan_waypoints
                ego_xy, heading = a.ego_pose(env, rec)
                a.plan_world = np.concatenate(
                    [ego_xy[None], a.ego_to_world(a.plan_waypoints, ego_xy, heading)]
                )
            else:
                held.setdefault(a.t - a.plan_step, []).append((a, a.ego_pose(env, rec)))
        for s, group in held.items():
            ModelAgent._hold([a for a, _ in group], s, [p for _, p in group])
        actions = []
        for a, rec in zip(agents, records, strict=True):
            a.t += 1
            actions.append(a.controller.control(a.waypoints, float(rec["ego"][0])))
        return actions


class ExpertAgent:
    """The privileged expert itself (the reference row every report carries)."""

    kind = "expert"
    needs_observation = False  # reads the simulator directly

    def __init__(self):
        self.expert = None
        self.extras: dict[str, np.ndarray] = {}

    def reset(self, env: Any) -> None:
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

    The expert's internal state (MOBIL's target lane and lane-change timer, the search's
    current choice) is carried from plan to plan. ``expert_state="plan"`` (default): the
    next rollout starts from the shadow expert as it was ``replan_every`` steps into the
    current one, so the oracle keeps the decisions its plan committed to. ``"real"`` (the
    earlier scheme) runs an expert alongside on the real env, its action unused, and copies
    that one; but the PID starts a planned lane change before the expert's own timer fires
    (waypoint 1 is 0.5 s ahead), and once the ego is 0.6 m off its lane centre that expert
    counts itself as still "changing" back into its lane and never decides the change:
    every later plan says "back right, then left" and the ego straddles the lanes behind
    the leader until the time limit (overtake, docs/closed-loop.md). A fresh expert per
    rollout would postpone every lane change forever (its timer restarts at 0). The carried
    copy outlives its shadow env, so an expert must hold decision state only, no references
    into the env (true of every drivelab expert).
    """

    kind = "oracle"
    needs_observation = False
    EXPERT_STATES = ("plan", "real")

    def __init__(
        self, controller: Any, horizon: int = 4, replan_every: int = 5, expert_state: str = "plan"
    ):
        if expert_state not in self.EXPERT_STATES:
            raise ValueError(
                f"expert_state={expert_state!r}: use 'plan' (carry the shadow "
                "expert's decisions) or 'real' (an expert run on the real env)"
            )
        self.controller, self.horizon = controller, int(horizon)
        self.replan_every = max(1, int(replan_every))
        self.expert_state = expert_state
        self._next_expert: Any = None  # the shadow expert replan_every steps in
        self.plan: np.ndarray | None = None  # [L, 2] future world positions, 10 Hz
        self.since = 0
        self.extras: dict[str, np.ndarray] = {}

    def reset(self, env: Any) -> None:
        self.expert = make_expert(env)
        self.expert.reset(env)
        self.controller.reset()
        self.plan, self.since, self._next_expert = None, 0, None

    def _shadow(self, env: Any) -> tuple[np.ndarray, Any]:
        """The expert's rollout from now: ego positions ``[L, 2]`` (one per 10 Hz step) and a
        copy of the rollout's expert after ``replan_every`` steps (the next plan's start)."""
        # one deepcopy for both, so the expert's references into the env map to the copy
        sim, expert = copy.deepcopy((env.unwrapped, self.expert))
        poses, carried = [], None
        for k in range(self.horizon * WAYPOINT_STEPS + self.replan_every):
            if k == self.replan_every:
                carried = copy.deepcopy(expert)
            action = expert.act(sim)
            sim.step(np.asarray(action, np.float32))
            poses.append(np.array(sim.vehicle.position, dtype=np.float64))
            if sim.vehicle.crashed:
                break
        return np.stack(poses), carried if carried is not None else expert

    def act(self, env: Any, record: dict[str, np.ndarray]) -> np.ndarray:
        if self.plan is None or self.since >= self.replan_every:
            if self.expert_state == "plan" and self._next_expert is not None:
                self.expert = self._next_expert
            self.plan, self._next_expert = self._shadow(env)
            self.since = 0
        ego = env.unwrapped.vehicle
        idx = [
            min(self.since + WAYPOINT_STEPS * (k + 1) - 1, len(self.plan) - 1)
            for k in range(self.horizon)
        ]
        waypoints = world_to_ego(self.plan[idx], np.asarray(ego.position), float(ego.heading))
        self.since += 1
        if self.expert_state == "real":
            self.expert.act(env)  # advance the real expert's state as if it drove this step
        return self.controller.control(waypoints.astype(np.float32), float(ego.speed))


class StatePolicyAgent(ABC):
    """A policy over the RL state in the loop (:class:`drivelab.rl.observation.StateBuilder`,
    read from the simulator): :meth:`decide` every ``repeat`` control steps, the action held
    in between, the tracks ticked after every step, exactly as :class:`drivelab.rl.envs.
    DrivingEnv` trains. ``state`` is the env's ``rl.state`` (``{bev: {...}}``: the BEV
    history and ego history at policy steps of ``repeat`` control steps, each decided action
    recorded). Subclasses say how a state becomes an action (:meth:`decide`, and for several
    agents at once :meth:`decide_batch`); :meth:`act_batch` steps several agents of one
    class and model in lockstep with one :meth:`decide_batch` call."""

    kind = "model"
    needs_observation = False  # the state is read from the simulator, no camera frame

    def __init__(
        self,
        repeat: int,
        neighbours: int,
        torch_threads: int | None = 1,
        state: Any = None,
    ):
        self.spec = None
        self.model: Any = None  # what agents of one lockstep batch share (act_batch)
        self.repeat = int(repeat)
        self.state = StateBuilder.from_config(state, neighbours=neighbours, every=self.repeat)
        self.torch_threads = torch_threads
        self.extras: dict[str, np.ndarray] = {}
        self.waypoints = None
        self.t, self.action = 0, np.zeros(2, np.float32)

    @abstractmethod
    def decide(self, state: dict[str, np.ndarray]) -> np.ndarray:
        """``[acc, steer]`` for one state (PolicyAgent: a checkpoint; bench.sac: SB3's)."""

    @staticmethod
    def decide_batch(
        agents: Sequence[StatePolicyAgent], states: Sequence[dict[str, np.ndarray]]
    ) -> list[np.ndarray]:
        """``agents[i]``'s action for ``states[i]``: each agent's :meth:`decide` (a subclass
        with a batched policy overrides this with one call for all)."""
        return [a.decide(s) for a, s in zip(agents, states, strict=True)]

    def reset(self, env: Any) -> None:
        self.state.reset(env)
        self.t, self.action = 0, np.zeros(2, np.float32)

    def act(self, env: Any, record: dict[str, np.ndarray]) -> np.ndarray:
        return self.act_batch([self], [env], [record])[0]

    @staticmethod
    def act_batch(
        agents: Sequence[StatePolicyAgent],
        envs: Sequence[Any],
        records: Sequence[dict[str, np.ndarray]],
    ) -> list[np.ndarray]:
        """One control step of several agents of one class, each in its own env: the agents
        whose step decides get their actions from one :meth:`decide_batch` call."""
        deciding = []
        for j, (a, env) in enumerate(zip(agents, envs, strict=True)):
            if a.t > 0:
                a.state.tick(env)  # the env advanced one control step since the last call
            if a.t % a.repeat == 0:
                deciding.append(j)
        if deciding:
            lead = agents[deciding[0]]
            # all deciding envs' states in one pass (the BEV of all rasterised together)
            states = type(lead.state).observe_batch(
                [agents[j].state for j in deciding], [envs[j] for j in deciding]
            )
            threads = torch.get_num_threads()
            if lead.torch_threads is not None:
                torch.set_num_threads(lead.torch_threads)
            try:
                actions = type(lead).decide_batch([agents[j] for j in deciding], states)
            finally:
                torch.set_num_threads(threads)
            for j, action in zip(deciding, actions, strict=True):
                a = agents[j]
                a.action = np.asarray(action, np.float32)
                # the env clips what it applies; the state records the applied action
                a.state.record_action(np.clip(a.action.reshape(2), -1.0, 1.0))
        for a in agents:
            a.t += 1
        return [a.action.reshape(2) for a in agents]


class PolicyAgent(StatePolicyAgent):
    """An RL policy (:class:`drivelab.training.reinforcement.ReinforcementModule`) in the loop:
    its deterministic action (the squashed Gaussian's mode for SAC) on the state it trained
    on (``rl.state``), every ``rl.action_repeat`` control steps. Agents of one lockstep batch
    decide in one batched call (rows are independent: the same actions up to float
    rounding), a recurrent planner's per-episode states stacked along the batch."""

    def __init__(self, module: Any, torch_threads: int | None = 1):
        super().__init__(
            module.rl["action_repeat"], module.neighbours, torch_threads, module.rl.get("state")
        )
        self.module = self.model = module.eval()
        self.memory = None  # a recurrent planner's state in this episode (reset per episode)

    def decide(self, state: dict[str, np.ndarray]) -> np.ndarray:
        return self.decide_batch([self], [state])[0]

    @staticmethod
    def decide_batch(
        agents: Sequence[PolicyAgent], states: Sequence[dict[str, np.ndarray]]
    ) -> list[np.ndarray]:
        lead = agents[0]
        if any(a.module is not lead.module for a in agents):
            raise ValueError("PolicyAgent.decide_batch: the agents must share one module.")
        module = lead.module
        # the env's dtypes, as the training module keeps them: float32, the BEV masks uint8
        dtypes = lead.state.dtypes
        obs = {
            k: torch.from_numpy(np.stack([np.asarray(s[k], dtypes[k]) for s in states]))
            for k in states[0]
        }
        with torch.inference_mode():
            obs = module.add_predictions(obs)  # the module moves the state to its device
            if not getattr(module, "sequences", False):
                return list(module.act(obs, deterministic=True).cpu().numpy())
            # a recurrent planner (a world model's belief): one state per episode
            planner = module.planner
            first = torch.tensor([a.memory is None for a in agents], device=device_of(planner))
            rows = [planner.initial_state(1) if a.memory is None else a.memory for a in agents]
            memory = {k: torch.cat([r[k] for r in rows]) for k in rows[0]}
            action, memory = planner.act_step(
                *module.features(obs), memory, first, deterministic=True
            )
            for j, a in enumerate(agents):
                a.memory = {k: v[j : j + 1] for k, v in memory.items()}
            return list(action.cpu().numpy())

    def reset(self, env: Any) -> None:
        super().reset(env)
        self.memory: dict[str, torch.Tensor] | None = None
