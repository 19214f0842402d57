"""BYOL-Drive's losses (Sec. 4.2): L = λ1 L_pred + λ2 L_BeV + λ3 L_policy, the λ being the
YAML weights of the three losses (paper: 1.0, 0.5, 0.1; Table 2).

- ``byol_pred``: L_pred, the closed-form 2-Wasserstein distance between U_φ's predicted
  N(μ̂_{t+1}, σ̂_{t+1}) and the target sg[N(μ_{t+1}, σ_{t+1})], over the frame pairs of a
  chunk (:mod:`.world_model`);
- ``byol_bev``: L_BeV, a BEV segmentation head g_θ on concat[s_t, h_t] against the dataset's
  BEV channels; it holds the head (as drivelab-oxav's source heads do);
- ``waypoint_mse``: L_policy, the squared error of the policy's output. The paper's policy
  outputs actions; drivelab's closed loop drives waypoints through the PID like every
  other planner, so the policy predicts the expert's waypoints (docs/results-byol.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from drivelab.contracts import Loss
from drivelab.errors import CompositionError, DataError
from drivelab.schema import BEV_CHANNELS

from .gaussian import w2_squared

FORMS = ("squared", "distance")


class PredictionW2(Loss):
    """L_pred: mean over the valid (t, t+1) pairs of W2 between the predicted and the
    target cell Gaussians. ``form``: ``squared`` (W2², the smooth closed form; default) or
    ``distance`` (W2 itself); ``per_cell``: divide by the number of cells x channels, so the
    term's scale does not grow with the grid (default true)."""

    requires = ("chunk",)

    def __init__(self, form: str = "squared", per_cell: bool = True):
        super().__init__()
        if form not in FORMS:
            raise ValueError(f"form must be one of {FORMS}, got {form!r}")
        self.form, self.per_cell = form, bool(per_cell)

    def forward(self, batch: dict[str, Tensor], outputs: dict[str, Any]) -> dict[str, Tensor]:
        info = outputs.get("temporal", {})
        if "pred_mean" not in info:
            raise CompositionError(
                "Loss byol_pred needs the world model's predictions: use model/temporal=byol "
                "with predict: true (model.temporal.predict=true)."
            )
        mask = info["pred_mask"]
        pm, ps = info["pred_mean"][mask], info["pred_std"][mask]
        tm, ts = info["target_mean"][mask], info["target_std"][mask]
        if not len(pm):
            return {"pred_w2": info["pred_mean"].sum() * 0.0}
        d2 = w2_squared(pm, ps, tm.detach(), ts.detach(), dims=3)
        if self.per_cell:
            d2 = d2 / float(pm[0].numel())
        value = d2 if self.form == "squared" else torch.sqrt(d2 + 1e-12)
        return {"pred_w2": value.mean()}


class BEVHead(Loss):
    """L_BeV: g_θ(concat[s_t, h_t]) -> per-channel logits of the BEV crop the state covers,
    binary cross-entropy against the dataset's channels (> 0 = present; the channels overlap,
    so one sigmoid each rather than a softmax), over the world model's loss frames
    (``info["loss_mask"]``: the windows' frames by default).

    ``channels``: BEV_CHANNELS to learn; ``state``: the world model's grid, resolution and
    ahead (the encoder's); ``raster``: the dataset's BEV raster (drivelab.sim.bev's 1 m/px,
    48 m ahead); the label is the raster's crop over the state's extent."""

    requires = ("chunk", "bev")

    def __init__(
        self,
        state_channels: int,
        hidden_dim: int,
        grid: Sequence[int] = (16, 16),
        resolution: float = 2.0,
        ahead: float = 32.0,
        channels: Sequence[str] = ("drivable", "lane_lines", "vehicles", "signal"),
        raster: dict | None = None,
        width: int = 32,
        context_channels: int = 8,
    ):
        super().__init__()
        unknown = [c for c in channels if c not in BEV_CHANNELS]
        if unknown or not channels:
            raise ValueError(f"channels {unknown or '[]'} : choose from {list(BEV_CHANNELS)}")
        self.channel_index = [BEV_CHANNELS.index(c) for c in channels]
        self.names = list(channels)
        self.grid = (int(grid[0]), int(grid[1]))
        r = dict(raster or {})
        self.raster_res = float(r.get("resolution", 1.0))
        self.raster_ahead = float(r.get("ahead", 48.0))
        self.raster_size = tuple(int(v) for v in r.get("size", (64, 64)))
        top = (self.raster_ahead - float(ahead)) / self.raster_res
        left = self.raster_size[1] * self.raster_res / 2 - self.grid[1] * resolution / 2
        left /= self.raster_res
        rows = self.grid[0] * float(resolution) / self.raster_res
        cols = self.grid[1] * float(resolution) / self.raster_res
        crop = [top, left, rows, cols]
        if any(abs(v - round(v)) > 1e-6 for v in crop) or top < 0 or left < 0:
            raise ValueError(
                f"The state's extent (ahead {ahead} m, {self.grid} cells of {resolution} m) "
                f"is not a whole-pixel crop of the BEV raster ({r or 'defaults'})."
            )
        self.crop = tuple(int(round(v)) for v in crop)
        if self.crop[0] + self.crop[2] > self.raster_size[0] or (
            self.crop[1] + self.crop[3] > self.raster_size[1]
        ):
            raise ValueError(f"The state's extent leaves the BEV raster {self.raster_size}.")
        self.out_size = (self.crop[2], self.crop[3])
        self.context = nn.Linear(int(hidden_dim), int(context_channels))
        self.net = nn.Sequential(
            nn.Conv2d(int(state_channels) + int(context_channels), width, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(width, width, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(width, len(self.names), 1),
        )

    def logits(self, sample: Tensor, hidden: Tensor) -> Tensor:
        """s_t ``[B,C_s,H,W]``, h_t ``[B,D_h]`` -> BEV logits ``[B, channels, *out_size]``:
        the convolutions run on the state's grid, the logits are upsampled bilinearly to the
        label crop (a conv head at the label's 1 m cells costs 4x as much per frame)."""
        ctx = self.context(hidden)[:, :, None, None].expand(-1, -1, *sample.shape[-2:])
        out = self.net(torch.cat([sample, ctx], dim=1))
        if tuple(out.shape[-2:]) != self.out_size:
            out = F.interpolate(out, size=self.out_size, mode="bilinear", align_corners=False)
        return out

    def labels(self, bev: Tensor) -> Tensor:
        """The raster ``[B,6,H,W]`` (0-255) -> 0/1 targets of the crop, ``[B, channels, ...]``."""
        if tuple(bev.shape[-2:]) != self.raster_size:
            raise DataError(
                f"The dataset's BEV raster is {list(bev.shape[-2:])} but byol_bev expects "
                f"{list(self.raster_size)}: set the loss's raster.size to match."
            )
        t, left, h, w = self.crop
        crop = bev[:, self.channel_index, t : t + h, left : left + w]
        return (crop > 0).float()

    def forward(self, batch: dict[str, Tensor], outputs: dict[str, Any]) -> dict[str, Tensor]:
        chunk = batch.get("chunk")
        if chunk is None or "bev" not in chunk:
            raise DataError(
                "Loss byol_bev needs the dataset's BEV labels in chunk batches: set "
                "data.batching=chunks and data.source.bev=true."
            )
        info = outputs.get("temporal", {})
        if "sample" not in info:
            raise CompositionError(
                "Loss byol_bev reads the world model's state: use model/temporal=byol."
            )
        mask = info.get("loss_mask", chunk["mask"]).flatten()  # the world model's loss frames
        idx = torch.nonzero(mask).squeeze(1)
        sample = info["sample"].flatten(0, 1)[idx]
        hidden = info["hidden"].flatten(0, 1)[idx]
        target = self.labels(chunk["bev"].flatten(0, 1)[idx])
        logits = self.logits(sample, hidden)
        return {"bev_ce": F.binary_cross_entropy_with_logits(logits, target)}


class WaypointMSE(Loss):
    """L_policy = ‖ŵ − w‖², the squared waypoint error summed over x, y and averaged over the
    real waypoints (``waypoint_mask`` where the batch has it)."""

    def forward(self, batch: dict[str, Tensor], outputs: dict[str, Any]) -> dict[str, Tensor]:
        err = ((outputs["waypoints"] - batch["waypoints"]) ** 2).sum(-1)  # [B,H]
        mask = batch.get("waypoint_mask")
        if mask is None:
            return {"policy_mse": err.mean()}
        m = mask.to(err.dtype)
        return {"policy_mse": (err * m).sum() / m.sum().clamp_min(1.0)}
