"""bench/sac.py (``python -m bench.sac``): both SACs see the same state vector, get the same
hyper-parameters and networks, SB3's evaluator agent drives as drivelab's PolicyAgent does,
the paired comparison pairs episodes (and refuses unpaired ones), and a --quick run writes
the JSON with both sides evaluated on the same episodes. Speed itself is never asserted."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import REPO

if str(REPO) not in sys.path:  # `bench` is a top-level folder of the checkout
    sys.path.insert(0, str(REPO))

from bench import sac  # noqa: E402

SCENARIOS = ["overtake", "cut_in"]


def _env() -> dict:
    return {**sac.env_config("straight", SCENARIOS)}


def test_flat_state_is_the_vector_drivelabs_sac_reads(rl_cfg):
    from drivelab.commands.rl import build_module
    from drivelab.rl.envs import DrivingEnv

    cfg = rl_cfg(*sac.drivelab_overrides(_env(), 400, 0))
    module = build_module(cfg)
    env = DrivingEnv(SCENARIOS, action_repeat=2, neighbours=8)
    flat = sac.FlatState(env)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    seen_neighbours = 0
    for _ in range(8):
        batch = {k: torch.as_tensor(v)[None] for k, v in obs.items()}
        with torch.no_grad():
            s = module.planner.state(*module.features(batch))[0].numpy()
        np.testing.assert_array_equal(flat.observation(obs), s)
        assert flat.observation_space.shape == s.shape == (8 * 5 + 5 + 5,)
        seen_neighbours += int(obs["neighbours"][:, 0].sum())
        obs, *_ = env.step(rng.uniform(-1, 1, 2))
    assert seen_neighbours > 0  # the neighbour rows were not all zero padding
    # the order is neighbours row by row, then goal, then ego
    f = sac.flat_state(obs)
    np.testing.assert_array_equal(f[:5], obs["neighbours"][0])
    np.testing.assert_array_equal(f[40:45], obs["goal"])
    np.testing.assert_array_equal(f[45:], obs["ego"])
    env.close()


def test_both_sides_get_the_bench_hyper_parameters_and_the_same_networks(rl_cfg):
    pytest.importorskip("stable_baselines3", reason='the bench extra: pip install -e ".[bench]"')
    from drivelab.commands.rl import build_module

    h = sac.HYPER
    cfg = rl_cfg(*sac.drivelab_overrides(_env(), 400, 0))
    assert (cfg.rl.learning_starts, cfg.rl.buffer_size) == (h["learning_starts"], h["buffer_size"])
    p = build_module(cfg).planner
    assert (p.gamma, p.tau, p.batch_size, p.target_entropy) == (
        h["gamma"],
        h["tau"],
        h["batch_size"],
        h["target_entropy"],
    )
    assert p.lrs == {"actor": h["lr"], "critic": h["lr"], "alpha": h["lr"]}
    assert float(p.log_alpha.detach()) == h["init_log_alpha"]

    env = sac.make_flat_env(SCENARIOS, 2, 8)
    model = sac.sb3_sac(env, seed=0)
    assert (model.gamma, model.tau, model.batch_size, model.learning_starts) == (
        h["gamma"],
        h["tau"],
        h["batch_size"],
        h["learning_starts"],
    )
    assert model.lr_schedule(1.0) == h["lr"] and model.target_entropy == h["target_entropy"]
    assert float(model.log_ent_coef.exp()) == pytest.approx(math.exp(h["init_log_alpha"]))

    env.close()
    # same widths: the actor (mean and log-std heads: one 4-wide layer in drivelab), the twins,
    # their targets and the temperature; what the bench's JSON stores and main() asserts
    counts = sac.parameter_counts(_env())
    assert counts["equal"] and counts["drivelab"] == counts["sb3"]
    assert set(counts["drivelab"]) == set(sac.PARTS) and counts["drivelab"]["log_alpha"] == 1
    hidden = h["hidden"][0] * h["hidden"][1] + h["hidden"][1]  # the 256 -> 256 layer
    assert counts["drivelab"]["critics"] > 2 * hidden


def test_the_turns_rates_are_their_learning_phase_ticks_and_pairs_pair_rounds():
    ticks = [(0.0, 0), (1.0, 100), (2.0, 200), (3.0, 250), (10.0, 260), (12.0, 360)]
    turns = [(0.0, 2.0), (2.0, 3.5), (9.5, 12.5), (20.0, 21.0)]
    r = sac.turn_rates(ticks, turns, learning_starts=200)
    assert math.isnan(r[0])  # one tick of it is in the learning phase
    assert r[1] == pytest.approx(50.0) and r[2] == pytest.approx(50.0)
    assert math.isnan(r[3])  # no tick at all

    def run(seed, overall, rounds):
        return {"seed": seed, "learning_steps_per_s": overall, "turn_steps_per_s": rounds}

    runs = {
        "drivelab": [run(0, 60.0, [float("nan"), 60.0, 66.0]), run(1, 66.0, [60.0, 72.0])],
        "sb3_subproc2": [run(1, 55.0, [50.0, 60.0, 61.0]), run(0, 50.0, [40.0, 50.0, 55.0])],
        "sb3": [run(0, 40.0, [40.0])],
    }
    out = sac.like_for_like(runs)
    assert set(out) == {"2 cores"}  # drivelab_1env did not run: no "1 core" pair
    pair = out["2 cores"]
    assert pair["sides"] == ["drivelab", "sb3_subproc2"]
    assert pair["per_run"] == pytest.approx([1.2, 1.2])  # paired by training seed
    # turn r against turn r, NaN turns left out, the longer run's extra turn unpaired
    assert pair["per_round"] == pytest.approx([1.2, 1.2, 1.2, 1.2])
    assert pair["rounds_ci"] == pytest.approx([1.2, 1.2]) and pair["goal"] == sac.GOAL_RATIO


def test_sb3_turns_stop_at_learning_starts_and_measure_the_learning_phase_afresh(tmp_path):
    pytest.importorskip("stable_baselines3", reason='the bench extra: pip install -e ".[bench]"')
    h = {**sac.HYPER, "learning_starts": 150, "batch_size": 32, "hidden": [16, 16]}
    run = sac.SB3Run("sb3", _env(), 420, 0, tmp_path, h)
    done = []
    while not run.done:
        run.run_for(60.0)  # a rate-sized chunk would run to the end at once
        done.append(run.model.num_timesteps)
    # 100 to measure, then the rest of the random phase only, 100 to measure the learning
    # phase's rate, then the remainder (60 s at that rate is more than is left)
    assert done == [100, 150, 250, 420]
    assert run.model._n_updates == 420 - 150
    (tmp_path / "sb3_sac.zip").unlink()


def test_the_sides_are_named_once_with_one_of_each(tmp_path):
    pytest.importorskip("stable_baselines3", reason='the bench extra: pip install -e ".[bench]"')
    for sides in (["sb3", "sb3_subproc2"], ["drivelab", "drivelab_1env"], ["drivelab", "drivelab"]):
        with pytest.raises(SystemExit, match="name each side once"):
            sac.main(["--sides", *sides, "--out", str(tmp_path / "x.json")])
    assert not (tmp_path / "x.json").exists()


class _Recording:
    """An action that depends on the state it is given; remembers every state."""

    def __init__(self):
        self.seen: list[np.ndarray] = []

    def action(self, flat: np.ndarray) -> np.ndarray:
        self.seen.append(np.array(flat))
        return np.tanh(flat[-5:-3] + 0.1 * flat[:2]).astype(np.float32)


class _FakeModule(_Recording):
    """What PolicyAgent reads of a ReinforcementModule."""

    rl = {"action_repeat": 2}
    neighbours = 8

    def eval(self):
        return self

    def add_predictions(self, obs):
        return obs

    def act(self, obs, deterministic=True):
        assert deterministic
        return torch.as_tensor(
            self.action(sac.flat_state({k: v[0].numpy() for k, v in obs.items()}))
        )[None]


class _FakeSB3(_Recording):
    def predict(self, obs, deterministic=False):
        assert deterministic
        return self.action(obs), None


def test_the_sb3_agent_drives_as_drivelabs_policy_agent():
    pytest.importorskip("stable_baselines3", reason='the bench extra: pip install -e ".[bench]"')
    from drivelab.eval.agent import PolicyAgent
    from drivelab.sim.suite import make_env

    module, model = _FakeModule(), _FakeSB3()
    ours, theirs = PolicyAgent(module), sac.SB3Agent(model, action_repeat=2, neighbours=8)
    env = make_env("cut_in")
    env.reset(seed=11)
    ours.reset(env)
    theirs.reset(env)
    steps = 0
    for _ in range(25):  # control steps; both read the same env
        a, b = ours.act(env, {}), theirs.act(env, {})
        np.testing.assert_array_equal(a, b)
        *_, terminated, truncated, _ = env.step(a)
        steps += 1
        if terminated or truncated:
            break
    # the tracks (a predictor's input) were sampled on the same control steps
    np.testing.assert_array_equal(
        ours.state.observe(env)["tracks"], theirs.state.observe(env)["tracks"]
    )
    env.close()
    assert len(model.seen) == len(module.seen) == math.ceil(steps / 2)  # held for 2 steps
    for x, y in zip(module.seen, model.seen, strict=True):
        np.testing.assert_array_equal(x, y)
    # the state moves (ticks and observations follow the env)
    assert not np.array_equal(model.seen[0], model.seen[-1])


def test_highway_fast_trains_sb3_on_stock_highway_fast_v0():
    # env=highway_fast lives in plugin drivelab-highway's config folder, not conf/env
    env = sac.env_config("highway_fast", None)
    assert env["scenarios"] == ["highway_fast"] and env["sb3_env"] == "highway-fast-v0"
    assert sac.env_config("highway_fast", None, "drivelab")["sb3_env"] is None
    assert sac.env_config("straight", None)["sb3_env"] is None  # five scenarios: none
    with pytest.raises(SystemExit, match="wrap no stock"):
        sac.env_config("straight", ["overtake"], "stock")
    stock = sac.make_stock_env("highway-fast-v0", env["action_repeat"])
    cfg = stock.unwrapped.config
    assert (
        cfg["action"]["type"] == "ContinuousAction" and cfg["observation"]["type"] == "Kinematics"
    )
    assert (cfg["simulation_frequency"], cfg["policy_frequency"]) == (10, 5)
    assert stock.observation_space.shape == (5, 5) and stock.action_space.shape == (2,)
    stock.close()


class _FakeStockSB3(_Recording):
    def predict(self, obs, deterministic=False):
        assert deterministic
        self.seen.append(np.array(obs))
        # an action that follows the nearest car's relative position (row 1: x, y)
        return 0.2 * np.tanh(np.array([obs[1, 1] - 0.1, -obs[1, 2]], np.float32)), None


def test_the_stock_agent_sees_what_the_stock_env_returns():
    """In the evaluator, SB3's policy trained on stock highway-fast-v0 reads that env's own
    observation of the highway_fast scenario, every action_repeat control steps: the same
    arrays the stock env gives under the same actions (the two worlds are step for step
    the same: plugins/drivelab-highway/tests)."""
    from drivelab.sim.suite import make_env

    env = make_env("highway_fast", render=False)
    stock = sac.make_stock_env("highway-fast-v0", 2)
    model = _FakeStockSB3()
    obs_config = dict(stock.unwrapped.config["observation"])
    agent = sac.StockSB3Agent(model, action_repeat=2, observation_config=obs_config)
    env.reset(seed=5)
    expected, _ = stock.reset(seed=5)
    agent.reset(env)
    for t in range(40):  # control steps; the stock env steps once per decision
        action = agent.act(env, {})
        if t % 2 == 0:
            np.testing.assert_array_equal(model.seen[-1], expected)
            expected, _, done, cut, _ = stock.step(action)
            assert not (done or cut)
        *_, done, cut, _ = env.step(action)
        assert not (done or cut)
    assert len(model.seen) == 20 and not np.array_equal(model.seen[0], model.seen[-1])
    env.close()
    stock.close()


def _runs(crashes: dict[int, list[int]], seeds=(100, 101, 102)) -> list[dict]:
    return [
        {
            "seed": s,
            "eval": {
                "episodes": [
                    {
                        "scenario": "cut_in",
                        "seed": e,
                        "crashed": bool(c),
                        "success": not c,
                        "driving_score": 0.0 if c else 50.0,
                    }
                    for e, c in zip(seeds, cs, strict=True)
                ]
            },
        }
        for s, cs in crashes.items()
    ]


def test_the_comparison_pairs_episodes_and_refuses_unpaired_ones():
    a = _runs({0: [1, 0, 1]})
    b = _runs({0: [0, 0, 1]})
    out = sac.compare(a, b)
    assert out["crashed"]["mean"] == pytest.approx(1 / 3)
    assert out["crashed"]["n_pairs"] == 3
    assert out["driving_score"]["mean"] == pytest.approx(-50 / 3)
    assert out["crash_table"] == {"both": 1, "only_a": 1, "only_b": 0, "neither": 1}
    # the order episodes come in does not matter, their (scenario, seed) does
    b[0]["eval"]["episodes"].reverse()
    assert sac.compare(a, b)["crashed"]["mean"] == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="different episodes"):
        sac.compare(a, _runs({0: [0, 0, 1]}, seeds=(100, 101, 103)))


def test_rates_split_the_loop_at_learning_starts_and_leave_out_the_pauses():
    ticks = [(0.0, 0), (1.0, 100), (2.0, 200), (4.0, 300)]
    r = sac.rates(ticks, learning_starts=200)
    assert r["env_steps_per_s"] == pytest.approx(75.0)
    assert r["learning_steps_per_s"] == pytest.approx(50.0)
    # paused 1 s inside the learning phase, 1 s half before the loop and half in it
    r = sac.rates(ticks, learning_starts=200, pauses=[(-0.5, 0.5), (2.5, 3.5)])
    assert r["env_steps_per_s"] == pytest.approx(300 / 2.5)
    assert r["learning_steps_per_s"] == pytest.approx(100 / 1.0)


@pytest.mark.slow
def test_quick_run_trains_and_evaluates_both_on_the_same_episodes(tmp_path: Path):
    pytest.importorskip("stable_baselines3", reason='the bench extra: pip install -e ".[bench]"')
    out = tmp_path / "sac.json"
    sac.main(
        [
            "--quick",
            "--scenarios",
            *SCENARIOS,
            "--sides",
            "drivelab",
            "drivelab_1env",
            "sb3",
            "--slice",
            "3",
            "--out",
            str(out),
            "--run-dir",
            str(tmp_path / "runs"),
        ]
    )
    res = json.loads(out.read_text())
    assert set(res) >= {"command", "config", "machine", "runs", "sides", "ratios", "paired"}
    assert res["config"]["env"]["scenarios"] == SCENARIOS
    assert res["config"]["hyper"]["learning_starts"] == 300 and res["config"]["steps"] == 400
    plan = sorted((s, 100_000) for s in SCENARIOS)
    for side in ("drivelab", "drivelab_1env", "sb3"):
        (run,) = res["runs"][side]
        assert run["env_steps"] == 400
        assert run["turns"] >= 2, side  # paused and resumed at least once
        # one update per transition after learning_starts, on both sides
        assert abs(run["updates"] - (400 - 300)) <= 2, (side, run["updates"])
        assert sorted((e["scenario"], e["seed"]) for e in run["eval"]["episodes"]) == plan
        for k in sac.SPEEDS:
            assert math.isfinite(run[k]) and run[k] > 0, (side, k)
        ev = run["eval"]
        assert ev["crash_rate"] == pytest.approx(np.mean([e["crashed"] for e in ev["episodes"]]))
    runs = tmp_path / "runs"
    assert (runs / res["runs"]["drivelab"][0]["ckpt"]).is_file()
    assert (runs / res["runs"]["sb3"][0]["sb3_model"]).is_file()
    assert str(runs) not in out.read_text()  # no temp paths in the JSON
    r = res["ratios"]["drivelab/sb3"]
    s = res["sides"]
    assert r["env_steps_per_s"] == pytest.approx(
        s["drivelab"]["env_steps_per_s"] / s["sb3"]["env_steps_per_s"]
    )
    c = res["paired"]["drivelab-sb3"]["crashed"]
    assert c["n_pairs"] == len(plan)
    assert c["mean"] == pytest.approx(s["drivelab"]["crash_rate"] - s["sb3"]["crash_rate"])
    # what was compared, stored: the networks (equal), the recipe, the precision, the costs
    cfg = res["config"]
    assert cfg["parameters"]["equal"] and cfg["matmul_precision"] == "highest"
    assert cfg["sb3_kwargs"]["sb3"]["gradient_steps"] == 1
    costs = res["costs"]
    e, u = costs["transition_ms"], costs["update_ms"]
    assert costs["bounds"]["1 core"] == pytest.approx((e + u["sb3"]) / (e + u["drivelab"]))
    assert set(res["like_for_like"]) == {"1 core"}  # drivelab_1env against sb3
    assert res["like_for_like"]["1 core"]["per_run"] == [
        pytest.approx(
            res["runs"]["drivelab_1env"][0]["learning_steps_per_s"]
            / res["runs"]["sb3"][0]["learning_steps_per_s"]
        )
    ]


@pytest.mark.slow
def test_quick_run_on_highway_fast_trains_sb3_on_the_stock_env(tmp_path: Path):
    pytest.importorskip("stable_baselines3", reason='the bench extra: pip install -e ".[bench]"')
    out = tmp_path / "sac.json"
    args = ["--quick", "--env", "highway_fast", "--slice", "3", "--out", str(out)]
    args += ["--sides", "drivelab", "sb3"]
    sac.main([*args, "--run-dir", str(tmp_path / "runs")])
    res = json.loads(out.read_text())
    assert res["config"]["env"]["sb3_env"] == "highway-fast-v0"
    from stable_baselines3 import SAC

    (run,) = res["runs"]["sb3"]
    model = SAC.load(tmp_path / "runs" / run["sb3_model"], device="cpu")
    assert model.observation_space.shape == (5, 5)  # stock Kinematics, not drivelab's state
    for side in ("drivelab", "sb3"):
        (run,) = res["runs"][side]
        assert run["env_steps"] == 400 and abs(run["updates"] - 100) <= 2, side
        (episode,) = run["eval"]["episodes"]  # both driven on the same highway_fast episode
        assert (episode["scenario"], episode["seed"]) == ("highway_fast", 100_000)
    assert res["paired"]["drivelab-sb3"]["crashed"]["n_pairs"] == 1
