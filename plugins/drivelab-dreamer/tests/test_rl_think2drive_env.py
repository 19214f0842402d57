"""Think2Drive's environment: the BEV-history state, the ego history, Eq. 8's reward, balanced
scenario sampling, and the closed-loop agent seeing the env's state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivelab import registry
from drivelab.errors import DrivelabError
from drivelab.rl.envs import DrivingEnv, ScenarioSampler, make_vector_env
from drivelab.rl.observation import EnvConfigError, StateBuilder
from drivelab.rl.rewards import make_reward
from drivelab.schema import BEV_CHANNELS
from drivelab.sim.base import world_to_ego
from drivelab.sim.bev import BEVRasterizer
from drivelab_dreamer.reward import Think2DriveReward
from drivelab_dreamer.state import DYNAMIC_CHANNELS, STATIC_CHANNELS, BEVHistory

BEV = {"size": 32, "resolution": 2.0, "ahead": 48.0, "history": 4, "previous": 4}
STATE = {"bev": BEV}
T, P = BEV["history"], BEV["previous"]
CS, CD = len(STATIC_CHANNELS), len(DYNAMIC_CHANNELS)
VEH = DYNAMIC_CHANNELS.index("vehicles")


def dynamic(bev: np.ndarray, k: int, channel: int = VEH) -> np.ndarray:
    """The dynamic ``channel`` at history step ``k`` (0 oldest, T-1 current)."""
    return bev[CS + k * CD + channel]


def pixel(bev_cfg: dict, xy_ego: np.ndarray) -> tuple[int, int]:
    """Row, column of an ego-frame point (the rasterizer's pixel convention)."""
    res, ahead, w = bev_cfg["resolution"], bev_cfg["ahead"], bev_cfg["size"]
    return int(math.floor((ahead - xy_ego[0]) / res)), int(
        math.floor((w * res / 2 - xy_ego[1]) / res)
    )


@pytest.fixture(scope="module")
def merge_env():
    env = DrivingEnv(["main_road_merge"], action_repeat=2, state=STATE)
    yield env
    env.close()


# --------------------------------------------------------------------------- the state


def test_rl_state_bev_is_the_dreamer_plugins_state_piece(merge_env):
    assert registry.get(registry.STATES, "bev") is BEVHistory
    assert isinstance(merge_env.state.pieces["bev"], BEVHistory)
    assert merge_env.state.pieces["bev"].every == 2


def test_shapes_dtypes_and_space(merge_env):
    obs, _ = merge_env.reset(seed=0)
    assert obs["bev"].shape == (CS + CD * T, 32, 32) and obs["bev"].dtype == np.uint8
    assert obs["ego_history"].shape == (3 * P,) and obs["ego_history"].dtype == np.float32
    space = merge_env.observation_space["bev"]
    assert space.dtype == np.uint8 and space.low.min() == 0 and space.high.max() == 255
    assert set(np.unique(obs["bev"])) <= {0, 128, 255}
    assert merge_env.observation_space.contains(obs)
    obs, *_ = merge_env.step(np.array([0.0, 0.0], np.float32))
    assert merge_env.observation_space.contains(obs)


def test_default_state_is_unchanged():
    plain_env = DrivingEnv(["main_road_merge"], action_repeat=2)
    bev_env = DrivingEnv(["main_road_merge"], action_repeat=2, state=STATE)
    assert plain_env.state.shapes == StateBuilder(neighbours=8).shapes
    assert set(plain_env.observation_space.spaces) == {"ego", "goal", "neighbours", "tracks"}
    a, _ = plain_env.reset(seed=4)
    b, _ = bev_env.reset(seed=4)
    for t in range(6):
        assert set(a) == {"ego", "goal", "neighbours", "tracks"}
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])  # bit for bit
        action = np.array([0.3, 0.05 * (-1) ** t], np.float32)
        a, ra, *_ = plain_env.step(action)
        b, rb, *_ = bev_env.step(action)
        assert ra == rb  # the scenario's own reward, untouched
    plain_env.close()
    bev_env.close()


def test_static_and_current_channels_are_the_rasterizers(merge_env):
    merge_env.reset(seed=1)
    for _ in range(3):
        obs, *_ = merge_env.step(np.array([0.1, 0.0], np.float32))
    raster = BEVRasterizer(size=32, resolution=2.0, ahead=48.0)(merge_env.env)
    for k, name in enumerate(STATIC_CHANNELS):
        np.testing.assert_array_equal(obs["bev"][k], raster[BEV_CHANNELS.index(name)])
    for c, name in enumerate(DYNAMIC_CHANNELS):
        np.testing.assert_array_equal(
            dynamic(obs["bev"], T - 1, c), raster[BEV_CHANNELS.index(name)]
        )


def test_the_history_redraws_past_boxes_in_the_current_frame(merge_env):
    obs, _ = merge_env.reset(seed=0)
    frames = [dynamic(obs["bev"], k) for k in range(T)]
    assert frames[0].any()  # vehicles in view
    for f in frames[1:]:
        np.testing.assert_array_equal(f, frames[0])  # at reset: the earliest repeated
    u = merge_env.env.unwrapped
    ego = u.vehicle
    rel = {id(v): world_to_ego(v.position, ego.position, ego.heading) for v in u.road.vehicles}
    npc = next(  # a car in view, well inside the raster's 48 m ahead and 16 m behind
        v
        for v in u.road.vehicles
        if v is not ego and -8 < rel[id(v)][0] < 30 and abs(rel[id(v)][1]) < 20
    )
    past = [np.array(npc.position)]
    for _ in range(T - 1):
        obs, _, term, trunc, _ = merge_env.step(np.array([0.0, 0.0], np.float32))
        assert not (term or trunc)
        past.append(np.array(npc.position))
    ego = u.vehicle
    frames = [dynamic(obs["bev"], k) for k in range(T)]
    for k in range(T - 1):
        assert not np.array_equal(frames[k], frames[k + 1])  # the scene moved
    for k, xy in enumerate(past):  # each past box at its past world pose, today's frame
        row, col = pixel(BEV, world_to_ego(xy, ego.position, ego.heading))
        assert 0 <= row < 32 and 0 <= col < 32
        assert frames[k][row, col] == 255, k
    # a box moved more than a pixel in the 3 policy steps: the oldest frame lacks the newest
    first = pixel(BEV, world_to_ego(past[0], ego.position, ego.heading))
    last = pixel(BEV, world_to_ego(past[-1], ego.position, ego.heading))
    assert first != last


def test_the_signal_history_shows_a_light_turning_red():
    env = DrivingEnv(["traffic_light"], action_repeat=2, state=STATE)
    obs, _ = env.reset(seed=0)
    sig = DYNAMIC_CHANNELS.index("signal")
    for _ in range(60):
        before = dynamic(obs["bev"], T - 1, sig).max()
        obs, _, term, trunc, _ = env.step(np.array([0.3, 0.0], np.float32))
        assert not (term or trunc)
        if before == 128 and dynamic(obs["bev"], T - 1, sig).max() == 255:
            break
    else:
        pytest.fail("the light never turned red in view")
    assert dynamic(obs["bev"], T - 2, sig).max() == 128  # a step ago: green, same stop line
    assert (dynamic(obs["bev"], T - 2, sig) > 0).sum() == (
        dynamic(obs["bev"], T - 1, sig) > 0
    ).sum()
    raster = BEVRasterizer(size=32, resolution=2.0, ahead=48.0)(env.env)
    np.testing.assert_array_equal(
        dynamic(obs["bev"], T - 1, sig), raster[BEV_CHANNELS.index("signal")]
    )
    env.close()


def test_ego_history_holds_the_recorded_actions_in_order(merge_env):
    obs, _ = merge_env.reset(seed=3)
    assert not obs["ego_history"].any()  # zeros before the episode start
    actions = [np.array([0.5, 0.1]), np.array([-0.2, -0.3]), np.array([2.0, 0.0])]
    speeds = []
    for a in actions:
        speeds.append(obs["ego"][0])  # ego speed / EGO_SCALE when the action was chosen
        obs, *_ = merge_env.step(a.astype(np.float32))
    hist = obs["ego_history"].reshape(P, 3)
    assert not hist[0].any()
    expected = [[s, *np.clip(a, -1, 1)] for s, a in zip(speeds, actions, strict=True)]
    np.testing.assert_allclose(hist[1:], expected, rtol=1e-6)


def test_closed_loop_agent_sees_the_envs_state():
    from drivelab.eval.agent import StatePolicyAgent
    from drivelab.sim.suite import make_env

    actions = [np.array([0.4 - 0.1 * k, 0.08 * (-1) ** k], np.float32) for k in range(5)]

    class Scripted(StatePolicyAgent):
        def __init__(self):
            super().__init__(2, 8, torch_threads=None, state=STATE)
            self.seen = []

        def decide(self, state):
            self.seen.append({k: v.copy() for k, v in state.items()})
            return actions[len(self.seen) - 1]

    env = DrivingEnv(["main_road_merge"], action_repeat=2, state=STATE)
    obs, _ = env.reset(seed=7)
    want = [obs]
    for a in actions[:-1]:
        obs, _, term, trunc, _ = env.step(a)
        assert not (term or trunc)
        want.append(obs)
    rng = np.random.default_rng(7)  # DrivingEnv's draws: the scenario, then its seed
    rng.integers(1)
    sim = make_env("main_road_merge", render=False)
    sim.reset(seed=int(rng.integers(2**31 - 1)))
    agent = Scripted()
    agent.reset(sim)
    for _ in range(2 * len(actions) - 1):
        sim.step(agent.act(sim, {}))
    assert len(agent.seen) == len(want)
    for got, ref in zip(agent.seen, want, strict=True):
        assert set(got) == set(ref)
        for k in ref:
            np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    sim.close()
    env.close()


def test_policy_agent_reads_the_state_from_the_rl_config():
    import torch

    from drivelab.eval.agent import PolicyAgent
    from drivelab.sim.suite import make_env

    class Module:  # what PolicyAgent reads of a ReinforcementModule
        rl = {"action_repeat": 2, "state": STATE}
        neighbours = 8

        def eval(self):
            return self

        def add_predictions(self, obs):
            return obs

        def act(self, obs, deterministic):
            self.seen = obs
            return torch.zeros(1, 2)

    module = Module()
    agent = PolicyAgent(module, torch_threads=None)
    sim = make_env("main_road_merge", render=False)
    sim.reset(seed=0)
    agent.reset(sim)
    agent.act(sim, {})
    assert agent.state.every == 2 and agent.state.pieces["bev"].spec.history == T
    assert module.seen["bev"].dtype == torch.uint8  # as the env declares and the replay keeps
    assert tuple(module.seen["bev"].shape) == (1, CS + CD * T, 32, 32)
    assert module.seen["ego_history"].dtype == torch.float32
    sim.close()


# --------------------------------------------------------------------------- the reward


def test_shaped_terms_by_hand():
    r = Think2DriveReward()
    t = r.shaped(speed=20.0, target=24.0, base=24.0, travelled=4.0, deviation=1.0,
                 steer=0.3, previous_steer=-0.1, dt=0.2)  # fmt: skip
    assert t["speed"] == pytest.approx(1 - 4 / 24)
    assert t["travel"] == pytest.approx(4 / (24 * 0.2))
    assert t["deviation"] == pytest.approx(-1 / 4.0)
    assert t["steer"] == pytest.approx(-0.4)
    assert t["shaped"] == pytest.approx((1 - 4 / 24) + (4 / 4.8) / 3 + 2.0 * (-0.25) + 0.5 * (-0.4))
    fixed = Think2DriveReward(speed_scale=7.5, travel_scale=1.0, d_max=8.0)  # CaRL's scales
    t = fixed.shaped(20.0, 24.0, 24.0, 4.0, 1.0, 0.3, -0.1, 0.2)
    assert t["speed"] == pytest.approx(1 - 4 / 7.5) and t["travel"] == pytest.approx(4.0)
    assert t["deviation"] == pytest.approx(-1 / 8)


def test_no_steering_cost_removes_the_term_exactly():
    with_cost = Think2DriveReward(alpha_steer=0.5)
    without = Think2DriveReward(alpha_steer=0.0)
    args = (19.0, 24.0, 24.0, 3.7, 0.6, 0.9, -0.4, 0.2)
    a, b = with_cost.shaped(*args), without.shaped(*args)
    assert b["shaped"] == a["speed"] + a["travel"] / 3 + 2.0 * a["deviation"]
    assert a["shaped"] - b["shaped"] == pytest.approx(0.5 * -1.3)


def test_env_steering_cost_and_deviation_are_the_measured_ones():
    env = DrivingEnv(["overtake"], action_repeat=2, reward={"kind": "think2drive"})
    env.reset(seed=0)
    u = env.env.unwrapped
    u.vehicle.position[1] += 1.0  # a metre off the lane centre
    env.step(np.array([0.0, 0.2], np.float32))
    assert env.reward_fn.terms["steer"] == pytest.approx(-0.2)  # from 0 at the start
    _, reward, *_ = env.step(np.array([0.0, -0.3], np.float32))
    terms = env.reward_fn.terms
    assert terms["steer"] == pytest.approx(-0.5)
    lane = u.road.network.get_lane(u.vehicle.lane_index)
    d = abs(lane.local_coordinates(u.vehicle.position)[1])
    assert terms["deviation_m"] == pytest.approx(d) and d > 0.3
    assert terms["deviation"] == pytest.approx(-d / 4.0)
    assert terms["target_speed"] == pytest.approx(24.0)  # 0.8 x the 30 m/s limit, clear road
    assert terms["speed"] == pytest.approx(1 - abs(u.vehicle.speed - 24.0) / 24.0)
    assert reward == pytest.approx(
        terms["speed"] + terms["travel"] / 3 + 2.0 * terms["deviation"] + 0.5 * terms["steer"]
    )
    env.close()


def test_target_speed_follows_the_vehicle_ahead():
    env = DrivingEnv(["overtake"], action_repeat=2, reward={"kind": "think2drive"})
    env.reset(seed=0)
    u = env.env.unwrapped
    ego = u.vehicle
    others = [v for v in u.road.vehicles if v is not ego]
    for k, v in enumerate(others):  # clear the road, then one car 32 m ahead, one beside
        v.position = ego.position + np.array([400.0 + 20 * k, 0.0])
    others[0].position = ego.position + np.array([32.0, 0.0])
    if len(others) > 1:
        others[1].position = ego.position + np.array([10.0, 4.0])  # next lane: ignored
    # ramp = headway 2 s x 24 m/s = 48 m; (32 - 8) / 48 = 0.5
    assert env.reward_fn.target_speed(env.env, 24.0) == pytest.approx(12.0)
    others[0].position = ego.position + np.array([6.0, 0.0])  # inside the safety distance
    assert env.reward_fn.target_speed(env.env, 24.0) == 0.0
    env.close()


def test_terminal_rewards():
    env = DrivingEnv(["overtake"], action_repeat=2, reward={"kind": "think2drive"})
    env.reset(seed=0)
    u = env.env.unwrapped
    ego = u.vehicle
    npc = next(v for v in u.road.vehicles if v is not ego)
    npc.position = ego.position + np.array([3.0, 0.0])  # overlapping: a crash
    _, reward, terminated, _, info = env.step(np.array([0.0, 0.0], np.float32))
    assert terminated and info["crashed"] and env.reward_fn.terms["terminal"] == "collision"
    assert reward == pytest.approx(-1.0 - abs(ego.speed) / 20.0)

    env.reset(seed=1)
    u = env.env.unwrapped
    u.vehicle.position[1] -= 12.0  # far off the road: beyond d_max = 4 m
    _, reward, terminated, _, _ = env.step(np.array([0.0, 0.0], np.float32))
    assert terminated and reward == -1.0 and env.reward_fn.terms["terminal"] == "deviation"

    fn = env.reward_fn  # the scenario's outcome flags, straight
    env.reset(seed=2)
    a = np.zeros(2)
    assert fn.step(env.env, a, {"success": True}, 0.2) == (1.0, False)
    assert fn.step(env.env, a, {"timed_out": True}, 0.2) == (-1.0, False)
    v = abs(env.env.unwrapped.vehicle.speed)
    reward, ends = fn.step(env.env, a, {"red_light": 1}, 0.2)
    assert ends and reward == pytest.approx(-1.0 - v / 20.0)
    env.close()


# --------------------------------------------------------------------------- sampling


def test_balanced_sampling_favours_the_failed_scenarios():
    s = ScenarioSampler(3, "balanced", window=10, epsilon=0.1)
    for _ in range(10):
        s.record(0, True)  # mastered
        s.record(1, False)  # failed; 2 never seen
    np.testing.assert_allclose(s.probabilities(), np.array([0.1, 1.1, 1.1]) / 2.3)
    rng = np.random.default_rng(0)
    counts = np.bincount([s.sample(rng) for _ in range(3000)], minlength=3)
    assert counts[0] < 0.1 * counts[1] and counts[0] > 0
    for _ in range(10):  # the window forgets: 0 now fails too
        s.record(0, False)
    np.testing.assert_allclose(s.probabilities(), np.full(3, 1 / 3))
    uniform = ScenarioSampler(3)
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    assert [uniform.sample(a) for _ in range(20)] == [int(b.integers(3)) for _ in range(20)]


def test_the_env_records_each_episodes_outcome():
    env = DrivingEnv(["overtake", "cut_in"], scenario_sampling={"kind": "balanced", "window": 4})
    env.reset(seed=0)
    first = env.current
    u = env.env.unwrapped
    npc = next(v for v in u.road.vehicles if v is not u.vehicle)
    npc.position = u.vehicle.position + np.array([3.0, 0.0])
    _, _, terminated, _, _ = env.step(np.zeros(2, np.float32))
    assert terminated
    rates = env.sampler.success_rates()
    k = env.scenarios.index(first)
    assert list(env.sampler.outcomes[k]) == [False] and rates[k] == 0.0
    assert not env.sampler.outcomes[1 - k]
    env.close()


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "bev, match",
    [
        ({**BEV, "size": 0}, "size"),
        ({**BEV, "resolution": -1.0}, "resolution"),
        ({**BEV, "ahead": 100.0}, "ahead"),
        ({**BEV, "history": 0}, "history"),
        ({**BEV, "previous": 1.5}, "previous"),
        ({**BEV, "channels": 3}, "unknown keys"),
    ],
)
def test_bad_state_config_raises(bev, match):
    with pytest.raises(ValueError, match=match):
        StateBuilder.from_config({"bev": bev})


@pytest.mark.parametrize(
    "reward, match",
    [
        ({"kind": "roach"}, "kind"),
        ({"kind": "think2drive", "alpha_speed": 1.0}, "unknown keys"),
        ({"kind": "think2drive", "d_max": 0.0}, "d_max"),
        ({"kind": "think2drive", "alpha_steer": -0.5}, "alpha_steer"),
        ({"kind": "scenario", "d_max": 4.0}, "no arguments"),
        ("think2drive", "mapping"),
    ],
)
def test_bad_reward_config_raises(reward, match):
    with pytest.raises(ValueError, match=match):
        make_reward(reward)


def test_bad_settings_raise_before_any_worker_starts():
    with pytest.raises(EnvConfigError, match="scenario_sampling"):
        make_vector_env(["overtake"], num_envs=2, scenario_sampling="hardest")
    with pytest.raises(DrivelabError, match="epsilon"):
        make_vector_env(["overtake"], scenario_sampling={"kind": "balanced", "epsilon": 0})
    with pytest.raises(EnvConfigError, match="rl.state has unknown keys"):
        make_vector_env(["overtake"], state={"bevs": BEV})
    assert make_reward({"kind": "scenario"}) is None and make_reward(None) is None
