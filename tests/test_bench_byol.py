"""bench/byol.py (``python -m bench.byol``): both sections run end to end on a tiny setting;
every number is positive and finite and the ratios agree with the medians they come from.
Speed itself is never asserted."""

from __future__ import annotations

import math
import sys

import pytest

from conftest import REPO

if str(REPO) not in sys.path:  # `bench` is a top-level folder of the checkout
    sys.path.insert(0, str(REPO))

from bench import byol  # noqa: E402


def _positive(tree, path="") -> None:
    if isinstance(tree, dict):
        for k, v in tree.items():
            _positive(v, f"{path}.{k}")
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        assert math.isfinite(tree) and tree > 0, path


def test_train_section_times_both_rows_and_their_ratio():
    res = byol.bench_train(repeats=2, scale="smoke", windows=16, per_chunk=8, image=64)
    _positive(res["step_ms"])
    _positive(res["target_branch_ratio"])
    assert set(res["step_ms"]) == {"full", "bev"}
    want = res["step_ms"]["full"]["cpu_ms"] / res["step_ms"]["bev"]["cpu_ms"]
    assert res["target_branch_ratio"]["cpu_ms"] == pytest.approx(want)
    # 2 chunks of K1 = 4 warm-up frames and 8 windows 3 frames apart (the data's frames per
    # window); the target branch adds parameters (U_φ) and frozen ones (E_ξ)
    assert res["frames"] == 2 * (4 + 8 * byol.FRAMES_PER_WINDOW)
    assert res["params"]["full"] > res["params"]["bev"]
    assert res["trainable_params"]["full"] < res["params"]["full"]


def test_the_chunk_batch_has_the_windows_of_chunk_training():
    spec = byol.build("bev", "smoke").spec
    b = byol.chunk_batch(spec, windows=32, per_chunk=16)
    assert b["chunk"]["mask"].shape == (2, 4 + 16 * byol.FRAMES_PER_WINDOW)
    assert len(b["window_index"]) == 32
    length = 4 + 16 * byol.FRAMES_PER_WINDOW
    assert b["window_index"][:2].tolist() == [4, 4 + byol.FRAMES_PER_WINDOW]
    assert b["window_index"][16].item() == length + 4
    assert (b["history_index"][:, -1] == b["window_index"] - 1).all()


def test_agent_section_relates_the_lockstep_cost_to_a_simulator_step():
    res = byol.bench_agent(steps=10, agents=2, scale="smoke")
    for clock in ("cpu", "wall"):
        _positive(res[clock])
        r = res[clock]
        assert r["agent_over_sim"] == pytest.approx(r["agent_per_env_step_ms"] / r["sim_step_ms"])
        # a planning step (encode + state update + plan for both) costs more than a held one
        assert r["plan_call_ms"] > r["hold_call_ms"]
    assert res["agent_over_sim"] == res["cpu"]["agent_over_sim"]
