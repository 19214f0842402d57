"""highway_fast: the spec registers and resolves through ``drivelab.scenarios``, the world is
highway-env's own highway-fast-v0 (same vehicles, same motion as the stock env at drivelab's
rates), the scenario contract holds (route, goal, facts, success, timeout, crash) and
drivelab's IDM/MOBIL expert drives it to the finish without collision."""

from __future__ import annotations

import copy
from dataclasses import fields

import gymnasium as gym
import numpy as np
import pytest
from drivelab_highway.env import HighwayFastEnv
from drivelab_highway.specs import HIGHWAY_FAST

from drivelab import registry
from drivelab.sim.base import BASE_CONFIG, ScenarioStatus
from drivelab.sim.expert import make_expert
from drivelab.sim.expert_idm import IDMExpert
from drivelab.sim.suite import SCENARIOS, make_env, suite_names

#: stock highway-fast-v0 at drivelab's rates and action (what the scenario changes of it)
STOCK_AT_DRIVELAB_RATES = {
    k: copy.deepcopy(BASE_CONFIG[k]) for k in ("action", "simulation_frequency", "policy_frequency")
}


def _drive(env, policy, seed: int) -> tuple[int, dict, bool]:
    """One episode; (steps, the last info["drivelab"], terminated)."""
    env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(env)
    steps = 0
    while True:
        action = policy.act(env) if hasattr(policy, "act") else np.array(policy)
        *_, terminated, truncated, info = env.step(action)
        steps += 1
        if terminated or truncated:
            return steps, info["drivelab"], terminated


def test_the_spec_registers_through_the_group_and_resolves():
    entry = registry.describe(registry.SCENARIOS, "highway_fast")
    assert entry.distribution == "drivelab-highway"
    assert SCENARIOS["highway_fast"] == HIGHWAY_FAST
    assert HIGHWAY_FAST.ability == "overtaking" and HIGHWAY_FAST.expert == "idm"
    # by name only: the default suite stays the built-in nine
    assert "highway_fast" not in suite_names() and len(suite_names()) == 9
    # listed after the built-in and STF-SAC scenarios
    assert list(SCENARIOS)[-1] == "highway_fast"
    env = make_env("highway_fast", render=False)
    assert isinstance(env.unwrapped, HighwayFastEnv)
    assert env.spec.id == HIGHWAY_FAST.env_id == "drivelab_highway/HighwayFast-v0"
    assert gym.registry[HIGHWAY_FAST.env_id].entry_point == HIGHWAY_FAST.entry_point
    # the expert is the one the spec names, from drivelab.experts
    assert type(make_expert(env)) is registry.get(registry.EXPERTS, "idm") is IDMExpert
    env.close()


def test_the_world_is_stock_highway_fast_v0():
    env = make_env("highway_fast", render=False)
    stock = gym.make("highway-fast-v0", config=STOCK_AT_DRIVELAB_RATES)
    cfg, ref = env.unwrapped.config, gym.make("highway-fast-v0").unwrapped.config
    for key in ("lanes_count", "vehicles_count", "vehicles_density", "duration", "ego_spacing"):
        assert cfg[key] == ref[key], key
    assert cfg["other_vehicles_type"] == ref["other_vehicles_type"]
    assert (
        cfg["action"]["type"] == "ContinuousAction" and cfg["observation"]["type"] == "Kinematics"
    )
    rng = np.random.default_rng(0)
    for seed in (1, 2):
        env.reset(seed=seed)
        stock.reset(seed=seed)
        ours, theirs = env.unwrapped.road.vehicles, stock.unwrapped.road.vehicles
        assert len(ours) == 21  # the ego and highway-fast-v0's 20 cars
        # NPCs check no collisions among themselves (HighwayEnvFast), the ego does
        assert [v.check_collisions for v in ours] == [True] + [False] * 20
        for _ in range(40):  # same actions, same motion of every vehicle
            action = rng.uniform(-0.3, 0.3, 2).astype(np.float32) * [1.0, 0.1]
            env.step(action)
            stock.step(action)
            np.testing.assert_array_equal([v.position for v in ours], [v.position for v in theirs])
    env.close()
    stock.close()


def test_the_scenario_contract_route_goal_and_facts():
    env = make_env("highway_fast", render=False)
    env.reset(seed=0)
    u = env.unwrapped
    finish = float(u.config["finish_distance"])
    assert u.route_length() == pytest.approx(finish) and u.route_progress() == 0.0
    assert u.route_lanes() == [u.vehicle.lane_index] and u.command() == 1  # straight
    start = u.vehicle.position.copy()
    np.testing.assert_allclose(u.goal_position(), [start[0] + finish, start[1]], atol=1e-6)
    expert = make_expert(env)
    expert.reset(env)
    last, done = 0.0, False
    while not done:
        _, reward, terminated, truncated, info = env.step(expert.act(env))
        done = terminated or truncated
        status = info["drivelab"]
        assert set(status) == {f.name for f in fields(ScenarioStatus)}
        assert last <= status["route_completion"] <= 1.0  # monotone progress
        assert reward == pytest.approx(status["route_completion"] - last, abs=1e-9)
        last = status["route_completion"]
    assert terminated and status["success"] and info["is_success"]
    assert status["route_completion"] == 1.0 and not status["timed_out"]
    assert u.vehicle.position[0] >= start[0] + finish - 1e-6
    assert u.time < u.config["duration"]  # success ends the episode before the time limit
    env.close()


def test_the_time_limit_is_a_timeout_not_a_success():
    env = make_env("highway_fast", config={"duration": 3}, render=False)
    steps, status, terminated = _drive(env, IDMExpert(), seed=0)
    assert steps == 30 and not terminated  # truncated at 3 s of 10 Hz steps
    assert status["timed_out"] and not status["success"]
    assert 0.0 < status["route_completion"] < 1.0
    env.close()


def test_holding_speed_into_traffic_is_a_crash():
    # a zero action keeps 25 m/s and the lane: it runs into a slower car (seed 0, measured)
    env = make_env("highway_fast", render=False)
    _, status, terminated = _drive(env, np.zeros(2, np.float32), seed=0)
    assert terminated and status["crashed"] and not status["success"]
    assert status["route_completion"] < 1.0
    env.close()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_idm_expert_reaches_the_finish_without_collision(seed):
    env = make_env("highway_fast", render=False)
    steps, status, _ = _drive(env, make_expert(env), seed)
    assert status["success"] and not status["crashed"] and not status["hit_static"]
    assert status["off_road_steps"] == 0 and steps < 300
    env.close()
