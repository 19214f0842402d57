"""drivelab.nn: the one ResNet BasicBlock (He et al. 2016) of TEX-Drive, Open X-AV and
BYOL-Drive, and proof that moving the three copies there changed no model.

The fingerprints below were computed at commit 7bdc07e, where tex, oxav and byol each
built their own BasicBlock: a seeded encoder must still give the same state_dict keys
(byol: the same keys under the old block names, which its backbone still loads), the same
weights (construction order) and the same outputs.
"""

from __future__ import annotations

import hashlib
import re

import pytest
import torch
from drivelab_byol.backbone import ResNetBackbone
from drivelab_oxav.encoder import LatentTransFuserEncoder
from torch import nn

from drivelab.errors import CompositionError
from drivelab.nn import BasicBlock, make_norm, resnet_stages
from drivelab_tex.encoder import PerceptionEncoder

TEX = dict(in_channels=3, ego_dim=5, out_dim=16, heads=2)
CASES = {
    "tex_default": lambda: PerceptionEncoder(**TEX),
    "tex_batch": lambda: PerceptionEncoder(
        **TEX, norm="batch", widths=[8, 12], blocks=[2, 1], stem_stride=2
    ),
    "oxav": lambda: LatentTransFuserEncoder(**TEX, widths=[8, 16, 24], blocks=[1, 2, 1]),
    "byol_s4": lambda: ResNetBackbone(3, widths=[24, 48], blocks=[1, 1], stem_stride=4),
    "byol_s2": lambda: ResNetBackbone(3, widths=[8, 16, 32], blocks=[2, 1, 1], stem_stride=2),
}
#: case -> (sha256[:16] of the state_dict keys, weight checksum, output samples, output
#: checksum), at commit 7bdc07e
OLD = {
    "tex_default": (
        "d30bcafa6dbb3cff",
        14516.546149,
        [0.426591, -0.12631, 0.196032, -0.229179, 0.471932, -0.00219, -0.445063, -0.770818],
        -1.66626,
    ),
    "tex_batch": (
        "ffcf87d19ce5195d",
        12531.909085,
        [0.317695, -0.946495, 0.330114, 1.735345, 0.202534, -0.804656, 0.152033, 1.545519],
        1.03715,
    ),
    "oxav": (
        "2a2c0dfe4bd72f6a",
        12294.167674,
        [0.355502, 0.429553, 0.657401, 0.632999, 0.318163, 0.355689, 0.698013, 0.422583],
        -0.49046,
    ),
    "byol_s4": (
        "d7e74dd6bb0159d7",
        4666.63984,
        [0.0, 0.311798, 0.0, 0.0, 0.0, 0.0, 0.830774, 0.161068],
        1296.42389,
    ),
    "byol_s2": (
        "e39aa747f489e036",
        6507.533163,
        [0.0, 0.393248, 0.0, 0.664023, 0.053294, 2.049623, 0.0, 1.37986],
        895.54554,
    ),
}
#: byol's block names before the shared block (``layers.<i>.n1`` ...)
BYOL_OLD_NAMES = {"norm1": "n1", "norm2": "n2", "shortcut": "skip"}


def byol_old_key(key: str) -> str:
    return re.sub(
        r"^(layers\.\d+\.)(norm1|norm2|shortcut)\.",
        lambda m: m.group(1) + BYOL_OLD_NAMES[m.group(2)] + ".",
        key,
    )


def checksum(t: torch.Tensor) -> float:
    """Position-weighted sum: changes when values move between places, not only when they change."""
    t = t.detach().double().flatten()
    return float((t * torch.linspace(1.0, 2.0, t.numel(), dtype=torch.float64)).sum())


def inputs(case: str) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(1)
    image, ego = torch.rand(2, 3, 32, 32, generator=g), torch.randn(2, 5, generator=g)
    return (image,) if case.startswith("byol") else (image, ego)


def seeded(case: str) -> nn.Module:
    torch.manual_seed(0)
    return CASES[case]().eval()


@pytest.mark.parametrize("case", sorted(CASES))
def test_seeded_encoders_equal_the_old_commit(case: str) -> None:
    keys_sha, weights, samples, out_sum = OLD[case]
    model = seeded(case)
    state = model.state_dict()
    keys = [byol_old_key(k) for k in state] if case.startswith("byol") else list(state)
    assert hashlib.sha256("\n".join(keys).encode()).hexdigest()[:16] == keys_sha
    got = sum(checksum(v) * (i + 1) for i, v in enumerate(state.values()) if v.numel())
    assert got == pytest.approx(weights, rel=1e-9, abs=1e-5)  # same init order, same weights
    with torch.no_grad():
        out = model(*inputs(case))
    step = max(1, out.numel() // 8)
    torch.testing.assert_close(out.flatten()[::step][:8], torch.tensor(samples), atol=2e-5, rtol=0)
    assert checksum(out) == pytest.approx(out_sum, abs=1e-3)


def test_a_byol_checkpoint_with_the_old_block_names_loads(tmp_path) -> None:
    model = seeded("byol_s2")
    old = {byol_old_key(k): v for k, v in model.state_dict().items()}
    assert any(".n1." in k for k in old) and any(".skip." in k for k in old)
    torch.save({"state_dict": {f"encoder.backbone.{k}": v for k, v in old.items()}}, tmp_path / "c")
    state = torch.load(tmp_path / "c", weights_only=True)["state_dict"]
    wrapper = nn.Module()
    wrapper.encoder = nn.Module()
    torch.manual_seed(1)
    wrapper.encoder.backbone = CASES["byol_s2"]().eval()
    wrapper.load_state_dict(state)  # strict: every old key found its new name
    image = inputs("byol_s2")[0]
    with torch.no_grad():
        torch.testing.assert_close(wrapper.encoder.backbone(image), model(image), atol=0, rtol=0)


def test_basic_block_parameters_and_shortcut() -> None:
    same = BasicBlock(8, 8)
    assert isinstance(same.shortcut, nn.Identity)
    assert list(same.state_dict()) == [
        "conv1.weight",
        "norm1.weight",
        "norm1.bias",
        "conv2.weight",
        "norm2.weight",
        "norm2.bias",
    ]
    down = BasicBlock(8, 16, stride=2, norm="batch")
    assert isinstance(down.shortcut, nn.Sequential) and down.conv1.stride == (2, 2)
    assert isinstance(down.norm1, nn.BatchNorm2d)
    assert down(torch.randn(2, 8, 8, 8)).shape == (2, 16, 4, 4)


def test_stages_keep_then_halve_the_resolution() -> None:
    stages = resnet_stages(4, [8, 16, 32], [2, 1, 1])
    assert [b.conv1.stride[0] for b in stages] == [1, 1, 2, 2]
    assert [b.conv2.out_channels for b in stages] == [8, 8, 16, 32]
    with pytest.raises(CompositionError, match="one entry per stage"):
        resnet_stages(4, [8, 16], [1])


def test_group_norm_splits_channels_exactly() -> None:
    assert make_norm("group", 12, 8).num_groups == 6  # largest divisor of 12 that is <= 8
    assert make_norm("group", 4, 8).num_groups == 4
    with pytest.raises(CompositionError, match="norm must be one of"):
        make_norm("layer", 8)
