"""STF-SAC end to end at scale=smoke: a trajectory predictor's forecasts in the SAC state, the
policy's checkpoint carrying the predictor, and one job of the study sweep through its report."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import torch

from drivelab.compose import build_component
from drivelab.testing import REPO, read_json, run_cli, run_report

TINY_STF = {"name": "stf", "encoder_dim": 8, "lstm_dim": 8}


def predictor_ckpt(path: Path) -> Path:
    """An (untrained) STF predictor saved as `make stf-predictor` saves one."""
    torch.manual_seed(0)
    model = build_component("predictor", dict(TINY_STF))
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {"state_dict": model.state_dict(), "hyper_parameters": {"predictor": TINY_STF}}, path
    )
    return path


def test_predictions_come_from_the_predictor_and_absent_rows_are_zero():
    from drivelab.training.reinforcement import ReinforcementModule

    m = 3
    model = {
        "encoder": {"name": "kinematics", "neighbours": m, "predictions": True},
        "temporal": {"name": "none", "dim": m * 25},
        "planner": {"name": "sac", "in_dim": m * 25, "goal_dim": 5, "ego_dim": 5, "hidden": [8]},
    }
    module = ReinforcementModule(
        model=model, rl={"neighbours": m, "scenarios": ["overtake"]}, predictor=TINY_STF
    )
    torch.manual_seed(1)
    obs = {
        "neighbours": torch.tensor(
            [[[1.0, 0.2, 0.0, 0.5, 0.0], [1.0, -0.2, 0.1, 0.5, 0], [0] * 5]]
        ),
        "tracks": torch.randn(1, m + 1, 10, 4),
        "ego": torch.zeros(1, 5),
        "goal": torch.zeros(1, 5),
    }
    out = module.add_predictions(obs)["predictions"]
    present = torch.tensor([True, True, True, False])
    with torch.no_grad():
        expected = module.predictor(obs["tracks"], present[None])
    torch.testing.assert_close(out[0, :3], expected[0, :3])
    assert not out[0, 3].any() and out[0, :3].abs().sum() > 0
    # the encoder reads them: other forecasts, another action
    ctx = module.features({**obs, "predictions": out})[0]
    ctx2 = module.features({**obs, "predictions": out + 1.0})[0]
    assert not torch.allclose(ctx, ctx2)


def test_stf_sac_trains_with_forecasts_and_its_checkpoint_carries_the_predictor(tmp_path, run_here):
    ckpt = predictor_ckpt(tmp_path / "predictor" / "predictor.ckpt")
    run = tmp_path / "run"
    args = [
        "-m", "drivelab.rl", "scale=smoke", "env=stf_highway", "experiment=stf_sac/stf",
        f"rl.predictor.ckpt={ckpt}", "logger=csv", "workers=1", f"hydra.run.dir={run}",
        "evaluate=false", "rl.env_steps=120",  # driven below by the evaluator itself
    ]  # fmt: skip
    proc = run_cli(args, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert read_json(run / "metrics.json")["predictor"] == "stf"
    state = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    weights = state["state_dict"]
    assert any(k.startswith("predictor.") for k in weights)
    assert state["hyper_parameters"]["predictor"]["name"] == "stf"
    replay = torch.load(run / "checkpoints" / "replay.pt", weights_only=True)
    assert replay["data/obs/predictions"].abs().sum() > 0
    # the policy drives without the predictor's own file: its weights ride in the checkpoint
    ckpt.unlink()
    ev = run_here(
        [
            "-m", "drivelab.evaluate", "scale=smoke", "agent=checkpoint",
            f"ckpt={run / 'checkpoints' / 'last.ckpt'}", "eval.scenarios=[stf_highway]",
            "episodes=1", "workers=1", f"hydra.run.dir={tmp_path / 'ev'}",
        ],
        cwd=tmp_path, timeout=600,
    )  # fmt: skip
    assert ev.returncode == 0, ev.stderr[-3000:]
    assert read_json(tmp_path / "ev" / "eval.json")["overall"]["episodes"] == 1


def test_a_missing_predictor_checkpoint_is_named_before_training(tmp_path, monkeypatch, capfd):
    from drivelab.commands.rl import main
    from drivelab.testing import cli_runner

    with cli_runner(monkeypatch, capfd) as run:
        code, out = run(
            main, "scale=smoke", "env=stf_highway", "experiment=stf_sac/stf",
            f"rl.predictor.ckpt={tmp_path}/nope.ckpt", f"hydra.run.dir={tmp_path / 'run'}",
        )  # fmt: skip
    assert code == 2
    assert "nope.ckpt does not exist" in out


@pytest.mark.slow  # one study job (train + 1 episode) and the report: ~40 s on 2 cores
@pytest.mark.parametrize("env", ["stf_highway"])
def test_one_study_job_and_the_report_with_the_papers_rows(tmp_path, env):
    sweep = REPO / "sweeps" / "stf_sac.yaml"
    proc = run_cli(
        [
            "-m", "drivelab.rl", "--config-dir", str(REPO / "sweeps"), "--config-name", "stf_sac",
            "scale=smoke", "hydra.sweeper.params.experiment=stf_sac/none",
            f"hydra.sweeper.params.env={env}", "hydra.sweeper.params.seed=0", "logger=csv",
        ],
        cwd=tmp_path, timeout=600, env={"DRIVELAB_ROOT": str(tmp_path)},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = tmp_path / "outputs" / "sweeps" / "stf_sac-smoke"
    result = read_json(runs / env / "stf_sac" / "none" / "seed_0" / "result.json")
    assert result["experiment"] == "stf_sac/none" and result["overrides"]["env"] == env
    rep = run_report(sweep, runs, tmp_path)
    assert rep.returncode == 0, rep.stderr[-3000:]
    table = pd.read_csv(tmp_path / "results" / "stf_sac" / "highway.csv")
    assert {"success_mean", "crash_mean", "overtime_mean", "reward_mean", "time_mean"} <= set(
        table.columns
    )
    ours = table[table["model"] == "STF-SAC (ours)"].iloc[0]
    assert ours["paper_success"] == 100 and ours["paper_reward"] == pytest.approx(654.29)
    none = table[table["model"].str.startswith("SAC, no predictor")].iloc[0]
    ep = result["per_scenario"][env]
    assert none["success_mean"] == pytest.approx(100 * ep["success_rate"])
    assert none["time_mean"] == pytest.approx(ep["avg_time"])
