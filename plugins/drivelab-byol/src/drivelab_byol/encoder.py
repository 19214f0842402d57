"""E_θ: a front-camera frame -> the spatial probabilistic state (BYOL-Drive Sec. 4.1.1, Fig. 4).

Image -> ResNet-style features z (:mod:`.backbone`) -> depth-distribution lift to a BEV grid
(:mod:`.lift`) -> BEV convolutions -> z_t ``[C_z, H, W]`` -> μ_θ(z_t), σ_θ(z_t): one diagonal
Gaussian per cell and state channel. Tokens: the ``H*W`` cells, each ``[μ (C_s), σ (C_s)]``
(``out_dim = 2 C_s``); the world model (:mod:`.world_model`) samples s_t = μ + σ ⊙ ε from
them. σ = softplus(·) + ``min_std``: positive, and a floor keeps W2's σ term well defined.
The paper's state is one channel per cell (μ, σ ∈ R^{1×H×W}); ``state_channels`` is a YAML
argument (the small scale uses 4: a 16 x 16 grid of one channel is a 256-number state).
The frame's ego vector is not read: BYOL-Drive takes no ego speed (its causal-confusion
argument, Sec. 5.2); the planner gets what ``data.spec.ego_inputs`` lets through.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from drivelab.contracts import Encoder
from drivelab.errors import CompositionError

from .backbone import ResNetBackbone
from .lift import LiftSplat

#: the camera settings the lift reads (drivelab.sim.camera.FrontCamera's arguments)
CAMERA_KEYS = ("fov", "pitch", "mount_height", "mount_x")
#: FrontCamera's defaults (drivelab.sim.camera)
DEFAULT_CAMERA = {"fov": 90.0, "pitch": 5.0, "mount_height": 1.5, "mount_x": 0.0}


class SpatialStateEncoder(Encoder):
    """E_θ (module docstring). ``camera``: the front camera's fov, pitch, mount_height,
    mount_x (the dataset's sensor settings); ``grid``/``resolution``/``ahead``: the BEV
    state's cells (default 16 x 16 cells of 2 m, 32 m ahead, +-16 m)."""

    def __init__(
        self,
        in_channels: int = 3,
        ego_dim: int = 5,
        image_size: int | Sequence[int] = 64,
        camera: Mapping[str, Any] | None = None,
        widths: Sequence[int] = (32, 64),
        blocks: Sequence[int] = (1, 1),
        stem_stride: int = 4,
        lift_channels: int = 32,
        depth: Sequence[float] = (2.0, 50.0, 24),
        grid: Sequence[int] = (16, 16),
        resolution: float = 2.0,
        ahead: float = 32.0,
        bev_channels: int = 32,
        state_channels: int = 4,
        min_std: float = 1e-3,
    ):
        super().__init__()
        size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        self.in_channels, self.ego_dim = int(in_channels), int(ego_dim)
        self.state_channels = int(state_channels)
        self.grid = (int(grid[0]), int(grid[1]))
        self.out_dim = 2 * self.state_channels
        self.num_tokens = self.grid[0] * self.grid[1]
        self.min_std = float(min_std)
        if self.state_channels < 1 or self.min_std <= 0:
            raise ValueError("state_channels must be >= 1 and min_std > 0")
        self.backbone = ResNetBackbone(in_channels, widths, blocks, stem_stride)
        red = self.backbone.reduction
        if size[0] % red or size[1] % red:
            raise ValueError(
                f"image_size {list(size)} is not a multiple of the backbone's reduction {red} "
                f"(stem_stride x 2^(stages - 1)): change image_size, stem_stride or widths."
            )
        given = {k: float(v) for k, v in dict(camera or {}).items() if k in CAMERA_KEYS}
        self.camera = {**DEFAULT_CAMERA, **given}
        self.lift = LiftSplat(
            self.backbone.out_channels,
            lift_channels,
            size,
            (size[0] // red, size[1] // red),
            self.camera,
            depth,
            self.grid,
            resolution,
            ahead,
        )
        self.bev = nn.Sequential(
            nn.Conv2d(lift_channels, bev_channels, 3, padding=1),
            nn.GroupNorm(min(8, bev_channels), bev_channels),
            nn.GELU(),
            nn.Conv2d(bev_channels, bev_channels, 3, padding=1),
            nn.GELU(),
        )
        self.mean = nn.Conv2d(bev_channels, self.state_channels, 1)
        self.std = nn.Conv2d(bev_channels, self.state_channels, 1)

    def check_spec(self, spec: Any) -> None:
        """The lift's geometry is the front camera's: the data must come from that camera,
        with the settings the lift assumes (where the dataset's manifest records them)."""
        sensor = getattr(spec, "sensor", "topdown")
        if sensor != "front":
            raise CompositionError(
                f"Encoder 'byol' lifts a front-camera image into a BEV grid, but data.spec."
                f"sensor={sensor!r}: set data.spec.sensor=front (experiment/byol/base does) "
                f"and train on a dataset collected with collect.sensors=[topdown,front]."
            )
        settings = getattr(spec, "sensor_settings", None) or {}
        bad = [
            f"{key}: data {settings[key]} vs encoder {self.camera[key]}"
            for key in CAMERA_KEYS
            if key in settings
            and key in self.camera
            and abs(float(settings[key]) - float(self.camera[key])) > 1e-6
        ]
        if bad:
            raise CompositionError(
                "The byol encoder's camera differs from the dataset's front camera ("
                + "; ".join(bad)
                + "): set model.encoder.camera to the dataset's collect.front settings."
            )

    def distribution(self, image: Tensor) -> tuple[Tensor, Tensor]:
        """``image [B,3,H,W]`` -> μ_t, σ_t, each ``[B, C_s, H_b, W_b]``."""
        z = self.bev(self.lift(self.backbone(image)))
        return self.mean(z), F.softplus(self.std(z)) + self.min_std

    def forward(self, image: Tensor, ego: Tensor) -> Tensor:
        mean, std = self.distribution(image)
        return tokens_of(mean, std)


def tokens_of(mean: Tensor, std: Tensor) -> Tensor:
    """μ, σ ``[B,C,H,W]`` -> tokens ``[B, H*W, 2C]`` (cell-major, μ then σ)."""
    return torch.cat([mean, std], dim=1).flatten(2).transpose(1, 2)


def split_tokens(tokens: Tensor, grid: Sequence[int]) -> tuple[Tensor, Tensor]:
    """Inverse of :func:`tokens_of`: ``[..., H*W, 2C]`` -> μ, σ ``[..., C, H, W]``."""
    c = tokens.shape[-1] // 2
    maps = tokens.transpose(-1, -2).unflatten(-1, (int(grid[0]), int(grid[1])))
    return maps[..., :c, :, :], maps[..., c:, :, :]
