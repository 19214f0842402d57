"""Latent TransFuser encoder (Open X-AV Sec. 2.3, "Latent TransFuser (LTF)").

TransFuser fuses a LiDAR BEV branch with the camera image by transformer self-attention over
both modalities' tokens; LTF replaces the LiDAR input with a constant, so the BEV branch
becomes learnable queries that the fusion fills from the image. The fused BEV tokens are
the frame's tokens ``[B, g_b^2, d]`` (a square grid the auxiliary BEV heads decode).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from drivelab.contracts import Encoder
from drivelab.nn import NORMS, make_norm, resnet_stages


class LatentTransFuserEncoder(Encoder):
    """Image ResNet (He et al. 2016's BasicBlocks, :mod:`drivelab.nn`) -> ``image_grid^2``
    tokens; ``bev_grid^2`` learned BEV latents (the constant LiDAR input); ``fusion_layers``
    of joint self-attention over [image; BEV] (TransFuser's GPT fusion, torch's
    ``nn.TransformerEncoderLayer``) -> BEV tokens.

    The ego state is not fused here: LTF embeds its status inputs as separate context
    tokens in the planner (:mod:`drivelab_oxav.status`), so ``ego`` is only checked.
    GroupNorm, as TEX-Drive's encoder, keeps a frame's tokens independent of its batch.
    """

    def __init__(
        self,
        in_channels: int,
        ego_dim: int,
        out_dim: int = 64,
        widths: Sequence[int] = (16, 32, 64),
        blocks: Sequence[int] = (1, 1, 1),
        stem_stride: int = 2,
        image_grid: int = 4,
        bev_grid: int = 4,
        heads: int = 4,
        fusion_layers: int = 2,
        mlp_ratio: float = 2.0,
        dropout: float = 0.0,
        norm: str = "group",
        norm_groups: int = 8,
    ):
        super().__init__()
        widths, blocks = [int(w) for w in widths], [int(n) for n in blocks]
        if not widths or len(widths) != len(blocks) or min(widths + blocks) < 1:
            raise ValueError(
                f"widths {widths} and blocks {blocks} must be non-empty, positive "
                f"and of equal length (one width and block count per stage)"
            )
        if stem_stride not in (1, 2, 4):
            raise ValueError(f"stem_stride must be 1, 2 or 4, got {stem_stride}")
        if image_grid < 1 or bev_grid < 1:
            raise ValueError(f"image_grid and bev_grid must be >= 1, got {image_grid}, {bev_grid}")
        if out_dim % heads:
            raise ValueError(f"out_dim={out_dim} must be divisible by heads={heads}")
        if norm not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
        self.in_channels, self.ego_dim, self.out_dim = int(in_channels), int(ego_dim), out_dim
        self.bev_grid = int(bev_grid)
        self.num_tokens = self.bev_grid**2
        k = max(3, stem_stride + 1)
        layers: list[nn.Module] = [
            nn.Conv2d(in_channels, widths[0], k, stride=stem_stride, padding=k // 2, bias=False),
            make_norm(norm, widths[0], norm_groups),
            nn.ReLU(inplace=True),
        ]
        layers += resnet_stages(widths[0], widths, blocks, norm, norm_groups)
        layers.append(nn.AdaptiveAvgPool2d(image_grid))
        self.backbone = nn.Sequential(*layers)
        self.image_proj = nn.Linear(widths[-1], out_dim)
        self.image_pos = nn.Parameter(torch.randn(1, image_grid**2, out_dim) * 0.02)
        #: the learned latent that replaces the LiDAR BEV branch (LTF), with its own position
        self.bev_latent = nn.Parameter(torch.randn(1, self.num_tokens, out_dim) * 0.02)
        layer = nn.TransformerEncoderLayer(
            out_dim,
            heads,
            int(out_dim * mlp_ratio),
            dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.fusion = nn.TransformerEncoder(
            layer, max(1, int(fusion_layers)), enable_nested_tensor=False
        )
        self.norm_out = nn.LayerNorm(out_dim)

    def forward(self, image: Tensor, ego: Tensor) -> Tensor:
        if image.ndim != 4 or image.shape[1] != self.in_channels:
            raise ValueError(
                f"ltf encoder expects image [B, C={self.in_channels}, H, W], got "
                f"{list(image.shape)}"
            )
        if ego.shape[0] != image.shape[0]:
            raise ValueError(f"ltf encoder got {ego.shape[0]} ego rows for {image.shape[0]} images")
        fmap = self.backbone(image)  # [B, c, g_i, g_i]
        img = self.image_proj(fmap.flatten(2).transpose(1, 2)) + self.image_pos
        bev = self.bev_latent.expand(image.shape[0], -1, -1)
        fused = self.fusion(torch.cat([img, bev], dim=1))
        return self.norm_out(fused[:, img.shape[1] :])  # the BEV tokens [B, g_b^2, d]
