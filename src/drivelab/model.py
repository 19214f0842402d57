"""The composed driving model: encoder per frame -> temporal over history -> planner.

This is the one forward pass every imitation experiment shares (README.md "Configs");
the closed-loop Agent calls :meth:`DrivingModel.encode` once per frame and
:meth:`DrivingModel.plan` on its own FIFO buffer of past features.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from omegaconf import ListConfig, OmegaConf
from torch import Tensor, nn

from drivelab.compiling import compile_components
from drivelab.compose import _label, build_component, check_widths, dry_run, node_dict
from drivelab.contracts import DataSpec, Encoder, Planner, TemporalModule
from drivelab.errors import CompositionError, DataError


class DrivingModel(nn.Module):
    """encoder (per frame) -> temporal (current + K history tokens) -> planner."""

    def __init__(
        self,
        encoder: Encoder,
        temporal: TemporalModule,
        planner: Planner,
        history_grad: bool = True,
    ):
        super().__init__()
        self.encoder = encoder
        self.temporal = temporal
        self.planner = planner
        self.history_grad = bool(history_grad)
        bind = getattr(temporal, "bind_encoder", None)
        if callable(bind):  # e.g. an EMA target copy of the encoder (drivelab-byol)
            bind(encoder)

    def encode(self, image: Tensor, ego: Tensor) -> Tensor:
        """``image [B,C,H,W]``, ``ego [B,E]`` -> ``tokens [B,N,d]``."""
        return self.encoder(image, ego)

    def encode_window(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Encode the current frame and, if the temporal module reads it, the K history frames.

        History frames go through the encoder in one batch of ``B*K`` frames. A temporal
        module with ``uses_history = False`` gets an empty ``[B,0,N,d]`` history instead.
        With ``history_grad=False`` (YAML ``model.history_grad``) the K history frames are
        encoded without gradient, as the closed-loop FIFO buffer holds features computed at
        earlier steps (TEX-Drive Sec. 3.2 "stores previously encoded features"): the encoder
        learns from the current frame only, and training skips K1 backward passes per window.
        """
        image, ego = batch["image"], batch["ego"]
        b = image.shape[0]
        if not self.temporal.uses_history:
            current = self.encode(image, ego)
            return current, current.new_zeros(b, 0, *current.shape[1:])
        h_img, h_ego = batch["history_image"], batch["history_ego"]
        k = h_img.shape[1]
        if not self.history_grad:
            current = self.encode(image, ego)
            with torch.no_grad():
                history = self.encode(h_img.flatten(0, 1), h_ego.flatten(0, 1))
            return current, history.unflatten(0, (b, k))
        frames = torch.cat([image.unsqueeze(1), h_img], dim=1).flatten(0, 1)
        egos = torch.cat([ego.unsqueeze(1), h_ego], dim=1).flatten(0, 1)
        tokens = self.encode(frames, egos).unflatten(0, (b, k + 1))
        return tokens[:, 0], tokens[:, 1:]

    def _encode_frames(self, chunk: Mapping[str, Tensor], index: Tensor) -> Tensor:
        """Tokens of the chunk frames at flat ``index`` (frames are stored uint8, CHUNK_FIELDS)."""
        frames = chunk["image"].flatten(0, 1)[index]
        frames = frames.float().div_(255.0) if frames.dtype == torch.uint8 else frames
        return self.encode(frames, chunk["ego"].flatten(0, 1)[index])

    def _frame_table(
        self, chunk: Mapping[str, Tensor], needed: Tensor, grad_set: Tensor, live_grad: bool
    ) -> tuple[Tensor, Tensor | None]:
        """Tokens of every chunk frame in ``needed`` at its flat index (zeros elsewhere), and
        the tokens of ``grad_set`` (None with ``history_grad``: every needed frame is encoded
        with gradient). Without ``history_grad`` only ``grad_set`` (the windows' own frames)
        is encoded with gradient; ``live_grad``: whether the table's rows of those frames
        keep it (the recurrent path) or are detached (window history reads no gradient)."""
        n = chunk["mask"].numel()
        if self.history_grad:
            tokens = self._encode_frames(chunk, needed)
            return tokens.new_zeros(n, *tokens.shape[1:]).index_copy(0, needed, tokens), None
        rest = needed[~torch.isin(needed, grad_set)]
        live = self._encode_frames(chunk, grad_set)
        table = live.new_zeros(n, *live.shape[1:])
        if len(rest):
            with torch.no_grad():
                table = table.index_copy(0, rest, self._encode_frames(chunk, rest))
        table = table.index_copy(0, grad_set, live if live_grad else live.detach())
        return table, live

    def encode_chunks(self, batch: Mapping[str, Any]) -> tuple[Tensor, Tensor, int]:
        """A chunk batch (:mod:`drivelab.data.chunks`): every frame a window reads is encoded
        once, then each window takes its current tokens and its K1 history tokens from them.

        Returns ``current [W,N,d]``, ``history [W,K1,N,d]`` (zeros where ``history_mask`` is
        False, as the closed-loop buffer holds before the episode start) and the number of
        frames encoded. ``history_grad`` keeps its meaning: with False the frames are encoded
        with gradient only where they are some window's current frame and history tokens
        carry none, so loss and gradients equal the window path's on the same windows.
        """
        w_index = batch["window_index"]
        if not self.temporal.uses_history:
            current = self._encode_frames(batch["chunk"], w_index)
            return (
                current,
                current.new_zeros(len(w_index), 0, *current.shape[1:]),
                int(len(w_index)),
            )
        h_index, h_mask = batch["history_index"], batch["history_mask"]
        needed = torch.unique(torch.cat([w_index, h_index[h_mask]]))
        grad_set = torch.unique(w_index)
        table, live = self._frame_table(batch["chunk"], needed, grad_set, live_grad=False)
        if live is None:  # history_grad: every frame with gradient
            current = table[w_index]
        else:
            current = live[torch.searchsorted(grad_set, w_index)]
        history = table[h_index] * h_mask[:, :, None, None].to(table.dtype)
        return current, history, int(len(needed))

    def forward_recurrent(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        """A recurrent temporal module over a chunk batch: every real frame of every chunk is
        encoded, the module runs through each chunk in time order (its state reset at
        ``first``), and each window plans from its current frame's context; the module's
        ``chunk`` also holds ``window [C,L]``, True at the windows' own frames. Frames before a
        chunk's first window (its K1 * stride prefix) warm the state up; the closed-loop
        agent's state has seen every frame since the episode start (docs/architecture.md).
        ``history_grad=False``: only the windows' own frames are encoded with gradient; the
        other frames (the warm-up prefix, steps whose label horizon holds collection noise)
        still advance the state, and the losses still read them, but send the encoder no
        gradient: a third of the backward passes at the data's ~3 frames per window."""
        if "chunk" not in batch:
            raise CompositionError(
                f"The temporal module '{getattr(self.temporal, 'plugin_name', '?')}' is "
                "recurrent and trains on consecutive frames: set data.batching=chunks."
            )
        chunk = batch["chunk"]
        c, length = chunk["mask"].shape
        real = torch.nonzero(chunk["mask"].flatten()).squeeze(1)
        # the encoder learns from the windows' frames alone without history_grad; the others
        # carry the state (with gradient into the temporal module, none into the encoder)
        live_index = torch.unique(batch["window_index"])
        table, _ = self._frame_table(chunk, real, live_index, live_grad=True)
        window = torch.zeros(c * length, dtype=torch.bool, device=real.device)
        window[batch["window_index"]] = True  # the frames that are some window's own
        chunk = {**chunk, "window": window.view(c, length)}
        t_out = self.temporal.forward_sequence(table.unflatten(0, (c, length)), chunk, self.encoder)
        context = t_out.context.flatten(0, 1)[batch["window_index"]]
        p_out = self.planner(context, batch["goal"], batch["ego"], **self.planner_inputs(batch))
        return {
            "waypoints": p_out.waypoints,
            "actions": p_out.actions,
            "context": context,
            "planner": p_out.extras,
            "temporal": t_out.info,
            "frames_encoded": int(len(real)),
        }

    def after_optimizer_step(self, progress: float) -> None:
        """Components' post-update hooks (e.g. an EMA target network): ``progress`` is the
        fraction of training done, in [0, 1]. The training module calls it after every
        optimiser step."""
        for part in (self.encoder, self.temporal, self.planner):
            hook = getattr(part, "after_optimizer_step", None)
            if callable(hook):
                hook(progress)

    def planner_inputs(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        """The window fields the planner reads besides goal and ego (``Planner.reads``)."""
        reads = tuple(getattr(self.planner, "reads", ()))
        missing = [k for k in reads if k not in batch]
        if missing:
            raise DataError(
                f"{_label('planner', self.planner)} reads {missing}, which this batch lacks "
                f"(it holds {sorted(batch)}): every window source of drivelab.data provides "
                f"them; a custom source must add them (drivelab.schema.WINDOW_FIELDS)."
            )
        return {k: batch[k] for k in reads}

    def plan(
        self,
        current: Tensor,
        history: Tensor,
        history_mask: Tensor,
        goal: Tensor,
        ego: Tensor,
        extra: Mapping[str, Tensor] | None = None,
    ) -> dict[str, Any]:
        """Temporal fusion then planning; returns the outputs dict the losses read.
        ``extra``: the planner's other inputs (:meth:`planner_inputs`)."""
        t_out = self.temporal(current, history, history_mask)
        p_out = self.planner(t_out.context, goal, ego, **(extra or {}))
        return {
            "waypoints": p_out.waypoints,
            "actions": p_out.actions,
            "context": t_out.context,  # the fused tokens (auxiliary heads decode them)
            "planner": p_out.extras,
            "temporal": t_out.info,
        }

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        """A window batch or a chunk batch (``"chunk"`` in it): the same outputs per window;
        ``outputs["frames_encoded"]`` counts the frames the encoder ran on."""
        if self.temporal.recurrent:
            return self.forward_recurrent(batch)
        if "chunk" in batch:
            current, history, frames = self.encode_chunks(batch)
        else:
            current, history = self.encode_window(batch)
            frames = current.shape[0] * (1 + history.shape[1])
        mask = batch["history_mask"]
        if history.shape[1] == 0:
            mask = mask[:, :0]
        extra = self.planner_inputs(batch)
        out = self.plan(current, history, mask, batch["goal"], batch["ego"], extra)
        out["frames_encoded"] = frames
        return out


class LossSet(nn.Module):
    """The YAML list of losses: total = sum_i weight_i * sum(terms of loss_i)."""

    def __init__(self, losses: Sequence[tuple[str, nn.Module, float]]):
        super().__init__()
        if not losses:
            raise CompositionError(
                "model.losses is empty: list at least one loss, e.g. "
                "losses: [{name: waypoint_l1, weight: 1.0}]."
            )
        self.names = [name for name, _, _ in losses]
        self.weights = [float(w) for _, _, w in losses]
        self.losses = nn.ModuleList([m for _, m, _ in losses])

    def forward(self, batch: Mapping[str, Tensor], outputs: Mapping[str, Any]):
        total = None
        terms: dict[str, Tensor] = {}
        for name, weight, loss in zip(self.names, self.weights, self.losses, strict=True):
            for key, value in loss(batch, outputs).items():
                if key in terms:
                    raise CompositionError(
                        f"Two losses report a term named '{key}' (the second is '{name}'); "
                        f"term names must be unique."
                    )
                terms[key] = value
                total = weight * value if total is None else total + weight * value
        return total, terms


def build_losses(nodes: Any) -> LossSet:
    """``[{name, weight, ...args}, ...]`` -> LossSet (weight defaults to 1.0)."""
    if isinstance(nodes, ListConfig):
        nodes = OmegaConf.to_container(nodes, resolve=True)
    keys: list[str] | None = None
    if isinstance(nodes, Mapping):  # {label: {name, weight}} also accepted, so experiments merge
        keys = [f"model.losses.{label}" for label in nodes]
        nodes = list(nodes.values())
    if not isinstance(nodes, Sequence) or isinstance(nodes, str):
        raise CompositionError(f"model.losses must be a list of {{name, weight}}, got {nodes!r}.")
    built = []
    for i, node in enumerate(nodes):
        kwargs = node_dict(node)
        weight = check_loss_weight(
            kwargs.pop("weight", 1.0), keys[i] if keys else f"model.losses[{i}]", kwargs
        )
        module = build_component("loss", kwargs)
        built.append((module.plugin_name, module, weight))
    return LossSet(built)


def check_loss_weight(weight: Any, where: str, node: Mapping[str, Any]) -> float:
    """A loss's ``weight``: a finite number >= 0 (0 switches the loss off). A negative one
    would maximise the loss and train the model away from its target, NaN or inf make every
    step's total loss non-finite: both are refused before training, naming the key."""
    ok = isinstance(weight, (int, float)) and not isinstance(weight, bool)
    if not ok or not math.isfinite(float(weight)) or float(weight) < 0:
        name = node.get("name", "?") if isinstance(node, Mapping) else "?"
        raise CompositionError(
            f"{where}.weight={weight!r} (loss '{name}'): a loss weight must be a finite "
            f"number >= 0 (0 switches the loss off); a negative weight maximises the loss "
            f"instead of minimising it. Set e.g. {where}.weight=1.0."
        )
    return float(weight)


def build_model(model_cfg: Any, spec: DataSpec, check: bool = True) -> tuple[DrivingModel, LossSet]:
    """Build encoder, temporal, planner and losses from ``model_cfg``; check widths and shapes."""
    cfg = node_dict(model_cfg)
    for kind in ("encoder", "temporal", "planner"):
        if kind not in cfg:
            raise CompositionError(
                f"The model node has no '{kind}': compose one with model/{kind}=<name> "
                f"(see conf/model/{kind}/)."
            )
    encoder = build_component("encoder", cfg["encoder"])
    temporal = build_component("temporal", cfg["temporal"])
    planner = build_component("planner", cfg["planner"])
    if getattr(planner, "produces", "waypoints") != "waypoints":
        raise CompositionError(
            f"planner '{planner.plugin_name}' produces {planner.produces}: it acts and learns "
            f"from reward, so it trains under `python -m drivelab.rl` (model=sac), not by "
            f"imitation. Pick a waypoint planner here (model/planner=mlp, ...)."
        )
    check_widths(spec, encoder, temporal, planner)
    for part in (encoder, temporal, planner):  # a component's own check of the data it gets
        hook = getattr(part, "check_spec", None)
        if callable(hook):
            hook(spec)
    model = DrivingModel(
        encoder, temporal, planner, history_grad=bool(cfg.get("history_grad", True))
    )
    losses = build_losses(cfg.get("losses", []))
    if check:
        dry_run(model, spec, losses)
    # after the dry run, which runs eagerly: the first real batch compiles
    compile_components((encoder, temporal, planner, losses), cfg.get("compile", False))
    return model, losses
