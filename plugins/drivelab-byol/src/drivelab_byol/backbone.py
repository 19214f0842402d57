"""A ResNet-18-style image backbone (He et al. 2016: BasicBlocks, a stride-2 stem) from
drivelab's shared block (:mod:`drivelab.nn`), since torchvision does not import beside torch
2.13 here.

BYOL-Drive uses ResNet-18 (Sec. 4.1.1, Table 2). Choices: GroupNorm instead of BatchNorm,
so a frame's features do not depend on its batch (the paper trains at batch 8, the closed
loop runs batch 1 or a lockstep batch, and the EMA target averages parameters only, whose
BN running statistics would lag); the stem's stride and the number of stages are YAML
arguments, because a 64-pixel camera frame after ResNet-18's 32x reduction is 2 x 2 cells,
too coarse to lift into a BEV grid. ``blocks=[2,2,2,2]``, ``widths=[64,128,256,512]``,
``stem_stride=4`` is ResNet-18 itself.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from torch import Tensor, nn

from drivelab.nn import make_norm, resnet_stages

#: the block parameter names of checkpoints written before the block moved to drivelab.nn
#: (``layers.<i>.n1`` ...) -> the shared block's (``layers.<i>.norm1`` ...)
_OLD_BLOCK_KEY = re.compile(r"^(layers\.\d+\.)(n1|n2|skip)\.")
_NEW_BLOCK_NAME = {"n1": "norm1", "n2": "norm2", "skip": "shortcut"}


def _norm(channels: int) -> nn.Module:
    return make_norm("group", channels, 8)


def _rename_old_block_keys(
    module: nn.Module, state_dict: dict[str, Any], prefix: str, *args: Any
) -> None:
    """Load-state-dict pre-hook: a checkpoint written with the old names loads unchanged."""
    for key in [k for k in state_dict if k.startswith(prefix)]:
        match = _OLD_BLOCK_KEY.match(key[len(prefix) :])
        if match:
            head, old = match.groups()
            rest = key[len(prefix) + match.end() :]
            state_dict[f"{prefix}{head}{_NEW_BLOCK_NAME[old]}.{rest}"] = state_dict.pop(key)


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
        stages = resnet_stages(int(widths[0]), widths, blocks, "group", 8)
        self.layers = nn.Sequential(*stages)
        self.out_channels = stages[-1].conv2.out_channels if stages else int(widths[0])
        self.reduction = stem_stride * 2 ** (len(widths) - 1)
        self.register_load_state_dict_pre_hook(_rename_old_block_keys)

    def forward(self, x: Tensor) -> Tensor:
        return self.layers(self.stem(x))
