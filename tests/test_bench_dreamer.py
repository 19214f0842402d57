"""bench/dreamer.py: drivelab's side of the Dreamer benchmark times real gradient steps."""

from __future__ import annotations

import pytest
import torch

from bench.dreamer import _ratio_interval, build, drivelab_params, drivelab_recipe, drivelab_steps

TINY = dict(deter=16, stoch=4, classes=4, hidden=16, units=16, layers=1, multiplier=4)


def test_timed_steps_train_every_part():
    parts = build(TINY, channels=6, bev=16, previous=2, batch=2, seq=6)
    enc, planner = parts[0], parts[1]
    before = {n: p.detach().clone() for n, p in planner.named_parameters()}
    enc_before = [p.detach().clone() for p in enc.parameters()]
    times = drivelab_steps(parts, 2)
    assert len(times["step"]) == 2 and all(t > 0 for t in times["step"])
    assert all(
        w + a <= s + 1e-9
        for w, a, s in zip(times["world_model"], times["actor_critic"], times["step"], strict=True)
    )
    moved = {
        n.split(".")[0] for n, p in planner.named_parameters() if not torch.equal(p, before[n])
    }
    assert {"rssm", "heads", "actor", "critic", "slow_critic"} <= moved
    assert any(not torch.equal(a, b) for a, b in zip(enc.parameters(), enc_before, strict=True))


def test_parameter_counts_use_sheeprls_part_names_and_add_up():
    parts = build(TINY, channels=6, bev=16, previous=2, batch=2, seq=6)
    params = drivelab_params(parts)
    assert set(params) == {
        "encoder", "rssm", "decoder", "reward", "continue", "world_model", "actor", "critic",
    }  # fmt: skip
    enc, planner = parts[0], parts[1]
    world = sum(p.numel() for m in (enc, planner.rssm, planner.heads) for p in m.parameters())
    assert params["world_model"] == world
    assert params["actor"] == sum(p.numel() for p in planner.actor.parameters())
    recipe = drivelab_recipe(planner)
    assert recipe["horizon"] == planner.imagination_horizon and recipe["fused_adam"]


def test_the_ratio_interval_is_over_rounds():
    out = _ratio_interval([[1.0, 1.0], [2.0, 2.0], [1.0, 1.0]], [[2.0], [2.0], [3.0]])
    assert out["ratio_rounds"] == [2.0, 1.0, 3.0] and out["ratio_mean"] == 2.0
    low, high = out["ratio_ci"]
    assert low < 2.0 < high and high - 2.0 == pytest.approx(2.0 - low)


@pytest.mark.slow
def test_side_by_side_with_sheeprl_reports_a_ratio():
    pytest.importorskip("sheeprl")
    from bench.dreamer import side_by_side

    out = side_by_side(steps=1, rounds=2, channels=6, sheeprl=True)
    assert out["ratio"] > 0 and len(out["sheeprl_steps"]) == 2 and len(out["drivelab_steps"]) == 2
    assert out["sheeprl_params"] == out["drivelab_params"]  # XS on both sides, checked
    assert len(out["ratio_rounds"]) == 2 and out["matmul_precision"] == "highest"
    assert out["sheeprl_sizes"]["horizon"] == out["drivelab_recipe"]["horizon"] == 15


def test_the_compiled_sheeprl_row_is_a_third_side_of_every_round(monkeypatch):
    """--sheeprl-compiled: sheeprl runs twice per round, the second time with its losses
    compiled (SHEEPRL_COMPILED beside the pinned precision), and gets its own ratio."""
    import bench.dreamer as bd
    import bench.dreamer_sheeprl as bs

    calls: list[list[str]] = []

    def peer(obs_shapes, actions, **kw):
        calls.append(list(kw["overrides"]))
        fast = set(bd.SHEEPRL_COMPILED) <= set(kw["overrides"])
        step = 1.0 if fast else 2.0
        return {"step_s": [step] * kw["steps"], "params": {"n": 1}, "sizes": {}, "recipe": {}}

    monkeypatch.setattr(bs, "sheeprl_grad_steps_per_s", peer)
    monkeypatch.setattr(bd, "build", lambda *args: (None,) * 5)
    monkeypatch.setattr(
        bd,
        "drivelab_steps",
        lambda parts, n: {k: [4.0] * n for k in ("step", "world_model", "actor_critic")},
    )
    monkeypatch.setattr(bd, "drivelab_params", lambda parts: {"n": 1})
    monkeypatch.setattr(bd, "drivelab_recipe", lambda planner: {})
    out = bd.side_by_side(steps=2, rounds=3, channels=6, sheeprl=True, compiled=True)
    precision = f"float32_matmul_precision={bd.MATMUL_PRECISION}"
    assert calls == [[precision], [precision, *bd.SHEEPRL_COMPILED]] * 3
    assert out["ratio"] == 0.5 and out["ratio_compiled"] == 0.25
    assert out["ratio_rounds_compiled"] == [0.25] * 3 and len(out["sheeprl_compiled_steps"]) == 6
    assert out["sheeprl_compiled_first_wall_s"] >= 0
    plain = bd.side_by_side(steps=1, rounds=1, channels=6, sheeprl=True)
    assert "ratio_compiled" not in plain and len(calls) == 7
