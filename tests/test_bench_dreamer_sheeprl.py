"""bench/dreamer_sheeprl.py: sheeprl's DreamerV3 gradient steps run through sheeprl's own
config, builder and ``train``, at the sizes the overrides ask for, and actually train the world
model, the actor and the critic. Speed itself is never asserted."""

from __future__ import annotations

import sys

import pytest

from conftest import REPO

if str(REPO) not in sys.path:  # `bench` is a top-level folder of the checkout
    sys.path.insert(0, str(REPO))

from bench import dreamer_sheeprl  # noqa: E402
from drivelab.errors import CompositionError  # noqa: E402

#: a tiny DreamerV3: 16x16 BEV (2 CNN stages), 16-unit layers, 4x4 latents, 3-step imagination
TINY = [
    "algo.horizon=3",
    "algo.dense_units=16",
    "algo.world_model.recurrent_model.recurrent_state_size=16",
    "algo.world_model.encoder.cnn_channels_multiplier=4",
    "algo.world_model.stochastic_size=4",
    "algo.world_model.discrete_size=4",
    "algo.world_model.transition_model.hidden_size=16",
    "algo.world_model.representation_model.hidden_size=16",
]


def test_observation_keys_split_into_cnn_and_mlp_and_bad_shapes_are_refused():
    assert dreamer_sheeprl.split_keys({"bev": (3, 64, 64), "state": (7,)}) == (["bev"], ["state"])
    for bad in (
        {"bev": (3, 48, 48)},  # not a power of two
        {"bev": (3, 32, 64)},  # not square
        {"a": (1, 32, 32), "b": (1, 64, 64)},  # two image sizes
        {"x": (2, 3)},  # neither an image nor a vector
        {},
    ):
        with pytest.raises(CompositionError):
            dreamer_sheeprl.split_keys(bad)


@pytest.mark.slow
def test_two_tiny_gradient_steps_train_every_model_at_the_asked_sizes():
    pytest.importorskip("sheeprl", reason='the bench extra: pip install -e ".[bench]"')
    res = dreamer_sheeprl.sheeprl_grad_steps_per_s(
        {"bev": (2, 16, 16), "state": (4,)},
        5,
        size="XS",
        batch_size=2,
        seq_len=4,
        steps=2,
        warmup=0,
        overrides=TINY,
    )
    assert res["library"] == "sheeprl" and res["version"]
    assert res["cnn_keys"] == ["bev"] and res["mlp_keys"] == ["state"]
    assert res["steps"] == len(res["step_s"]) == 2 and res["warmup_s"] == []
    assert res["sec_per_step_median"] > 0
    assert res["steps_per_s"] == pytest.approx(1 / res["sec_per_step_median"])
    assert 0 < res["world_model_s_median"] + res["actor_critic_s_median"] <= max(res["step_s"])
    # the sizes are read back from sheeprl's composed config: the overrides, XS's mlp_layers
    assert res["sizes"] == {
        "recurrent_state_size": 16,
        "recurrent_dense_units": 16,
        "stochastic_size": 4,
        "discrete_size": 4,
        "transition_hidden_size": 16,
        "representation_hidden_size": 16,
        "dense_units": 16,
        "mlp_layers": 1,
        "cnn_channels_multiplier": 4,
        "cnn_stages": 2,
        "reward_bins": 255,
        "critic_bins": 255,
        "horizon": 3,
        "batch_size": 2,
        "seq_len": 4,
    }
    assert res["recipe"]["slow_critic_tau"] == 0.02
    p = res["params"]
    assert p["world_model"] == sum(
        p[k] for k in ("encoder", "rssm", "decoder", "reward", "continue")
    )
    # every model's weights moved: the steps trained the world model, the actor and the critic
    assert set(res["updated"]) == {"world_model", "actor", "critic"}
    assert all(v > 0 for v in res["updated"].values()), res["updated"]


@pytest.mark.slow
def test_xs_config_has_sheeprls_xs_sizes():
    pytest.importorskip("sheeprl", reason='the bench extra: pip install -e ".[bench]"')
    cfg = dreamer_sheeprl.compose_config({"bev": (6, 64, 64), "state": (10,)}, size="XS")
    sizes = dreamer_sheeprl.sizes_of(cfg)
    assert sizes["recurrent_state_size"] == 256 and sizes["dense_units"] == 256
    assert (sizes["stochastic_size"], sizes["discrete_size"]) == (32, 32)
    assert sizes["mlp_layers"] == 1 and sizes["cnn_channels_multiplier"] == 24
    assert sizes["cnn_stages"] == 4  # 64 -> 4x4
    assert (sizes["horizon"], sizes["batch_size"], sizes["seq_len"]) == (15, 16, 64)
    small = dreamer_sheeprl.sizes_of(dreamer_sheeprl.compose_config({"s": (3,)}, size="S"))
    assert (small["recurrent_state_size"], small["dense_units"], small["mlp_layers"]) == (
        512,
        512,
        2,
    )
