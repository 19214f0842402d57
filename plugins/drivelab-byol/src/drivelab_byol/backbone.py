"""A ResNet-18-style image backbone (He et al. 2016: BasicBlocks, a stride-2 stem) written
with torch.nn, since torchvision does not import beside torch 2.13 here.

BYOL-Drive uses ResNet-18 (Sec. 4.1.1, Table 2). Choices: GroupNorm instead of BatchNorm,
so a frame's features do not depend on its batch (the paper trains at batch 8, the closed
loop runs batch 1 or a lockstep batch, and the EMA target averages parameters only, whose
BN running statistics would lag); the stem's stride and the number of stages are YAML
arguments, because a 64-pixel camera frame after ResNet-18's 32x reduction is 2 x 2 cells,
too coarse to lift into a BEV grid. ``blocks=[2,2,2,2]``, ``widths=[64,128,256,512]``,
``stem_stride=4`` is ResNet-18 itself.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn


def _norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, channels), channels)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection (1x1 projection when the shape changes)."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.n1 = _norm(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.n2 = _norm(cout)
        self.act = nn.ReLU(inplace=True)
        self.skip: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.skip = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _norm(cout))

    def forward(self, x: Tensor) -> Tensor:
        y = self.act(self.n1(self.conv1(x)))
        return self.act(self.n2(self.conv2(y)) + self.skip(x))


class ResNetBackbone(nn.Module):
    """``[B,3,H,W] -> [B, widths[-1], H / (stem_stride * 2^(stages-1)), ...]``."""

    def __init__(
        self,
        in_channels: int = 3,
        widths: Sequence[int] = (32, 64),
        blocks: Sequence[int] = (1, 1),
        stem_stride: int = 4,
    ):
        super().__init__()
        if len(widths) != len(blocks) or not widths:
            raise ValueError(
                f"widths {list(widths)} and blocks {list(blocks)} need one entry per stage"
            )
        if stem_stride not in (1, 2, 4):
            raise ValueError(f"stem_stride must be 1, 2 or 4, got {stem_stride}")
        stem: list[nn.Module] = [
            nn.Conv2d(in_channels, widths[0], 3, 2 if stem_stride > 1 else 1, 1, bias=False),
            _norm(widths[0]),
            nn.ReLU(inplace=True),
        ]
        if stem_stride == 4:  # ResNet's max-pool step, as a strided convolution
            stem += [nn.Conv2d(widths[0], widths[0], 3, 2, 1, bias=False), _norm(widths[0])]
            stem.append(nn.ReLU(inplace=True))
        self.stem = nn.Sequential(*stem)
        layers: list[nn.Module] = []
        cin = widths[0]
        for i, (w, n) in enumerate(zip(widths, blocks, strict=True)):
            for j in range(int(n)):
                layers.append(BasicBlock(cin, int(w), 2 if (i > 0 and j == 0) else 1))
                cin = int(w)
        self.layers = nn.Sequential(*layers)
        self.out_channels = cin
        self.reduction = stem_stride * 2 ** (len(widths) - 1)

    def forward(self, x: Tensor) -> Tensor:
        return self.layers(self.stem(x))
