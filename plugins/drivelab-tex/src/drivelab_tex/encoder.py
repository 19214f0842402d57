"""TEX-Drive perception encoder (TEX-Drive Sec. 3.2, "Historical Feature Buffer").

An image encoder gives spatial tokens F_vis, a measurement encoder gives F_mea from the ego
state, and a cross-attention fusion turns both into the per-frame joint tokens F_t [B,N,d]
that the K1-frame buffer stores and KTP / TP / RNN read.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from drivelab.contracts import Encoder
from drivelab.nn import NORMS, make_norm, resnet_stages

FUSIONS = ("spatial", "queries")


class CrossAttention(nn.Module):
    """Pre-LN multi-head cross-attention block: x + MHA(LN(x), LN(ctx)), then x + MLP(LN(x))."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.heads = heads
        self.norm_q, self.norm_kv = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        hidden = max(1, int(round(dim * mlp_ratio)))
        self.mlp = nn.Sequential(
            nn.LayerNorm(dim), nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim)
        )

    def forward(self, x: Tensor, ctx: Tensor) -> Tensor:
        b, n, d = x.shape
        h = self.heads
        q = self.q(self.norm_q(x)).view(b, n, h, d // h).transpose(1, 2)
        k, v = self.kv(self.norm_kv(ctx)).view(b, ctx.shape[1], 2, h, d // h).permute(2, 0, 3, 1, 4)
        att = F.scaled_dot_product_attention(q, k, v)  # [B,h,n,d/h]
        x = x + self.out(att.transpose(1, 2).reshape(b, n, d))
        return x + self.mlp(x)


class PerceptionEncoder(Encoder):
    """F_vis (ResNet-18-style BasicBlocks) + F_mea (ego MLP) -> cross-attention -> F_t [B,N,d].

    Image path: stem (one conv of stride ``stem_stride`` and kernel ``max(3, stem_stride + 1)``,
    so every pixel reaches it), then one stage per entry of ``widths`` with ``blocks[s]``
    BasicBlocks (He et al. 2016; :func:`drivelab.nn.resnet_stages`: the first stage keeps the
    resolution, each later one halves it), adaptive average pooling to ``token_grid`` x
    ``token_grid``, a linear map to d and a learned position embedding: F_vis [B, g*g, d].
    Measurement path: MLP(ego) -> F_mea [B,1,d].

    Fusion (the paper only says "cross-attention fusion"; ``fusion`` chooses the direction):

    - ``spatial`` (default): the g*g spatial tokens are the queries; keys/values are the joint
      set [F_vis; F_mea], so how much each location reads the ego state is query-dependent
      (a single-key F_mea would get softmax weight 1 everywhere). F_t = [fused F_vis; F_mea],
      N = g*g + 1 (the measurement token is kept so later stages can read the ego state).
    - ``queries``: ``num_queries`` learned queries attend to [F_vis; F_mea]; N = num_queries.

    ``norm``: GroupNorm by default. BatchNorm's training statistics would come from the
    B*(K1+1) frames of a window batch (highly correlated, with zero-image padding frames at
    episode starts), while the closed-loop agent encodes one frame at a time with running
    statistics; GroupNorm makes a frame's tokens independent of the batch it is encoded in,
    so buffered features in the loop equal the ones seen in training. ``batch`` is offered
    for comparison.
    """

    def __init__(
        self,
        in_channels: int,
        ego_dim: int,
        out_dim: int = 64,
        widths: Sequence[int] = (16, 32, 64),
        blocks: Sequence[int] = (1, 1, 1),
        stem_stride: int = 4,
        token_grid: int = 4,
        fusion: str = "spatial",
        num_queries: int = 16,
        heads: int = 4,
        fusion_layers: int = 1,
        mlp_ratio: float = 2.0,
        ego_hidden: int = 64,
        norm: str = "group",
        norm_groups: int = 8,
    ):
        super().__init__()
        widths, blocks = [int(w) for w in widths], [int(n) for n in blocks]
        if not widths or len(widths) != len(blocks):
            raise ValueError(
                f"widths {widths} and blocks {blocks} must be non-empty lists of equal length "
                f"(one width and one BasicBlock count per stage)"
            )
        if min(widths) < 1 or min(blocks) < 1:
            raise ValueError(
                f"every stage needs width >= 1 and >= 1 block; got widths {widths}, blocks {blocks}"
            )
        if stem_stride not in (1, 2, 4):
            raise ValueError(f"stem_stride must be 1, 2 or 4, got {stem_stride}")
        if token_grid < 1:
            raise ValueError(f"token_grid must be >= 1, got {token_grid}")
        if out_dim % heads:
            raise ValueError(f"out_dim={out_dim} must be divisible by heads={heads}")
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {fusion!r}")
        if norm not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
        if fusion == "queries" and num_queries < 1:
            raise ValueError(f"fusion='queries' needs num_queries >= 1, got {num_queries}")
        self.in_channels, self.ego_dim, self.out_dim = int(in_channels), int(ego_dim), out_dim
        self.fusion = fusion
        g2 = token_grid * token_grid
        self.num_tokens = g2 + 1 if fusion == "spatial" else int(num_queries)

        k = max(3, stem_stride + 1)  # overlapping kernel: every pixel reaches the stem
        layers: list[nn.Module] = [
            nn.Conv2d(in_channels, widths[0], k, stride=stem_stride, padding=k // 2, bias=False),
            make_norm(norm, widths[0], norm_groups),
            nn.ReLU(inplace=True),
        ]
        layers += resnet_stages(widths[0], widths, blocks, norm, norm_groups)
        layers.append(nn.AdaptiveAvgPool2d(token_grid))
        self.backbone = nn.Sequential(*layers)
        self.vis_proj = nn.Linear(widths[-1], out_dim)
        self.pos = nn.Parameter(torch.randn(1, g2, out_dim) * 0.02)
        self.mea = nn.Sequential(
            nn.Linear(ego_dim, ego_hidden), nn.GELU(), nn.Linear(ego_hidden, out_dim)
        )
        self.queries = (
            nn.Parameter(torch.randn(1, num_queries, out_dim) * 0.02)
            if fusion == "queries"
            else None
        )
        self.fuse = nn.ModuleList(
            CrossAttention(out_dim, heads, mlp_ratio) for _ in range(max(1, fusion_layers))
        )
        self.norm_out = nn.LayerNorm(out_dim)

    def _check(self, image: Tensor, ego: Tensor) -> None:
        if image.ndim != 4 or image.shape[1] != self.in_channels:
            raise ValueError(
                f"PerceptionEncoder expects image [B, C={self.in_channels}, H, W], got "
                f"{list(image.shape)}: set encoder in_channels to the data's image_channels"
            )
        if ego.ndim != 2 or ego.shape[1] != self.ego_dim or ego.shape[0] != image.shape[0]:
            raise ValueError(
                f"PerceptionEncoder expects ego [B={image.shape[0]}, E={self.ego_dim}], got "
                f"{list(ego.shape)}: set encoder ego_dim to the data's ego_dim"
            )

    def forward(self, image: Tensor, ego: Tensor) -> Tensor:
        self._check(image, ego)
        fmap = self.backbone(image)  # [B, c, g, g]
        f_vis = self.vis_proj(fmap.flatten(2).transpose(1, 2)) + self.pos  # [B, g*g, d]
        f_mea = self.mea(ego).unsqueeze(1)  # [B, 1, d]
        ctx = torch.cat([f_vis, f_mea], dim=1)  # keys/values: [F_vis; F_mea]
        if self.queries is None:
            x = f_vis
            for block in self.fuse:
                x = block(x, ctx)
            x = torch.cat([x, f_mea], dim=1)  # F_t = [fused F_vis; F_mea]
        else:
            x = self.queries.expand(image.shape[0], -1, -1)
            for block in self.fuse:
                x = block(x, ctx)
        return self.norm_out(x)  # F_t [B, N, d]
