"""Network building blocks the plugins' encoders share: ResNet's BasicBlock and its stages.

He et al. 2016, "Deep Residual Learning for Image Recognition" (Sec. 3.3, Fig. 2 left, the
block of ResNet-18/34): two 3x3 convolutions with a shortcut, an identity where the shape is
kept and a 1x1 projection (option B) where the stride or the width changes. TEX-Drive's
perception encoder, Open X-AV's Latent TransFuser and BYOL-Drive's backbone build their
image paths from it. One definition, so their checkpoints and seeded weights stay alike.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn

from drivelab.errors import CompositionError

__all__ = ["NORMS", "BasicBlock", "make_norm", "resnet_stages"]

#: the normalisations :func:`make_norm` builds (``group`` keeps a frame's features
#: independent of its batch; ``batch`` is ResNet's own, for comparison)
NORMS = ("group", "batch")


def _group_count(channels: int, groups: int) -> int:
    """Largest divisor of ``channels`` that is <= ``groups`` (GroupNorm needs an exact split)."""
    return max(g for g in range(1, min(groups, channels) + 1) if channels % g == 0)


def make_norm(kind: str, channels: int, groups: int = 8) -> nn.Module:
    """The normalisation after a convolution: GroupNorm over at most ``groups`` groups, or
    BatchNorm2d (``kind`` one of :data:`NORMS`)."""
    if kind == "group":
        return nn.GroupNorm(_group_count(channels, groups), channels)
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    raise CompositionError(f"norm must be one of {NORMS}, got {kind!r}")


class BasicBlock(nn.Module):
    """ResNet's BasicBlock (He et al. 2016, Fig. 2 left): ``relu(norm2(conv2(relu(norm1(conv1
    x)))) + shortcut(x))``, 3x3 convolutions, ``conv1`` strided, a 1x1 projection shortcut
    (with its norm) when ``stride != 1`` or ``cin != cout``.

    The parameter names (``conv1``, ``norm1``, ``conv2``, ``norm2``, ``shortcut.0/1``) are
    part of every checkpoint that holds one; so is the construction order (conv1, conv2, then
    the projection), which fixes the weights a seed gives.
    """

    def __init__(self, cin: int, cout: int, stride: int = 1, norm: str = "group", groups: int = 8):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.norm1 = make_norm(norm, cout, groups)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.norm2 = make_norm(norm, cout, groups)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.shortcut = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), make_norm(norm, cout, groups)
            )

    def forward(self, x: Tensor) -> Tensor:
        out = self.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return self.relu(out + self.shortcut(x))


def resnet_stages(
    cin: int,
    widths: Sequence[int],
    blocks: Sequence[int],
    norm: str = "group",
    groups: int = 8,
) -> list[BasicBlock]:
    """ResNet's stages (He et al. 2016, Table 1): ``blocks[s]`` BasicBlocks of width
    ``widths[s]``; the first stage keeps the resolution, the first block of each later stage
    halves it. A flat list, so a caller's ``nn.Sequential`` indices stay one per block."""
    if len(widths) != len(blocks) or not widths:
        raise CompositionError(
            f"widths {list(widths)} and blocks {list(blocks)} need one entry per stage"
        )
    out: list[BasicBlock] = []
    for s, (width, count) in enumerate(zip(widths, blocks, strict=True)):
        for j in range(int(count)):
            out.append(BasicBlock(cin, int(width), 2 if (s > 0 and j == 0) else 1, norm, groups))
            cin = int(width)
    return out
