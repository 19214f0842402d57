"""The STF-SAC scenarios (drivelab_stf.scenarios): outside the default suite but valid by
name; the env contract, determinism, reward terms, termination, the obstacle layouts, the
junction's geometry and right of way, the experts, and the speed-ups against highway-env."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from highway_env.envs.common.observation import KinematicObservation
from highway_env.road.road import Road

from drivelab.sim import suite
from drivelab.sim.base import ScenarioStatus
from drivelab.sim.expert import make_expert
from drivelab.sim.expert_search import KeepSpeedBaseline
from drivelab_stf import scenarios as stf

NAMES = ["stf_highway", "stf_intersection", "stf_obstacles"]
NINE = [
    "ramp_merge",
    "main_road_merge",
    "overtake",
    "hard_brake",
    "cut_in",
    "intersection",
    "roundabout",
    "traffic_light",
    "speed_limit",
]
STATUS_KEYS = {f.name for f in dataclasses.fields(ScenarioStatus)}
TERMS = {"speed", "progress", "collision", "success", "lane_centering", "steering", "off_road"}
ROI = {"stf_highway": [4.0, 70.0], "stf_intersection": [15.0, 10.0], "stf_obstacles": [4.0, 70.0]}


def make(name: str, **config):
    return suite.make_env(name, config=config or None, render=False)


def episode(env, policy, seed: int, max_steps: int = 400) -> tuple[dict, list[float], dict]:
    """(last info["drivelab"], rewards, last info["rewards"]) of one episode."""
    env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(env)
    rewards = []
    for _ in range(max_steps):
        _, reward, terminated, truncated, info = env.step(policy.act(env))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated or truncated
    return info["drivelab"], rewards, info["rewards"]


class Constant:
    def __init__(self, acc: float = 0.0, steer: float = 0.0) -> None:
        self.action = np.array([acc, steer], np.float32)

    def act(self, env) -> np.ndarray:
        return self.action.copy()


# ----------------------------------------------------------------------------- the suite
def test_default_suite_is_still_the_nine_and_stf_names_validate():
    from drivelab.commands.collect import planned_episodes
    from drivelab.config.checks import unknown_scenarios

    assert suite.suite_names() == NINE
    assert all(not suite.SCENARIOS[n].suite for n in NAMES)
    assert not set(NAMES) & {n for names in suite.by_ability().values() for n in names}
    whole = planned_episodes({"scenarios": None, "episodes_per_scenario": 1})
    assert [name for name, _ in whole] == NINE
    assert planned_episodes({"scenarios": NAMES, "episodes_per_scenario": 1}) == [
        (n, 0) for n in NAMES
    ]
    assert unknown_scenarios(NAMES, "eval.scenarios") == []
    assert unknown_scenarios(["stf_highwy"], "eval.scenarios")  # a typo still fails
    ok = suite.check_env_overrides({"stf_obstacles": {"obstacles": "A,B,C,D"}})
    assert ok == {"stf_obstacles": {"obstacles": "A,B,C,D"}}
    with pytest.raises(Exception, match="roi"):
        suite.check_env_overrides({"stf_highway": {"roii": [1.0, 2.0]}})
    for name in NINE:  # the suite's own configs gain nothing
        assert "roi" not in suite.default_config(name)


# ----------------------------------------------------------------------------- contract
@pytest.mark.parametrize("name", NAMES)
def test_contract_reset_step_status_reward(name):
    spec = suite.SCENARIOS[name]
    env = make(name)
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    assert (u.ability, u.expert_kind) == (spec.ability, spec.expert)
    cfg = u.config
    assert (cfg["simulation_frequency"], cfg["policy_frequency"]) == (10, 10)
    assert cfg["action"]["type"] == "ContinuousAction" and cfg["roi"] == ROI[name]
    assert env.render_mode is None and set(info["drivelab"]) == STATUS_KEYS
    assert u.route_length() > 0 and u.route_progress() == 0.0
    # straight on, but left/right round an obstacle near ahead (the expert's lane hint)
    assert u.command() == (0 if name == "stf_obstacles" else 1)
    weights = {k: cfg[f"{k}_reward"] for k in TERMS}
    for k in range(10):
        action = np.array([0.3, 0.02 * np.sin(k)], np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        assert obs.shape == env.observation_space.shape and isinstance(reward, float)
        assert set(info["drivelab"]) == STATUS_KEYS
        terms = info["rewards"]
        assert set(terms) == TERMS and terms == u._rewards(action)
        assert reward == pytest.approx(sum(weights[t] * v for t, v in terms.items()))
    assert 0.0 < info["drivelab"]["route_completion"] < 1.0
    assert not terminated and not truncated


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_rollout(name):
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, size=(30, 2)).astype(np.float32)
    actions[:, 1] *= 0.05

    def rollout(env, seed=7):
        env.reset(seed=seed)
        trace = [env.step(a)[0] for a in actions]
        return np.array(trace), np.array([v.position for v in env.unwrapped.road.vehicles])

    a, b = make(name), make(name)
    first, where = rollout(a)
    np.testing.assert_array_equal(first, rollout(b)[0])
    np.testing.assert_array_equal(first, rollout(a)[0])  # a repeated reset too
    other = rollout(a, seed=8)[1]
    assert other.shape != where.shape or not np.allclose(other, where)


@pytest.mark.parametrize("name", NAMES)
def test_time_limit_truncates(name):
    env = make(name, duration=1.0)
    env.reset(seed=0)
    for _ in range(10):
        _, _, terminated, truncated, info = env.step(np.array([-0.2, 0.0], np.float32))
    assert truncated and not terminated
    assert info["drivelab"]["timed_out"] and not info["drivelab"]["success"]


# ----------------------------------------------------------------------------- outcomes
@pytest.mark.parametrize("name", NAMES)
def test_expert_succeeds_with_the_bonus(name):
    env = make(name)
    status, rewards, terms = episode(env, make_expert(env), seed=0)
    assert status["success"] and not status["crashed"] and terms["success"] == 1.0
    assert rewards[-1] >= env.unwrapped.config["success_reward"]
    assert sum(rewards) > 20.0  # speed + progress + bonus


def test_collision_terminates_with_the_penalty():
    # the obstacle straight ahead, no traffic: full throttle in lane runs into it
    env = make("stf_obstacles", obstacles="A", obstacle_jitter=0.0, vehicles_count=0)
    status, rewards, terms = episode(env, Constant(1.0), seed=0)
    assert status["crashed"] and not status["success"] and terms["collision"] == 1.0
    assert rewards[-1] < env.unwrapped.config["collision_reward"] + 1.0 < 0
    # at the junction a constant-speed ego runs into crossing traffic (seed 0)
    env = make("stf_intersection")
    status, rewards, terms = episode(env, KeepSpeedBaseline(), seed=0)
    assert status["crashed"] and terms["collision"] == 1.0 and rewards[-1] < -9.0


def test_reward_terms_follow_speed_offset_and_steering():
    env = make("stf_highway", vehicles_count=0)
    env.reset(seed=0)
    u = env.unwrapped
    target = u.config["target_speed"]

    def terms(speed: float, lateral: float = 0.0, steer: float = 0.0) -> dict:
        lane = u.vehicle.lane
        u.vehicle.position = lane.position(lane.local_coordinates(u.vehicle.position)[0], lateral)
        u.vehicle.heading, u.vehicle.speed = lane.heading_at(0.0), speed
        return u._rewards(np.array([0.0, steer], np.float32))

    speeds = [terms(v)["speed"] for v in (0.0, 0.5 * target, target, 1.5 * target)]
    assert speeds[0] == 0.0 and speeds[1] < speeds[2] == 1.0 and speeds[3] < 1.0
    assert terms(target, lateral=0.9)["lane_centering"] > terms(target, 0.3)["lane_centering"]
    assert terms(target, 0.0)["lane_centering"] == 0.0
    assert terms(target, steer=0.5)["steering"] == pytest.approx(0.25)
    assert terms(target, lateral=30.0)["off_road"] == 1.0


# ----------------------------------------------------------------------------- obstacles
@pytest.mark.parametrize("setup", ["A,C", "A,C,D", "A,B,C,D", ["B", "a"]])
def test_obstacle_setups_at_documented_positions(setup):
    env = make("stf_obstacles", obstacles=setup, obstacle_jitter=0.0)
    env.reset(seed=3)
    u = env.unwrapped
    names = stf.parse_obstacles(setup)
    assert tuple(u.obstacles) == names and len(names) == len(set(names))
    ego_lane, ego_s = u.vehicle.lane_index[2], u.lane_s(u.vehicle)
    for name, vehicle in u.obstacles.items():
        offset, ahead = stf.OBSTACLE_LAYOUT[name]
        assert vehicle.lane_index[2] == ego_lane + offset and vehicle.speed == 0.0
        assert u.lane_s(vehicle) - ego_s == pytest.approx(ahead)
    assert u.status().extras["obstacles"] == ",".join(names)
    if setup == "A,B,C,D":  # A and B close the ego's lane and its left neighbour at 45 m
        lanes = {v.lane_index[2] for n, v in u.obstacles.items() if n in "AB"}
        assert lanes == {ego_lane, ego_lane - 1}


@pytest.mark.parametrize("bad", ["", "A,E", "A,A", ["C", "X"]])
def test_bad_obstacle_setup_is_a_clear_error(bad):
    with pytest.raises(stf.STFError, match="A,B,C,D"):
        make("stf_obstacles", obstacles=bad).reset(seed=0)


class OneChangeLeft:
    """IDM that moves one lane left at once and stays there (a single lane change)."""

    def reset(self, env) -> None:
        from drivelab.sim.expert_idm import IDMExpert

        self.idm = IDMExpert()
        self.idm.reset(env)
        _from, _to, lane = env.unwrapped.vehicle.lane_index
        self.idm.force((_from, _to, lane - 1), speed=15.0)

    def act(self, env) -> np.ndarray:
        return self.idm.act(env)


def test_obstacle_setups_get_harder():
    """One lane change left passes A,C; D then blocks that lane, A,C,D needs a second."""
    outcomes = {}
    for setup in ("A,C", "A,C,D"):
        env = make("stf_obstacles", obstacles=setup, vehicles_count=0)
        outcomes[setup] = episode(env, OneChangeLeft(), seed=0)[0]["success"]
    assert outcomes == {"A,C": True, "A,C,D": False}


def test_expert_passes_every_obstacle_setup():
    for setup in ("A,C,D", "A,B,C,D"):
        env = make("stf_obstacles", obstacles=setup)
        status, _, _ = episode(env, make_expert(env), seed=1)
        assert status["success"] and status["extras"]["passed_obstacles"] == len(setup) // 2 + 1


# ----------------------------------------------------------------------------- junction
def test_intersection_geometry_and_right_of_way():
    env = make("stf_intersection")
    env.reset(seed=0)
    u = env.unwrapped
    graph = u.road.network.graph
    main = [graph[a][b] for a, b in (u.NODES["north"], u.NODES["south"])]
    cross = [graph[a][b] for a, b in (u.NODES["east"], u.NODES["west"])]
    assert sum(map(len, main)) == 8 and sum(map(len, cross)) == 6
    assert {lane.width for lanes in main + cross for lane in lanes} == {3.0}
    assert {lane.priority for lanes in cross for lane in lanes} == {1}  # crossing first
    assert {lane.priority for lanes in main for lane in lanes} == {0}
    assert u.vehicle.lane_index[:2] == u.NODES["north"] and u.vehicle.heading < 0
    crossing_yielded = False
    for _ in range(60):
        env.step(np.array([-0.3, 0.0], np.float32))  # the ego waits before the junction
        crossing_yielded |= any(
            getattr(v, "is_yielding", False)
            for v in u.road.vehicles
            if v.lane_index[:2] in (u.NODES["east"], u.NODES["west"])
        )
    assert not crossing_yielded
    flipped = make("stf_intersection", priority="main")
    flipped.reset(seed=0)
    lanes = flipped.unwrapped.road.network.graph["s"]["n"]
    assert {lane.priority for lane in lanes} == {1}
    with pytest.raises(stf.STFError, match="crossing"):
        make("stf_intersection", priority="left").reset(seed=0)


# ----------------------------------------------------------------------------- speed-ups
DENSE = {
    "stf_highway": {"vehicles_count": 25, "min_gap": 12.0},
    "stf_obstacles": {"vehicles_count": 25, "min_gap": 12.0},
    "stf_intersection": {"crossing_flow": 0.3},
}


@pytest.mark.parametrize("name", NAMES)
def test_fast_collision_checks_match_highway_env(name, monkeypatch):
    """Full throttle, weaving, in dense traffic crashes the ego; the pre-filtered checks give
    the same crashes at the same steps, and the same motion."""
    for road in (stf.STFRoad, stf.STFRegulatedRoad):  # super().step reaches the fast one
        assert road.__mro__.index(stf.FastCollisionsRoad) < road.__mro__.index(Road)
    k = np.arange(80)
    actions = np.stack([np.ones(80), 0.08 * np.sin(k / 6)], axis=1).astype(np.float32)

    def trace():
        env = make(name, **DENSE[name])
        out = []
        for seed in (0, 1):
            env.reset(seed=seed)
            for a in actions:
                _, _, terminated, truncated, _ = env.step(a)
                vs = env.unwrapped.road.vehicles
                out.append([(*v.position, v.crashed) for v in vs])
                if terminated or truncated:
                    break
        return out

    fast = trace()
    monkeypatch.setattr(stf.FastCollisionsRoad, "step", Road.step)
    slow = trace()
    assert fast == slow
    assert any(c for step in fast for *_, c in step)  # collisions did happen


def test_fast_observation_matches_highway_env():
    env = make("stf_intersection")
    env.reset(seed=2)
    obs_type = env.unwrapped.observation_type
    assert type(obs_type) is stf.FastKinematicObservation
    for _ in range(15):
        obs, *_ = env.step(np.array([0.2, 0.0], np.float32))
        np.testing.assert_array_equal(obs, KinematicObservation.observe(obs_type))
    obs_type.absolute = False
    np.testing.assert_array_equal(obs_type.observe(), KinematicObservation.observe(obs_type))


@pytest.mark.parametrize(
    "name, count", [("stf_obstacles_ac", 2), ("stf_obstacles_acd", 3), ("stf_obstacles_abcd", 4)]
)
def test_each_obstacle_setup_has_a_scenario_name_of_its_own(name, count):
    from drivelab.sim.suite import SCENARIOS, make_env, suite_names

    env = make_env(name, render=False)
    env.reset(seed=0)
    assert len(env.unwrapped.obstacles) == count
    assert name in SCENARIOS and name not in suite_names()
    env.close()
