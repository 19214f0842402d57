"""TEX-Drive Table 3's routing statistics (drivelab_tex.routing) and their metric plugin."""

from __future__ import annotations

import numpy as np
import pytest

from drivelab import registry
from drivelab.eval.metric import Metric, extras_numbers
from drivelab_tex.routing import SPECIALIZATION, normalised_entropy, run_lengths, specialization


def test_specialization_metrics_follow_their_definitions():
    n = 4
    uniform = np.full((6, n), 1 / n)
    assert normalised_entropy(uniform) == pytest.approx(np.ones(6))
    assert normalised_entropy(np.eye(n)) == pytest.approx(np.zeros(n), abs=1e-9)
    assert run_lengths(np.array([0, 0, 3, 0, 0, 0])).tolist() == [2, 1, 3]
    # planning steps only: held steps (planned False) are left out of every metric
    routing = np.array([[0.9, 0.1, 0, 0], [0.9, 0.1, 0, 0], [0.1, 0.9, 0, 0], [0.1, 0.9, 0, 0]])
    ep = {
        "planner__routing": np.repeat(routing, 5, axis=0),
        "planned": np.tile([True, False, False, False, False], 4),
        "planner__active": np.repeat(np.array([[0, 1], [0, 1], [1, 2], [1, 3]]), 5, axis=0),
    }
    out = specialization([ep])
    assert out["planning_steps"] == 4
    assert out["temporal_persistence"] == pytest.approx(2.0)
    usage = np.array([2, 4, 1, 1], float)
    assert out["utilization_entropy"] == pytest.approx(normalised_entropy(usage))
    assert out["routing_entropy"] == pytest.approx(float(normalised_entropy(routing).mean()))
    assert specialization([{"temporal__selected": np.zeros((3, 2))}]) is None


def test_the_routing_statistics_are_the_specialization_metric(tmp_path):
    """What the pipeline writes into result.json: the registry's ``specialization`` over the
    evaluation's extras folder, the same numbers as the function on the same episodes."""
    assert registry.get(registry.METRICS, "specialization") is SPECIALIZATION
    assert isinstance(SPECIALIZATION, Metric) and SPECIALIZATION.episode is None
    rng = np.random.default_rng(0)
    episodes = []
    for i in range(3):
        routing = rng.dirichlet(np.ones(4), size=12)
        ep = {"planner__routing": routing, "planned": np.tile([True, False], 6)}
        np.savez(tmp_path / f"ep{i}.npz", **ep)
        episodes.append(ep)
    numbers = extras_numbers(tmp_path, {"specialization": SPECIALIZATION})
    assert numbers == {"specialization": specialization(episodes)}
    assert set(SPECIALIZATION.names) <= set(numbers["specialization"])
    assert extras_numbers(tmp_path / "none", {"specialization": SPECIALIZATION}) == {
        "specialization": None
    }
