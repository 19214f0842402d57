"""TEX-Drive perception encoder: F_t = fusion(F_vis, F_mea) tokens, widths and their errors."""

from __future__ import annotations

import pytest
import torch

from drivelab.config import compose
from drivelab.contracts import DataSpec
from drivelab.model import build_model
from drivelab.nn import BasicBlock
from drivelab_tex.encoder import PerceptionEncoder


def frames(b: int = 4, size: int = 32, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, size, size, generator=g), torch.randn(b, 5, generator=g)


@pytest.mark.parametrize("size", [32, 64])
@pytest.mark.parametrize(
    ("kw", "tokens"),
    [
        ({}, 17),
        ({"token_grid": 2}, 5),
        ({"fusion": "queries", "num_queries": 6}, 6),
        ({"stem_stride": 2, "widths": [8, 16], "blocks": [2, 1]}, 17),
    ],
)
def test_declared_tokens_and_width(size, kw, tokens):
    torch.manual_seed(0)
    enc = PerceptionEncoder(3, 5, out_dim=24, heads=4, **kw).eval()
    image, ego = frames(size=size)
    with torch.no_grad():
        out = enc(image, ego)
    assert (enc.num_tokens, enc.out_dim, enc.in_channels, enc.ego_dim) == (tokens, 24, 3, 5)
    assert out.shape == (4, tokens, 24) and torch.isfinite(out).all()


def test_resnet_basic_blocks():
    enc = PerceptionEncoder(3, 5, widths=[8, 16, 32], blocks=[2, 1, 1])
    blocks = [m for m in enc.backbone if isinstance(m, BasicBlock)]
    assert len(blocks) == 4
    assert [b.conv1.stride[0] for b in blocks] == [1, 1, 2, 2]  # first stage keeps resolution
    assert isinstance(blocks[0].shortcut, torch.nn.Identity)  # identity shortcut at same width
    assert isinstance(blocks[2].shortcut, torch.nn.Sequential)  # 1x1 projection when it changes


def test_deterministic_in_eval_and_batch_independent():
    torch.manual_seed(0)
    enc = PerceptionEncoder(3, 5, out_dim=16, heads=2).eval()
    image, ego = frames()
    with torch.no_grad():
        a, b = enc(image, ego), enc(image, ego)
        alone = enc(image[1:2], ego[1:2])
    assert torch.equal(a, b)
    # GroupNorm: a frame encodes the same alone (closed loop) as inside a batch (training)
    torch.testing.assert_close(alone[0], a[1], atol=1e-5, rtol=0)
    enc.train()
    with torch.no_grad():
        torch.testing.assert_close(
            enc(image[1:2], ego[1:2])[0], enc(image, ego)[1], atol=1e-5, rtol=0
        )


def test_cross_attention_fuses_ego_into_the_spatial_tokens():
    torch.manual_seed(0)
    for fusion in ("spatial", "queries"):
        enc = PerceptionEncoder(3, 5, out_dim=16, heads=2, fusion=fusion).eval()
        image, ego = frames(b=2)
        with torch.no_grad():
            out = enc(image, ego)
            ego_changed = enc(image, ego + 1.0)
            image_changed = enc(image.flip(-1), ego)
        g2 = enc.num_tokens - 1 if fusion == "spatial" else enc.num_tokens
        assert (ego_changed[:, :g2] - out[:, :g2]).abs().max() > 1e-3
        assert (image_changed[:, :g2] - out[:, :g2]).abs().max() > 1e-3


def test_gradients_reach_the_backbone():
    enc = PerceptionEncoder(3, 5, out_dim=16, heads=2)
    image, ego = frames()
    enc(image, ego).square().mean().backward()
    assert enc.backbone[0].weight.grad.abs().sum() > 0
    assert enc.mea[0].weight.grad.abs().sum() > 0


def test_width_errors_are_clear():
    enc = PerceptionEncoder(3, 5, out_dim=16, heads=2)
    image, ego = frames()
    with pytest.raises(ValueError, match=r"image \[B, C=3, H, W\], got \[4, 1, 32, 32\]"):
        enc(image[:, :1], ego)
    with pytest.raises(ValueError, match=r"ego \[B=4, E=5\], got \[4, 7\].*ego_dim"):
        enc(image, torch.zeros(4, 7))
    with pytest.raises(ValueError, match="out_dim=18 must be divisible by heads=4"):
        PerceptionEncoder(3, 5, out_dim=18, heads=4)
    with pytest.raises(ValueError, match="equal length"):
        PerceptionEncoder(3, 5, widths=[8, 16], blocks=[1])
    with pytest.raises(ValueError, match="stem_stride"):
        PerceptionEncoder(3, 5, stem_stride=3)


def test_hydra_options_of_the_plugin_compose():
    for temporal in ("ktp", "tp", "rnn"):
        cfg = compose(
            ["scale=smoke", "data=synthetic", "model/encoder=tex", f"model/temporal={temporal}"]
        )
        s = cfg.data.spec
        spec = DataSpec(
            image_channels=s.image_channels,
            image_size=(s.image_size,) * 2,
            ego_dim=s.ego_dim,
            goal_dim=s.goal_dim,
            horizon=s.horizon,
            history=s.history,
            stride=s.stride,
        )
        model, _ = build_model(cfg.model, spec)
        assert model.encoder.plugin_name == "tex" and model.temporal.plugin_name == temporal
        assert model.encoder.out_dim == cfg.model.width
