"""Think2Drive in the RL module: the sequence replay, recurrent acting, the errors, and a tiny
real run (plugins/drivelab-dreamer; the equations are in tests/test_dreamer.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from drivelab.config.checks import ConfigError
from drivelab.rl.buffer import SequenceReplay
from drivelab.testing import cli_runner

SMOKE = ("experiment=think2drive/dreamer", "scale=smoke", "logger=csv", "workers=1")


def fill(buf: SequenceReplay, steps: int, envs: int, terminal_at: set[int] = frozenset()):
    """Each env's step k stores obs value 100*env + k; one episode per env, first at k=0."""
    for k in range(steps):
        env = torch.arange(envs)
        obs = {"x": (100 * env + k).float()[:, None]}
        buf.add(
            env, obs, torch.full((envs, 2), float(k)), torch.full((envs,), float(k)),
            torch.tensor([k in terminal_at] * envs), torch.tensor([k == 0] * envs),
        )  # fmt: skip


def test_sequence_windows_are_consecutive_steps_of_one_env_and_start_the_state():
    torch.manual_seed(0)
    buf = SequenceReplay(capacity=200, batch_size=64, sequence_length=6, num_envs=2)
    fill(buf, 40, 2)
    batch = buf.sample()
    x = batch["obs"]["x"][..., 0]
    assert x.shape == (64, 6)
    assert torch.equal(x[:, 1:] - x[:, :-1], torch.ones(64, 5))  # consecutive, one env
    assert torch.equal(batch["reward"], x % 100)  # fields stay aligned with their step
    assert batch["first"][:, 0].all() and not batch["first"][:, 1:].any()


def test_sequence_replay_wraps_per_env_and_keeps_the_newest():
    buf = SequenceReplay(capacity=20, batch_size=256, sequence_length=4, num_envs=2)
    fill(buf, 25, 2)  # 10 slots per env: steps 15..24 remain
    x = buf.sample()["obs"]["x"][..., 0] % 100
    assert x.min() >= 15 and x.max() == 24
    assert torch.equal(x[:, 1:] - x[:, :-1], torch.ones(256, 3))


def test_termination_priority_draws_windows_ending_near_terminals():
    torch.manual_seed(0)
    uniform = SequenceReplay(capacity=400, batch_size=400, sequence_length=8, num_envs=1)
    prior = SequenceReplay(400, 400, 8, 1, priority=0.5)
    for buf in (uniform, prior):
        fill(buf, 300, 1, terminal_at={150})
    hit_u = uniform.sample()["terminal"].any(1).float().mean()
    batch = prior.sample()
    hit_p = batch["terminal"].any(1).float().mean()
    assert hit_u < 0.1 and hit_p >= 0.5  # half the batch is drawn around the terminal
    ends = batch["terminal"][200:].float().argmax(1)
    assert (ends >= 8 - 8 // 4).all()  # in the window's last quarter


def test_sequence_replay_state_roundtrip_and_small_capacity_error():
    buf = SequenceReplay(capacity=60, batch_size=4, sequence_length=5, num_envs=2)
    fill(buf, 13, 2)
    again = SequenceReplay(capacity=60, batch_size=4, sequence_length=5, num_envs=2)
    again.load_state_dict(buf.state_dict())
    assert torch.equal(again.count, buf.count) and again.added == buf.added
    assert all(torch.equal(again.data[k], buf.data[k]) for k in buf.data)
    with pytest.raises(ConfigError, match="fewer than one sequence"):
        SequenceReplay(capacity=8, batch_size=4, sequence_length=5, num_envs=2)


def test_a_bev_dreamer_on_an_env_without_bev_is_refused(tmp_path, monkeypatch, capfd):
    from drivelab.commands.rl import main

    with cli_runner(monkeypatch, capfd) as run:
        code, out = run(main, *SMOKE, "env=straight", f"hydra.run.dir={tmp_path / 'run'}")
    assert code == 2, out[-2000:]
    assert "reads ['bev', 'ego_history']" in out and "env=think2drive" in out
    assert not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.parametrize(
    "override, message",
    [
        ("model.planner.imagination_horizon=0", "imagination_horizon=0"),
        ("model.planner.actions=[[0.0,0.0],[1.5,0.0]]", "in [-1, 1]"),
        ("env.state.bev.size=24", "4 * 2^k"),
    ],
)
def test_bad_dreamer_arguments_exit_2_before_training(
    tmp_path, monkeypatch, capfd, override, message
):
    from drivelab.commands.rl import main

    with cli_runner(monkeypatch, capfd) as run:
        code, out = run(main, *SMOKE, f"hydra.run.dir={tmp_path / 'run'}", override)
    assert code == 2, out[-2000:]
    assert message in out
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_tiny_dreamer_trains_in_seconds_and_drives_with_its_belief(tmp_path):
    """A real run at smoke: env interaction, sequence replay, world-model and actor-critic
    steps, the checkpoint, then the evaluator driving it with a state per episode."""
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "drivelab.rl", *SMOKE, f"hydra.run.dir={run_dir}",
           "env.scenarios=[hard_brake]", "eval.episodes_per_scenario=1"]  # fmt: skip
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["env_steps"] >= 200 and metrics["updates"] > 0
    ckpt = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True)
    assert ckpt["grad_updates"] == metrics["updates"]
    log = (run_dir / "csv" / "metrics.csv").read_text().splitlines()[0]
    assert "rl/grad_steps_per_s" in log and "train/imagined_return" in log
    result = json.loads((run_dir / "result.json").read_text())
    assert result["planner"] == "dreamer" and result["episodes"]
    assert "weighted_driving_score" in result["overall"]
    replay = torch.load(run_dir / "checkpoints" / "replay.pt", weights_only=True)
    assert replay["data/obs/bev"].dtype == torch.uint8
    # Fig. 2 from the checkpoint: real and imagined rows for the episodes it found
    from drivelab_dreamer.figures import figure_imagine

    out = figure_imagine(str(run_dir / "checkpoints" / "last.ckpt"), tmp_path / "fig2.png",
                         context=3, steps=10, every=5, tries=2)  # fmt: skip
    assert out.is_file() and out.stat().st_size > 1000
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["context"] == 3 and meta["episodes"]


def test_bricks_figure_reads_each_jobs_training_curve(tmp_path):
    from drivelab_dreamer.figures import bricks_curves, figure_bricks

    for job, rates in {"all": [0.0, 0.5, 0.8], "no_reset": [0.0, 0.2, 0.4]}.items():
        d = tmp_path / job / "csv"
        d.mkdir(parents=True)
        lines = ["rl/env_steps,rl/episode_success,train/kl"]
        lines += [f"{1000 * (i + 1)},{r},1.0" for i, r in enumerate(rates)] + ["4000,,2.0"]
        (d / "metrics.csv").write_text("\n".join(lines) + "\n")
    df = bricks_curves(tmp_path)
    assert sorted(df["job"].unique()) == ["all", "no_reset"] and len(df) == 6
    assert df[df.job == "no_reset"]["success_rate"].tolist() == [0.0, 0.2, 0.4]
    out = figure_bricks(tmp_path, tmp_path / "fig" / "bricks.png")
    assert out.is_file() and (tmp_path / "fig" / "bricks.csv").is_file()


def test_policy_agent_keeps_one_belief_per_episode(tmp_path):
    from drivelab.config import compose
    from drivelab.eval.agent import PolicyAgent
    from drivelab.sim.suite import make_env
    from drivelab.training.reinforcement import ReinforcementModule

    cfg = compose(["experiment=think2drive/dreamer", "scale=smoke"], config_name="rl")
    from drivelab.commands.rl import build_module

    module = build_module(cfg)
    assert isinstance(module, ReinforcementModule) and module.sequences
    agent = PolicyAgent(module)
    env = make_env("hard_brake", render=False)
    seen = []
    for _ in range(2):
        env.reset(seed=3)
        agent.reset(env)
        assert agent.memory is None
        for _ in range(5):
            a = agent.act(env, {})
            env.step(a)
        seen.append(agent.memory["h"].clone())
        assert agent.memory is not None
    env.close()
    # the same seed and weights give the same belief: the second episode started afresh
    assert torch.allclose(seen[0], seen[1])
    assert np.all(np.abs(a) <= 1.0)


def test_policy_agents_in_lockstep_keep_their_own_beliefs():
    """Three Dreamer agents, the third joining 3 steps late, in one batched decision per step:
    each keeps its own belief and acts as it does alone (an argmax over the action table)."""
    from drivelab.commands.rl import build_module
    from drivelab.config import compose
    from drivelab.eval.agent import PolicyAgent
    from drivelab.sim.suite import make_env

    torch.manual_seed(0)
    module = build_module(
        compose(["experiment=think2drive/dreamer", "scale=smoke"], config_name="rl")
    )
    runs, beliefs = [], []
    for batched in (True, False):
        agents = [PolicyAgent(module) for _ in range(3)]
        envs = [make_env(s, render=False) for s in ("overtake", "hard_brake", "cut_in")]
        actions = np.full((10, 3, 2), np.nan, np.float32)
        for t in range(10):
            for i in [0, 1] if t == 0 else [2] if t == 3 else []:
                envs[i].reset(seed=5 + i)
                agents[i].reset(envs[i])
            ids = [i for i in range(3) if i != 2 or t >= 3]
            if batched:
                out = PolicyAgent.act_batch(
                    [agents[i] for i in ids], [envs[i] for i in ids], [{}] * 3
                )
            else:
                out = [agents[i].act(envs[i], {}) for i in ids]
            for i, action in zip(ids, out, strict=True):
                actions[t, i] = action
                envs[i].step(action)
        for env in envs:
            env.close()
        runs.append(actions)
        beliefs.append([a.memory["h"] for a in agents])
    np.testing.assert_array_equal(runs[0], runs[1])
    for together, alone in zip(*beliefs, strict=True):
        assert together.shape == alone.shape == (1, together.shape[1])
        torch.testing.assert_close(together, alone, rtol=0, atol=1e-5)


@pytest.mark.slow  # two study jobs (Dreamer and SAC, seed 0, smoke) and the report: ~1 min
def test_study_jobs_and_the_report_compare_dreamer_with_sac(tmp_path):
    import pandas as pd

    from drivelab.testing import REPO, read_json, run_cli, run_report

    sweep = REPO / "sweeps" / "think2drive.yaml"
    proc = run_cli(
        [
            "-m", "drivelab.rl", "--config-dir", str(REPO / "sweeps"), "--config-name",
            "think2drive", "scale=smoke", "hydra.sweeper.params.seed=0", "logger=csv",
            "hydra.launcher.n_jobs=1",
            "workers=1",
        ],
        cwd=tmp_path, timeout=900, env={"DRIVELAB_ROOT": str(tmp_path)},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = tmp_path / "outputs" / "sweeps" / "think2drive-smoke"
    for exp in ("dreamer", "sac"):
        result = read_json(runs / "think2drive" / exp / "seed_0" / "result.json")
        assert result["experiment"] == f"think2drive/{exp}"
        assert result["train"]["train_seconds"] > 0
    rep = run_report(sweep, runs, tmp_path)
    assert rep.returncode == 0, rep.stderr[-3000:]
    table = pd.read_csv(tmp_path / "results" / "think2drive" / "table1.csv")
    assert {"main_road_merge_mean", "speed_limit_mean", "wds_mean", "ds_mean"} <= set(table.columns)
    dreamer = table[table["model"].str.startswith("Think2Drive")].iloc[0]
    assert dreamer["paper_ds"] == pytest.approx(83.8)
