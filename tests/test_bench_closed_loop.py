"""bench/closed_loop.py: the agent-cost and cold-call sections run end to end on a few steps;
every setting drives the same number of lockstep steps, the derived ratios agree with the
medians they come from, and the 8-env setting really plans for 8 envs per call. Speed
itself is never asserted."""

from __future__ import annotations

import math
import sys

import pytest

from conftest import REPO

if str(REPO) not in sys.path:  # `bench` is a top-level folder of the checkout
    sys.path.insert(0, str(REPO))

from bench import closed_loop  # noqa: E402


def test_agent_cost_compares_one_env_and_lockstep_batches_in_one_run(monkeypatch):
    from drivelab.eval.agent import ModelAgent

    batch_sizes = []
    real = ModelAgent._infer_batch

    def spy(agents, records):
        batch_sizes.append(len(agents))
        return real(agents, records)

    monkeypatch.setattr(ModelAgent, "_infer_batch", staticmethod(spy))
    out = closed_loop.agent_cost(steps=20, segment=10)
    keys = ["plan_every_1", "plan_every_5", "plan_every_5_batch_8"]
    assert out["steps_per_setting"] == dict.fromkeys(keys, 20)
    assert out["default_plan_every"] == 5 and out["default_batch_envs"] == 8
    for clock in ("cpu", "wall"):
        res = out[clock]
        for key in keys:
            r = res[key]
            assert r["inference_ms"] > 0 and math.isfinite(r["inference_ms"])
            assert r["inference_over_sim"] == pytest.approx(r["inference_ms"] / res["sim_step_ms"])
        assert "other_step_ms" not in res["plan_every_1"]  # plans at every step
        assert "other_step_ms" in res["plan_every_5_batch_8"]
    assert out["inference_over_sim"] == out["cpu"]["plan_every_5_batch_8"]["inference_over_sim"]
    assert out["inference_over_sim_one_env"] == out["cpu"]["plan_every_5"]["inference_over_sim"]
    assert 8 in batch_sizes and set(batch_sizes) <= {1, 8}  # lockstep: all 8 plan together


def test_a_baseline_agent_drives_the_same_lockstep_segments():
    """``baseline``: another agent class in a fourth setting of the same segments, its cost
    beside the working tree's; baseline_agent loads the class as committed at a revision."""
    import shutil
    import subprocess

    from drivelab.eval.agent import ModelAgent

    out = closed_loop.agent_cost(
        steps=10, segment=10, overrides=("model/planner=constant_velocity",),
        baseline=ModelAgent, threads=False,
    )  # fmt: skip
    assert out["steps_per_setting"]["before/plan_every_5_batch_8"] == 10
    before = out["cpu"]["before/plan_every_5_batch_8"]["inference_over_sim"]
    assert out["inference_over_sim_before"] == before > 0
    assert out["lockstep_after_over_before"] == pytest.approx(out["inference_over_sim"] / before)
    assert "threads" not in out
    inside = (
        shutil.which("git")
        and not subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True
        ).returncode
    )
    if inside:  # a git checkout: the committed agent, not the imported module
        cls = closed_loop.baseline_agent("HEAD")
        assert cls.__name__ == "ModelAgent" and cls is not ModelAgent


def test_cold_cost_times_each_call_after_the_simulator_and_repeated():
    out = closed_loop.cold_cost(repeats=3)
    assert len(out) == 4 and "encode + plan, batch 8" in out
    for v in out.values():
        assert v["after_sim_ms"] > 0 and v["repeated_ms"] > 0
