"""The RL module: the state, the env wrapper, the checks, a smoke run end to end, resume."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from drivelab.errors import CompositionError
from drivelab.rl.envs import DrivingEnv
from drivelab.rl.observation import StateBuilder
from drivelab.schema import NEIGHBOUR_SCALE, TRACK_IN, TRACK_STEPS
from drivelab.sim.suite import make_env
from drivelab.testing import cli_runner, run_cli

SMOKE = ("scale=smoke", "logger=csv", "env.scenarios=[overtake]", "workers=1")
KINEMATICS = {"name": "kinematics", "neighbours": 4, "predictions": False, "hidden": 0}
SAC = {"name": "sac", "in_dim": 20, "goal_dim": 5, "ego_dim": 5, "hidden": [8], "batch_size": 8}
RL = {"neighbours": 4, "action_repeat": 2, "scenarios": ["overtake"]}


# --------------------------------------------------------------------------- the state


def test_state_is_in_the_ego_frame_and_inside_the_region_of_interest():
    env = make_env("cut_in", render=False)
    env.reset(seed=3)
    builder = StateBuilder(neighbours=6, roi=(4.0, 70.0))
    builder.reset(env)
    for _ in range(2 * TRACK_STEPS * TRACK_IN):
        env.step(np.array([0.0, 0.0], np.float32))
        builder.tick(env)
    state = builder.observe(env)
    nb = state["neighbours"]
    present = nb[:, 0] > 0
    assert present.any()
    xy = nb[present, 1:3] * np.asarray(NEIGHBOUR_SCALE[:2])
    assert (np.abs(xy[:, 1]) <= 4.0 + 1e-4).all() and (np.abs(xy[:, 0]) <= 70.0 + 1e-4).all()
    dist = np.hypot(xy[:, 0], xy[:, 1])
    assert (np.diff(dist) >= -1e-4).all()  # nearest first
    ego = env.unwrapped.vehicle
    track = state["tracks"][0]  # the ego's own, ending at the last sample (this step)
    np.testing.assert_allclose(track[-1], [0.0, 0.0, ego.speed, 0.0], atol=1e-3)
    # one sample every TRACK_STEPS control steps: consecutive positions differ by v * dt
    step = np.diff(track[:, 0])
    np.testing.assert_allclose(step, track[1:, 2] * TRACK_STEPS * 0.1, rtol=0.1, atol=0.05)
    # rows past the present neighbours are zero
    assert not state["tracks"][1 + present.sum() :].any()
    env.close()


def test_tracks_are_back_extrapolated_at_an_episode_start():
    env = make_env("overtake", render=False)
    env.reset(seed=0)
    builder = StateBuilder(neighbours=4)
    builder.reset(env)
    track = builder.observe(env)["tracks"][0]
    v = env.unwrapped.vehicle.speed
    np.testing.assert_allclose(
        track[:, 0], v * TRACK_STEPS * 0.1 * np.arange(-TRACK_IN + 1, 1), atol=1e-3
    )
    env.close()


def test_driving_env_holds_the_action_and_sums_the_reward():
    env = DrivingEnv(["overtake"], action_repeat=3, neighbours=4)
    obs, _ = env.reset(seed=5)
    ref = make_env("overtake", render=False)
    ref.reset(seed=int(np.random.default_rng(5).integers(2**31 - 1)))  # DrivingEnv's draw
    action = np.array([0.3, 0.0], np.float32)
    _, reward, *_ = env.step(action)
    expected = sum(float(ref.step(action)[1]) for _ in range(3))
    assert reward == pytest.approx(expected)
    assert env.env.unwrapped.time == pytest.approx(ref.unwrapped.time)
    assert set(obs) == {"ego", "goal", "neighbours", "tracks"}
    env.close()
    ref.close()


# --------------------------------------------------------------------------- the checks


def test_an_imitation_planner_under_the_rl_module_is_refused():
    from drivelab.training.reinforcement import ReinforcementModule

    mlp = {"name": "mlp", "in_dim": 20, "goal_dim": 5, "ego_dim": 5, "horizon": 4}
    model = {"encoder": KINEMATICS, "temporal": {"name": "none", "dim": 20}, "planner": mlp}
    with pytest.raises(CompositionError, match="imitation planner.*drivelab.train"):
        ReinforcementModule(model=model, rl=RL)


def test_an_acting_planner_under_imitation_is_refused():
    from drivelab.contracts import DataSpec
    from drivelab.model import build_model

    spec = DataSpec(image_channels=3, image_size=(32, 32), ego_dim=5, goal_dim=5, horizon=4,
                    history=0)  # fmt: skip
    model = {
        "encoder": {"name": "cnn", "in_channels": 3, "ego_dim": 5, "out_dim": 16},
        "temporal": {"name": "none", "dim": 16},
        "planner": {**SAC, "in_dim": 16},
        "losses": [{"name": "waypoint_l1"}],
    }
    with pytest.raises(CompositionError, match="produces actions.*drivelab.rl"):
        build_model(model, spec)


def test_an_encoder_reading_a_field_the_env_lacks_is_refused():
    from drivelab.training.reinforcement import ReinforcementModule

    model = {
        "encoder": {**KINEMATICS, "predictions": True},
        "temporal": {"name": "none", "dim": 100},
        "planner": {**SAC, "in_dim": 100},
    }
    with pytest.raises(CompositionError, match=r"reads \['predictions'\].*rl.predictor.ckpt"):
        ReinforcementModule(model=model, rl=RL)


def test_width_mismatch_names_both_sides():
    from drivelab.training.reinforcement import ReinforcementModule

    model = {"encoder": KINEMATICS, "temporal": {"name": "none", "dim": 21}, "planner": SAC}
    with pytest.raises(CompositionError, match="encoder out_dim=20 but temporal in_dim=21"):
        ReinforcementModule(model=model, rl=RL)


@pytest.mark.parametrize(
    "override, message",
    [
        ("rl.buffer_size=16", "rl.buffer_size=16 is smaller than the planner's batch"),
        ("model.encoder.predictions=true", "reads ['predictions']"),
        ("env.scenarios=[overtak]", "overtake"),
    ],
)
def test_cli_errors_before_training(tmp_path, monkeypatch, capfd, override, message):
    from drivelab.commands.rl import main

    with cli_runner(monkeypatch, capfd) as run:
        code, out = run(main, *SMOKE, f"hydra.run.dir={tmp_path / 'run'}", override)
    assert code == 2, out[-2000:]
    assert message in out
    assert not (tmp_path / "run" / "checkpoints").exists()


# --------------------------------------------------------------------------- end to end


def rl(run_dir: Path, *args: str, run=run_cli) -> subprocess.CompletedProcess:
    """``python -m drivelab.rl`` at smoke in ``run_dir``, by ``run`` (a fresh interpreter
    unless given ``run_here``)."""
    return run(["-m", "drivelab.rl", *SMOKE, f"hydra.run.dir={run_dir}", *args], run_dir.parent)


def test_smoke_run_trains_checkpoints_and_drives_through_the_evaluator(tmp_path, run_here):
    run_dir = tmp_path / "run"
    proc = rl(run_dir, "eval.episodes_per_scenario=1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["env_steps"] == 240 and metrics["updates"] > 0
    assert json.loads((run_dir / "status.json").read_text())["status"] == "succeeded"
    assert list((run_dir / "csv").rglob("metrics.csv"))
    ckpt = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True)
    assert ckpt["env_steps"] == 240 and "rl" in ckpt["hyper_parameters"]
    report = json.loads((run_dir / "eval.json").read_text())
    assert {"avg_reward", "avg_time", "crash_rate", "success_rate", "driving_score"} <= set(
        report["overall"]
    )
    result = json.loads((run_dir / "result.json").read_text())
    assert result["planner"] == "sac" and result["episodes"]

    # the same checkpoint through the evaluator's own command
    ev = subprocess.run(
        [
            sys.executable, "-m", "drivelab.evaluate", "scale=smoke", "agent=checkpoint",
            f"ckpt={run_dir / 'checkpoints' / 'last.ckpt'}", "eval.scenarios=[overtake]",
            "episodes=1", "workers=1", f"hydra.run.dir={tmp_path / 'ev'}",
        ],
        cwd=tmp_path, capture_output=True, text=True,
    )  # fmt: skip
    assert ev.returncode == 0, ev.stderr[-3000:]
    again = json.loads((tmp_path / "ev" / "eval.json").read_text())
    assert again["overall"]["avg_reward"] == pytest.approx(report["overall"]["avg_reward"])

    # a finished run started again is skipped, not retrained
    proc = rl(run_dir, "eval.episodes_per_scenario=1", run=run_here)
    assert proc.returncode == 0 and "skipping" in proc.stdout + proc.stderr


def test_sigkilled_run_resumes_with_its_replay(tmp_path, run_here):
    run_dir = tmp_path / "run"
    args = ("rl.env_steps=720", "evaluate=false", "rl.steps_per_epoch=30")
    cmd = [sys.executable, "-m", "drivelab.rl", *SMOKE, f"hydra.run.dir={run_dir}", *args]
    child = subprocess.Popen(
        cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    last, replay = run_dir / "checkpoints" / "last.ckpt", run_dir / "checkpoints" / "replay.pt"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and child.poll() is None:
        try:
            if torch.load(last, weights_only=True)["env_steps"] > 0 and replay.is_file():
                break
        except (OSError, RuntimeError, EOFError, KeyError):  # absent or being written
            pass
        time.sleep(0.1)
    assert child.poll() is None, "training finished before it could be killed"
    child.send_signal(signal.SIGKILL)
    child.wait()
    killed_at = torch.load(last, weights_only=True)["env_steps"]
    stored = torch.load(replay, weights_only=True)["size"]
    assert 0 < killed_at < 720 and stored == killed_at
    assert not (run_dir / "metrics.json").exists()
    proc = rl(run_dir, *args, run=run_here)  # the resume in this process
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["resumed"] and metrics["env_steps"] == 720
    assert torch.load(replay, weights_only=True)["size"] == 720
    # the rate is over both parts' training time, not the resumed part's wall time alone
    assert metrics["env_steps_per_s"] == pytest.approx(720 / metrics["train_seconds"], rel=0.02)
