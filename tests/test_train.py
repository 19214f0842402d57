"""End-to-end training through the CLI at scale=smoke: metrics.json, checkpoints, resume."""

from __future__ import annotations

import functools
import math
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch

from drivelab.contracts import DataSpec
from drivelab.errors import DataError
from drivelab.training.checkpoint import load_checkpoint, load_model

from conftest import REPO, read_json, run_cli, train

VAL_KEYS = ("val/loss", "val/ade", "val/fde", "val/waypoint_l1", "val/l2_1", "val/l2_4")


def test_smoke_run_writes_metrics_and_checkpoints(smoke_run):
    metrics = read_json(smoke_run / "metrics.json")
    for key in (*VAL_KEYS, "seed", "config_hash", "git_rev", "wall_time_s"):
        assert key in metrics, key
    assert all(math.isfinite(metrics[k]) for k in VAL_KEYS)
    assert metrics["seed"] == 0 and metrics["epochs"] == 4 and not metrics["resumed"]
    assert len(metrics["config_hash"]) == 12 and metrics["wall_time_s"] > 0
    assert read_json(smoke_run / "status.json")["status"] == "succeeded"
    assert (smoke_run / "checkpoints" / "last.ckpt").is_file()
    assert (smoke_run / "checkpoints" / "best.ckpt").is_file()
    assert (smoke_run / "csv" / "metrics.csv").is_file()


def test_training_reduces_the_loss(smoke_run):
    """The training loss falls well below its starting value within the smoke run."""
    import pandas as pd

    log = pd.read_csv(smoke_run / "csv" / "metrics.csv")
    steps = log["train/loss_step"].dropna().to_numpy()
    assert steps[-4:].mean() < 0.6 * steps[:4].mean()


def test_checkpoint_loads_weights_only_and_rebuilds_the_model(smoke_run):
    ckpt = torch.load(smoke_run / "checkpoints" / "last.ckpt", weights_only=True)
    assert set(ckpt["hyper_parameters"]) == {"model", "spec", "optimizer"}
    module = load_model(smoke_run / "checkpoints" / "last.ckpt")
    spec = DataSpec(
        **{
            **ckpt["hyper_parameters"]["spec"],
            "image_size": tuple(ckpt["hyper_parameters"]["spec"]["image_size"]),
        }
    )
    batch = spec.example_batch(3)
    with torch.no_grad():
        wp = module(batch)["waypoints"]
    assert wp.shape == (3, spec.horizon, 2)
    key = next(k for k in ckpt["state_dict"] if k.endswith("weight"))
    assert torch.equal(module.state_dict()[key], ckpt["state_dict"][key])


def test_same_command_twice_gives_the_same_numbers(smoke_run, tmp_path):
    again = tmp_path / "again"
    # a fresh interpreter (another hash seed than the warm one smoke_run came from): numbers
    # that hung on set or dict order would differ here
    proc = train(again, run=functools.partial(run_cli, fresh=True))
    assert proc.returncode == 0, proc.stderr[-3000:]
    a, b = read_json(smoke_run / "metrics.json"), read_json(again / "metrics.json")
    for key in (*VAL_KEYS, "config_hash", "seed"):
        assert a[key] == b[key], key


@pytest.mark.slow  # > 10 s: the default suite stays under 10 min on 2 cores
def test_another_seed_gives_other_numbers(smoke_run, tmp_path):
    proc = train(tmp_path / "seed1", "seed=1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    a, b = read_json(smoke_run / "metrics.json"), read_json(tmp_path / "seed1" / "metrics.json")
    assert a["val/loss"] != b["val/loss"] and a["config_hash"] != b["config_hash"]


def test_truncated_checkpoint_is_named_and_nothing_is_lost(smoke_run, tmp_path, run_here):
    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run, run_dir)
    last = run_dir / "checkpoints" / "last.ckpt"
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match="truncated, corrupt"):
        load_checkpoint(last)
    proc = train(run_dir, run=run_here)
    assert proc.returncode == 2
    assert "last.ckpt" in proc.stderr and "truncated" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert (run_dir / "checkpoints" / "best.ckpt").is_file()  # the other checkpoint survives
    assert read_json(run_dir / "status.json")["status"] == "failed"


def test_rerun_in_a_finished_run_dir_resumes_and_keeps_the_numbers(smoke_run, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run, run_dir)
    proc = train(run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    a, b = read_json(smoke_run / "metrics.json"), read_json(run_dir / "metrics.json")
    assert b["resumed"] and b["epochs"] == a["epochs"]
    for key in VAL_KEYS:
        assert a[key] == pytest.approx(b[key], rel=1e-6), key


def test_other_config_in_the_same_run_dir_is_refused(smoke_run, tmp_path, run_here):
    run_dir = tmp_path / "run"
    shutil.copytree(smoke_run, run_dir)
    proc = train(run_dir, "model.optimizer.lr=0.01", run=run_here)
    assert proc.returncode == 2
    assert "different config" in proc.stderr and "resume=false" in proc.stderr
    assert read_json(run_dir / "metrics.json") == read_json(smoke_run / "metrics.json")


#: 2 training steps per epoch: 40 epochs leave time to kill the run, and resuming is quick
SHORT_EPOCHS = ("data.source.train_windows=32", "data.source.val_windows=16")


def test_killed_run_resumes_from_last_checkpoint(tmp_path, run_here):
    run_dir = tmp_path / "run"
    args = [
        sys.executable,
        "-m",
        "drivelab.train",
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        "trainer.max_epochs=40",
        "torch_threads=1",  # 2 threads beside other work spin: the same test, 3x the time
        *SHORT_EPOCHS,
        f"hydra.run.dir={run_dir}",
    ]
    proc = subprocess.Popen(
        args, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    last = run_dir / "checkpoints" / "last.ckpt"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if last.is_file() and torch.load(last, weights_only=True)["epoch"] >= 1:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "training finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (run_dir / "metrics.json").exists()
    assert read_json(run_dir / "status.json")["status"] == "running"
    killed_at = torch.load(last, weights_only=True)["epoch"]
    # the kill is a real process's; the resume runs here (no interpreter start to pay for)
    done = train(run_dir, "trainer.max_epochs=40", "torch_threads=1", *SHORT_EPOCHS, run=run_here)
    assert done.returncode == 0, done.stderr[-3000:]
    metrics = read_json(run_dir / "metrics.json")
    assert metrics["resumed"] and metrics["epochs"] == 40 and killed_at < 40


def test_sweep_failing_job_keeps_the_others(tmp_path):
    sweep_dir = tmp_path / "sweep"
    proc = run_cli(
        [
            "-m",
            "drivelab.train",
            "-m",
            "hydra/launcher=joblib",
            "hydra.launcher.n_jobs=2",
            "scale=smoke",
            "data=synthetic",
            "logger=csv",
            "torch_threads=1",
            "model.planner.layers=1,0",
            f"hydra.sweep.dir={sweep_dir}",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode != 0
    ok, failed = sweep_dir / "0", sweep_dir / "1"
    assert math.isfinite(read_json(ok / "metrics.json")["val/loss"])
    assert not (failed / "metrics.json").exists()
    status = read_json(failed / "status.json")
    assert status["status"] == "failed" and "layers" in status["error"]


@pytest.mark.slow  # > 10 s: the default suite stays under 10 min on 2 cores
def test_example_sweep_runs_every_job_in_parallel(tmp_path):
    sweep_dir = tmp_path / "sweep"
    proc = run_cli(
        [
            "-m",
            "drivelab.train",
            "--config-dir",
            str(REPO / "sweeps"),
            "--config-name",
            "example",
            "scale=smoke",
            "data=synthetic",
            "logger=csv",
            f"hydra.sweep.dir={sweep_dir}",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = sorted(p for p in sweep_dir.iterdir() if p.is_dir())
    assert [p.name for p in jobs] == ["0", "1", "2", "3"]
    metrics = [read_json(j / "metrics.json") for j in jobs]
    assert len({m["config_hash"] for m in metrics}) == 4
    assert {m["seed"] for m in metrics} == {0, 1}
    assert "JoblibLauncher" in (sweep_dir / "multirun.yaml").read_text()
