"""Contracts between components (README.md "Plugins"): shapes and declared widths.

B batch, K history frames, N tokens, d width, H horizon, E ego width, G goal width.
Every component declares the widths it consumes and produces as plain int attributes,
so :mod:`drivelab.compose` can check a model before any training and name both sides
of a mismatch.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from drivelab.errors import DataError
from drivelab.schema import PAST_STATES, SENSORS

#: what a plugin may import (docs/plugin-api.md); KIND_TO_BASE and DECLARED_WIDTHS are
#: composition's own tables
__all__ = [
    "ActingPlanner",
    "DataSpec",
    "Encoder",
    "Loss",
    "OBSERVATION_FIELDS",
    "Planner",
    "PlannerOutput",
    "RecurrentActingPlanner",
    "RecurrentTemporalModule",
    "TemporalModule",
    "TemporalOutput",
    "TrajectoryPredictor",
]


@dataclass
class TemporalOutput:
    """``context [B,N,d]`` plus ``info`` (per-frame scores, selected indices, ...)."""

    context: Tensor
    info: dict[str, Tensor] = field(default_factory=dict)


@dataclass
class PlannerOutput:
    """``waypoints [B,H,2]`` in the ego frame (x forward, y left, metres) plus ``extras``.

    Reinforcement planners that act directly set ``actions [B,A]`` and declare
    ``Planner.produces = "actions"``.
    """

    waypoints: Tensor | None = None
    extras: dict[str, Tensor] = field(default_factory=dict)
    actions: Tensor | None = None


#: The observation fields an encoder may read (``Encoder.reads``): field -> what it holds, per
#: sample. Imitation data provides ``image`` and ``ego`` (plus ``bev`` with data.source.bev);
#: the RL environments (:mod:`drivelab.rl.observation`) provide ``ego``, ``goal``,
#: ``neighbours``, ``tracks`` and, with a trajectory predictor configured, ``predictions``;
#: with ``rl.state.bev`` also ``bev`` (its RL layout) and ``ego_history``.
OBSERVATION_FIELDS: dict[str, str] = {
    "image": "[C,H,W] the camera frame in [0, 1] (data.spec.sensor)",
    "bev": "[6,Hb,Wb] the BEV semantic masks in [0, 1]; in the RL env (rl.state.bev) uint8 "
    "0-255 [4+2T,H,W]: drivable, lane_lines, ego, route, then (vehicles, signal) at T policy "
    "steps, oldest first, all in the current ego frame (docs/think2drive-env.md)",
    "ego_history": "[3P] (speed / EGO_SCALE speed, acc, steer) applied at the P previous "
    "policy steps, oldest first, zeros before the episode start (rl.state.bev.previous)",
    "ego": "[E] the ego vector (drivelab.schema.EGO_FIELDS / EGO_SCALE)",
    "goal": "[G] route command one-hot + goal (x, y) / GOAL_SCALE, ego frame",
    "neighbours": "[M,5] present, x, y, vx, vy of the M nearest vehicles in the region of "
    "interest, ego frame (x forward, y left), / NEIGHBOUR_SCALE",
    "tracks": "[M+1,T_in,4] past (x, y, vx, vy) of the ego (row 0) and those vehicles, ego "
    "frame at the current step (drivelab.data.tracks), zeros where absent",
    "predictions": "[M+1,T_out,4] a trajectory predictor's forecast of those tracks, same frame",
}


class Encoder(nn.Module, ABC):
    """One frame: ``image [B,C,H,W]``, ``ego [B,E]`` -> ``tokens [B,N,d]``.

    Declares ``in_channels`` (C), ``ego_dim`` (E), ``out_dim`` (d) and ``num_tokens`` (N).
    ``reads`` names the observation fields (:data:`OBSERVATION_FIELDS`) ``forward`` takes, as
    keyword arguments of those names: ``("image", "ego")`` for every camera encoder (the
    default, so existing plugins and checkpoints are unchanged); a state encoder of the RL
    environments declares e.g. ``("ego", "neighbours", "predictions")``. What it reads is
    checked against what the data or the environment provides before any training.
    """

    in_channels: int
    ego_dim: int
    out_dim: int
    num_tokens: int
    requires: ClassVar[tuple[str, ...]] = ()  # as TemporalModule.requires
    reads: ClassVar[tuple[str, ...]] = ("image", "ego")

    @abstractmethod
    def forward(self, image: Tensor, ego: Tensor) -> Tensor:
        """Encode one frame into tokens (the fields of ``reads``, by name)."""


class TemporalModule(nn.Module, ABC):
    """``current [B,N,d]``, ``history [B,K,N,d]``, ``history_mask [B,K]`` -> TemporalOutput.

    Declares ``in_dim`` and ``out_dim``. ``uses_history = False`` lets the training
    module skip encoding the K history frames (the "current frame only" rows).
    ``history_mask`` is True where a history frame is real (False: padding at episode start).
    """

    in_dim: int
    out_dim: int
    uses_history: ClassVar[bool] = True
    #: True for a :class:`RecurrentTemporalModule` (a state from frame to frame instead of a
    #: window of K1 history frames; docs/architecture.md)
    recurrent: ClassVar[bool] = False
    #: What a component reads beyond the window fields: ``"chunk"`` (chunk batches),
    #: ``"bev"`` (``data.source.bev``). Checked against the data config before any data is
    #: opened (:func:`drivelab.config.checks.model_problems`); losses may declare it too.
    requires: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def forward(self, current: Tensor, history: Tensor, history_mask: Tensor) -> TemporalOutput:
        """Fuse the current frame with its history."""


class RecurrentTemporalModule(TemporalModule):
    """A temporal module that carries a state from frame to frame:
    trained over chunk batches by :meth:`forward_sequence`, driven by :meth:`initial_state`
    and :meth:`step` (the agent keeps one state per episode). The window call runs one frame
    from a fresh state, so the composition checks and a dry run see the same module."""

    recurrent: ClassVar[bool] = True
    uses_history: ClassVar[bool] = False
    requires: ClassVar[tuple[str, ...]] = ("chunk",)

    @abstractmethod
    def initial_state(self, batch_size: int, like: Tensor) -> Tensor:
        """The state before an episode's first frame, ``[B, ...]`` (``like``: dtype/device)."""

    @abstractmethod
    def step(self, current: Tensor, state: Tensor, first: Tensor) -> tuple[TemporalOutput, Tensor]:
        """One frame: ``current [B,N,d]``, the state after the previous frame, ``first [B]``
        (True: the episode starts here, the state is reset) -> (output, new state)."""

    @abstractmethod
    def forward_sequence(
        self, tokens: Tensor, chunk: dict[str, Tensor], encoder: nn.Module
    ) -> TemporalOutput:
        """Every frame of a chunk batch: ``tokens [C,L,N,d]`` (zeros where
        ``chunk["mask"]`` is False) -> ``context [C,L,N',d']``, the state reset where
        ``chunk["first"]`` is True. ``info`` tensors are per chunk frame (``[C,L,...]``) or
        scalars; ``encoder`` is the model's (e.g. for an EMA target branch)."""

    def forward(self, current: Tensor, history: Tensor, history_mask: Tensor) -> TemporalOutput:
        first = torch.ones(current.shape[0], dtype=torch.bool, device=current.device)
        out, _ = self.step(current, self.initial_state(current.shape[0], current), first)
        return out


class Planner(nn.Module, ABC):
    """``context [B,N,d]``, ``goal [B,G]``, ``ego [B,E]`` -> PlannerOutput.

    Declares ``in_dim`` (d), ``goal_dim`` (G), ``ego_dim`` (E) and ``horizon`` (H).
    ``produces`` is ``"waypoints"`` for imitation planners, ``"actions"`` for RL ones.
    """

    in_dim: int
    goal_dim: int
    ego_dim: int
    horizon: int
    produces: ClassVar[str] = "waypoints"
    requires: ClassVar[tuple[str, ...]] = ()  # as TemporalModule.requires
    #: window fields it reads besides context, goal and ego, passed as keyword arguments of
    #: those names (an instance may set it from its arguments): ``("ego_past",
    #: "ego_past_mask")``, the past states (WINDOW_FIELDS) every data source and the
    #: closed-loop agent provide
    reads: tuple[str, ...] = ()
    #: False for a planner whose output does not depend on ``context`` (the constant-velocity
    #: reference): the closed-loop agent then runs neither the encoder nor the temporal
    #: module and passes an empty ``[B,0,d]`` context
    reads_context: ClassVar[bool] = True

    @abstractmethod
    def forward(self, context: Tensor, goal: Tensor, ego: Tensor) -> PlannerOutput:
        """Plan from the fused context."""


class ActingPlanner(Planner):
    """A reinforcement planner: acts (``produces = "actions"``, ``[B, action_dim]`` in [-1, 1],
    ContinuousAction's [acc, steer]) and learns from replayed transitions by its own update.

    Trained by :class:`drivelab.training.reinforcement.ReinforcementModule` (manual
    optimisation): it declares its optimisers (:meth:`optimizer_groups`: name -> parameters
    and learning rate; ``feature_group`` names the one that also trains the encoder and the
    temporal module) and runs one gradient update per :meth:`update` call. ``horizon`` is 0
    (no waypoints).
    """

    produces: ClassVar[str] = "actions"
    action_dim: int
    batch_size: int
    feature_group: ClassVar[str]

    def compile_targets(self) -> list[nn.Module]:
        """What ``model.compile`` compiles (drivelab.compiling): the planner's networks, its
        child modules (a ModuleList's or ModuleDict's items each), since ``act`` and
        ``update`` call them, not the planner's ``forward``."""
        out: list[nn.Module] = []
        for child in self.children():
            if isinstance(child, (nn.ModuleList, nn.ModuleDict)):
                out.extend(child.children())
            else:
                out.append(child)
        return out

    @abstractmethod
    def act(self, context: Tensor, goal: Tensor, ego: Tensor, deterministic: bool) -> Tensor:
        """Actions ``[B, action_dim]`` for the fused state (sampled, or the policy's mode)."""

    @abstractmethod
    def optimizer_groups(self) -> dict[str, tuple[list[nn.Parameter], float]]:
        """Optimiser name -> (its parameters, learning rate)."""

    @abstractmethod
    def update(
        self, batch: dict[str, Any], features: Any, optimizers: dict[str, Any], backward: Any
    ) -> dict[str, Tensor]:
        """One gradient update from a replay batch (``obs``/``next`` state dicts, ``action``,
        ``reward``, ``terminated``). ``features(obs) -> (context, goal, ego)`` runs the encoder
        and temporal module; ``optimizers`` are :meth:`optimizer_groups`' by name, stepped
        here after ``backward(loss)``. Returns named scalars to log."""

    def random_actions(self, n: int) -> Tensor:
        """The warm-up's actions before ``rl.learning_starts``: uniform in [-1, 1]^2, drawn on
        the CPU (they go to the environments; the same draws on any device)."""
        return torch.rand(int(n), 2, device="cpu") * 2.0 - 1.0

    def forward(self, context: Tensor, goal: Tensor, ego: Tensor) -> PlannerOutput:
        return PlannerOutput(actions=self.act(context, goal, ego, deterministic=True))


class RecurrentActingPlanner(ActingPlanner):
    """An acting planner with a state per environment (a world model's belief) that learns
    from replayed *sequences* (``replay = "sequences"``: B x ``sequence_length`` steps).

    :meth:`act_step` advances the state with one observation (rows with ``first`` start an
    episode: the state resets there). A sequence batch holds ``obs`` fields ``[B, T, ...]``,
    ``action`` (a_{t-1}, the action that led to obs t; zero at an episode's first step),
    ``reward`` (r_t, received on arriving at obs t), ``terminal`` and ``first`` ``[B, T]``.
    :meth:`act` is one step from a fresh state.
    """

    replay: ClassVar[str] = "sequences"
    sequence_length: int

    @abstractmethod
    def initial_state(self, n: int) -> dict[str, Tensor]:
        """The state of ``n`` environments before their first observation."""

    @abstractmethod
    def act_step(
        self,
        context: Tensor,
        goal: Tensor,
        ego: Tensor,
        state: dict[str, Tensor],
        first: Tensor,
        deterministic: bool,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """(actions ``[B, action_dim]``, the next state) for one observation per row."""

    def act(self, context: Tensor, goal: Tensor, ego: Tensor, deterministic: bool) -> Tensor:
        n = context.shape[0]
        first = torch.ones(n, dtype=torch.bool, device=context.device)
        return self.act_step(context, goal, ego, self.initial_state(n), first, deterministic)[0]


class Loss(nn.Module, ABC):
    """``(batch, outputs) -> {name: scalar}``; the YAML weight multiplies every term.

    ``outputs`` holds ``waypoints`` (planner), ``planner`` (its extras), ``temporal`` (the
    temporal module's info) and ``context`` (the fused tokens ``[B,N,d]`` the planner read).
    """

    requires: ClassVar[tuple[str, ...]] = ()  # as TemporalModule.requires

    @abstractmethod
    def forward(self, batch: dict[str, Tensor], outputs: dict[str, Any]) -> dict[str, Tensor]:
        """Named scalar loss terms."""


class TrajectoryPredictor(nn.Module, ABC):
    """``tracks [B,V,T_in,4]``, ``mask [B,V]`` -> ``future [B,V,T_out,4]``.

    A scene of V vehicles, node 0 the target; every track is (x, y, vx, vy) in the target's
    frame at the last input step (x forward, y left, m and m/s; :mod:`drivelab.data.tracks`),
    one sample every ``TRACK_STEPS`` control steps (drivelab.schema). ``mask`` is True
    where a node is a real vehicle. Declares ``in_steps`` (T_in) and ``out_steps`` (T_out).
    """

    in_steps: int
    out_steps: int

    @abstractmethod
    def forward(self, tracks: Tensor, mask: Tensor) -> Tensor:
        """Forecast every node's next ``out_steps`` samples."""


KIND_TO_BASE: dict[str, type[nn.Module]] = {
    "encoder": Encoder,
    "temporal": TemporalModule,
    "planner": Planner,
    "loss": Loss,
    "predictor": TrajectoryPredictor,
}

#: Widths each kind must declare (checked by drivelab.compose).
DECLARED_WIDTHS: dict[str, tuple[str, ...]] = {
    "encoder": ("in_channels", "ego_dim", "out_dim", "num_tokens"),
    "temporal": ("in_dim", "out_dim"),
    "planner": ("in_dim", "goal_dim", "ego_dim", "horizon"),
    "loss": (),
    "predictor": ("in_steps", "out_steps"),
}


@dataclass(frozen=True)
class DataSpec:
    """What the data provides: the widths the first and last components must match."""

    image_channels: int
    image_size: tuple[int, int]
    ego_dim: int
    goal_dim: int
    horizon: int
    history: int  # K1: history frames per window
    stride: int = 1  # control steps between history frames
    #: ego measurements the model sees (drivelab.schema.EGO_FIELDS); the others are zeroed
    ego_inputs: tuple[str, ...] = ("speed", "heading", "steering", "acceleration", "lateral_offset")
    #: the camera the model's ``image`` comes from (drivelab.schema.SENSORS): the top-down
    #: render (``image`` field) or the front pinhole camera (``front`` field)
    sensor: str = "topdown"
    #: that camera's settings (plain data, from the dataset's manifest; None for topdown), so
    #: a checkpoint drives closed-loop with the camera it was trained on
    sensor_settings: dict[str, Any] | None = None

    def __post_init__(self):
        object.__setattr__(self, "ego_inputs", tuple(self.ego_inputs))

        if self.sensor not in SENSORS:
            raise DataError(
                f"data.spec.sensor={self.sensor!r} is unknown; the known sensors are "
                f"{list(SENSORS)} (topdown: the top-down render, front: the forward camera)."
            )

    def example_batch(self, batch_size: int = 2) -> dict[str, Tensor]:
        """A zero batch of the right shapes, for dry runs of a composed model."""

        h, w = self.image_size
        k = self.history
        return {
            "image": torch.zeros(batch_size, self.image_channels, h, w),
            "ego": torch.zeros(batch_size, self.ego_dim),
            "goal": torch.zeros(batch_size, self.goal_dim),
            "history_image": torch.zeros(batch_size, k, self.image_channels, h, w),
            "history_ego": torch.zeros(batch_size, k, self.ego_dim),
            "history_mask": torch.ones(batch_size, k, dtype=torch.bool),
            "waypoints": torch.zeros(batch_size, self.horizon, 2),
            "ego_past": torch.zeros(batch_size, PAST_STATES, 3),
            "ego_past_mask": torch.ones(batch_size, PAST_STATES, dtype=torch.bool),
        }
