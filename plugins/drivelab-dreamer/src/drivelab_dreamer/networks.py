"""DreamerV3's building blocks (Hafner et al. 2023, Appendix B): LayerNorm + SiLU dense layers,
a LayerNorm GRU cell, and the strided-convolution BEV encoder and its transposed decoder
(Think2Drive Table 7: 4x4 kernels, stride 2, down to a 4x4 map; channels ``multiplier`` x
1, 2, 4, ...).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def dense(inputs: int, units: int, layers: int) -> nn.Sequential:
    """``layers`` x (Linear, LayerNorm, SiLU); no output layer."""
    mods: list[nn.Module] = []
    for _ in range(int(layers)):
        mods += [nn.Linear(inputs, units, bias=False), nn.LayerNorm(units), nn.SiLU()]
        inputs = units
    return nn.Sequential(*mods)


def head(inputs: int, units: int, layers: int, outputs: int, zero: bool = False) -> nn.Sequential:
    """A dense stack and its output layer; ``zero`` initialises the output to 0 (DreamerV3's
    reward and critic heads, so early predictions are 0 rather than noise)."""
    out = nn.Linear(units if layers else inputs, outputs)
    if zero:
        nn.init.zeros_(out.weight)
        nn.init.zeros_(out.bias)
    return nn.Sequential(dense(inputs, units, layers), out)


class LayerNormGRUCell(nn.Module):
    """DreamerV3's GRU: one linear map of [x, h] to the reset, candidate and update gates,
    LayerNorm over them, the update gate biased by -1 (keep the state early in training)."""

    def __init__(self, inputs: int, hidden: int):
        super().__init__()
        self.hidden = int(hidden)
        self.linear = nn.Linear(inputs + hidden, 3 * hidden, bias=False)
        self.norm = nn.LayerNorm(3 * hidden)

    def forward(self, x: Tensor, h: Tensor) -> Tensor:
        parts = self.norm(self.linear(torch.cat([x, h], -1)))
        reset, cand, update = parts.split(self.hidden, -1)
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1.0)
        return update * cand + (1.0 - update) * h


class ChannelNorm(nn.Module):
    """LayerNorm over the channels of every pixel (DreamerV3's conv normalisation)."""

    def __init__(self, channels: int):
        super().__init__()
        self.norm = nn.LayerNorm(channels)

    def forward(self, x: Tensor) -> Tensor:
        return self.norm(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


def conv_stages(size: int) -> int:
    """Stride-2 stages from ``size`` down to 4 pixels (size must be 4 * 2^k)."""
    k = math.log2(int(size) / 4)
    if int(size) < 8 or k != int(k):
        raise ValueError(f"BEV size {size} must be 4 * 2^k (8, 16, 32, 64, 128) for the CNN")
    return int(k)


class BEVEncoder(nn.Module):
    """``[N, C, S, S]`` masks in [0, 1] -> ``[N, out_dim]`` (flattened 4x4 map)."""

    def __init__(self, channels: int, size: int, multiplier: int):
        super().__init__()
        stages = conv_stages(size)
        mods: list[nn.Module] = []
        c = int(channels)
        for k in range(stages):
            width = int(multiplier) * 2**k
            mods += [nn.Conv2d(c, width, 4, 2, 1, bias=False), ChannelNorm(width), nn.SiLU()]
            c = width
        self.net = nn.Sequential(*mods)
        self.out_dim = c * 16
        self.top = c

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x).flatten(1)


class BEVDecoder(nn.Module):
    """``[N, feat]`` -> ``[N, C, S, S]`` mask logits: the encoder inverted."""

    def __init__(self, feat: int, channels: int, size: int, multiplier: int):
        super().__init__()
        stages = conv_stages(size)
        self.top = int(multiplier) * 2 ** (stages - 1)
        self.inp = nn.Linear(feat, self.top * 16)
        mods: list[nn.Module] = []
        c = self.top
        for k in reversed(range(stages)):
            last = k == 0
            width = int(channels) if last else int(multiplier) * 2 ** (k - 1)
            mods.append(nn.ConvTranspose2d(c, width, 4, 2, 1, bias=last))
            if not last:
                mods += [ChannelNorm(width), nn.SiLU()]
            c = width
        self.net = nn.Sequential(*mods)

    def forward(self, feat: Tensor) -> Tensor:
        return self.net(self.inp(feat).reshape(-1, self.top, 4, 4))


def bce_sum(logits: Tensor, target: Tensor) -> Tensor:
    """-ln p(x | z, h) of independent Bernoulli masks, summed over ``[C, H, W]`` -> ``[N]``."""
    return F.binary_cross_entropy_with_logits(logits, target, reduction="none").flatten(1).sum(-1)
