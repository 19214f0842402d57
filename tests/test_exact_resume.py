"""Exact resume: a run stopped after a checkpoint and started again with the same command
reaches the final metrics of an uninterrupted run (shuffling seeded per (seed, epoch), every
RNG's state in the checkpoint; the restart repeats the epoch the kill interrupted)."""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from drivelab.config import compose

from conftest import csv_rows, read_json, train

VAL_KEYS = ("val/loss", "val/ade", "val/fde", "val/waypoint_l1", "val/l2_1", "val/l2_4")


def _smoke(run_dir: Path, *overrides: str):
    return compose(
        [
            "scale=smoke",
            "data=synthetic",
            "logger=csv",
            "seed=3",
            f"paths.root_dir={run_dir}",
            f"paths.output_dir={run_dir}",
            *overrides,
        ]
    )


def _same_metrics(a: dict, b: dict) -> None:
    for key in VAL_KEYS:
        assert a[key] == pytest.approx(b[key], rel=1e-6, abs=1e-9), key
    for key in ("steps", "epochs", "train_windows_seen", "config_hash"):
        assert a[key] == b[key], key


def test_rng_states_round_trip_through_a_weights_only_checkpoint(tmp_path):
    from drivelab.training.rng import collect_rng_states, set_rng_states

    torch.manual_seed(1), np.random.seed(2), random.seed(3)
    np.random.standard_normal()  # a cached Gaussian in numpy's state
    path = tmp_path / "rng.ckpt"
    torch.save({"rng_states": collect_rng_states()}, path)
    first = (torch.rand(3), np.random.standard_normal(3), random.random())
    set_rng_states(torch.load(path, weights_only=True)["rng_states"])
    again = (torch.rand(3), np.random.standard_normal(3), random.random())
    assert torch.equal(first[0], again[0]) and np.array_equal(first[1], again[1])
    assert first[2] == again[2]


def test_window_shuffling_is_a_function_of_seed_and_epoch():
    """A fresh loader set to epoch k shuffles as the loader of an uninterrupted run does in
    its k-th epoch (a generator seeded once per DataLoader would restart at epoch 0)."""
    from drivelab.data import DrivingDataModule
    from drivelab.data.synthetic import SyntheticSource

    spec = dict(
        image_channels=3, image_size=32, ego_dim=5, goal_dim=5, horizon=4, history=4, stride=5
    )  # conf/data/synthetic.yaml at scale=smoke

    def order(dm: DrivingDataModule, epoch: int) -> list[int]:
        loader = dm.train_dataloader()
        loader.sampler.set_epoch(epoch)  # what Lightning does at every epoch start
        return list(loader.sampler)

    def datamodule(seed: int = 3) -> DrivingDataModule:
        source = SyntheticSource(spec=spec, train_windows=64, val_windows=16, seed=seed)
        return DrivingDataModule(source, batch_size=16, seed=seed)

    running = datamodule()
    seen = [order(running, e) for e in range(3)]
    assert seen[0] != seen[1] != seen[2] and sorted(seen[1]) == list(range(64))
    assert order(datamodule(), 2) == seen[2]  # a resumed run's first epoch
    assert order(datamodule(seed=4), 2) != seen[2]


def test_resume_from_the_first_epoch_checkpoint_gives_the_uninterrupted_numbers(tmp_path):
    """In-process: run A keeps each epoch's checkpoint; run B starts from A's first one as
    its last.ckpt (where a run killed in its second epoch resumes) and must end where A did.
    Checked to fail with the old once-seeded shuffling and without the RNG states."""
    from drivelab.commands.train import run

    every = tmp_path / "a" / "every"
    keep_each_epoch = [  # a second ModelCheckpoint (mode differs: its own state key)
        "+callbacks.every._target_=lightning.pytorch.callbacks.ModelCheckpoint",
        f"+callbacks.every.dirpath={every}",
        "+callbacks.every.filename='e{epoch}'",
        "+callbacks.every.save_top_k=-1",
        "+callbacks.every.monitor=null",
        "+callbacks.every.mode=max",
        "+callbacks.every.save_on_train_epoch_end=true",
        "+callbacks.every.auto_insert_metric_name=false",
    ]
    # a planner with dropout: its masks come from torch's global RNG, so the run only
    # repeats if the checkpoint restores that RNG's state (the shuffling alone is not enough)
    small = [
        "trainer.max_epochs=2",
        "data.source.train_windows=64",
        "model/planner=single",
        "model.planner.dropout=0.3",
    ]
    run(_smoke(tmp_path / "a", *small, *keep_each_epoch), tmp_path / "a")
    first = every / "e0.ckpt"
    ckpt = torch.load(first, weights_only=True)
    assert ckpt["epoch"] == 0 and {"torch", "numpy", "python"} <= set(ckpt["rng_states"][0])
    (tmp_path / "b" / "checkpoints").mkdir(parents=True)
    shutil.copy(first, tmp_path / "b" / "checkpoints" / "last.ckpt")
    run(_smoke(tmp_path / "b", *small), tmp_path / "b")
    a, b = read_json(tmp_path / "a" / "metrics.json"), read_json(tmp_path / "b" / "metrics.json")
    assert b["resumed"] and not a["resumed"]
    _same_metrics(a, b)


@pytest.mark.slow  # two 8-epoch CLI runs (~1-2 min on 2 busy cores): make test-slow
def test_sigkilled_run_restarted_with_the_same_command_matches_an_uninterrupted_one(tmp_path):
    """The issue's case: seed=3, 8 epochs, SIGKILL once the first last.ckpt is readable."""
    args = ("seed=3", "trainer.max_epochs=8")
    whole = tmp_path / "whole"
    proc = train(whole, *args)
    assert proc.returncode == 0, proc.stderr[-3000:]

    run_dir = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "drivelab.train",
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        f"hydra.run.dir={run_dir}",
        *args,
    ]
    child = subprocess.Popen(
        cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    last = run_dir / "checkpoints" / "last.ckpt"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and child.poll() is None:
        try:
            if torch.load(last, weights_only=True)["epoch"] >= 0:
                break
        except (OSError, RuntimeError, EOFError, KeyError):  # absent or being written
            pass
        time.sleep(0.1)
    assert child.poll() is None, "training finished before it could be killed"
    child.send_signal(signal.SIGKILL)
    child.wait()
    killed_at = torch.load(last, weights_only=True)["epoch"]
    assert killed_at < 7 and not (run_dir / "metrics.json").exists()

    again = train(run_dir, *args)
    assert again.returncode == 0, again.stderr[-3000:]
    resumed, uninterrupted = read_json(run_dir / "metrics.json"), read_json(whole / "metrics.json")
    assert resumed["resumed"] and not uninterrupted["resumed"]
    _same_metrics(resumed, uninterrupted)


# ------------------------------------------------- a SLURM requeue checkpoint, saved anywhere

#: 2 epochs of 4 batches (64 windows in batches of 16); the callback of tests/requeue_at.py
REQUEUE_RUN = (
    "trainer.max_epochs=2",
    "data.source.train_windows=64",
    "+callbacks.requeue._target_=requeue_at.RequeueAt",
)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    from drivelab.commands.train import run

    root = tmp_path_factory.mktemp("uninterrupted")
    run(_smoke(root, *REQUEUE_RUN), root)
    return read_json(root / "metrics.json"), csv_rows(root)


@pytest.mark.parametrize(
    "at, saved_step",
    [
        ("step:1:1", 5),  # mid-epoch, inside a step: that batch trains again on resume
        ("batch_end:1:1", 6),  # mid-epoch, between batches
        ("epoch_end_logging:0", 4),  # where the slow CLI test's signal used to land
        ("epoch_start:1", 4),  # before epoch 1's first batch
    ],
)
def test_a_requeue_checkpoint_saved_anywhere_resumes_to_the_uninterrupted_run(
    tmp_path, monkeypatch, uninterrupted, at, saved_step
):
    """Lightning's SLURM handler saves hpc_ckpt_1.ckpt wherever SIGUSR1 lands. Resumed from
    it, the run must train the batches the interrupted epoch had left (not its first ones
    again), log that epoch's mean over all its steps, count each window once, log every row
    at its global step, and end where an uninterrupted run does. Before the fix: repeated
    batches and other numbers (batch_end, step), the epoch mean of the steps after the
    resume only, 16 windows counted twice (step), rows logged one step late (step) or early
    (epoch_end_logging), and epoch 1 skipped whole (epoch_start)."""
    import requeue_at

    from drivelab.commands.train import run

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    calls = tmp_path / "scontrol.calls"
    (bin_dir / "scontrol").write_text(f'#!/bin/sh\necho "$@" >> {calls}\n')
    (bin_dir / "scontrol").chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}:{os.environ['PATH']}")
    monkeypatch.setenv("SLURM_JOB_ID", "4242")
    monkeypatch.setenv(requeue_at.HOW, "call")
    monkeypatch.setenv(requeue_at.AT, at)
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit):  # Lightning's SIGTERMException
        run(_smoke(run_dir, *REQUEUE_RUN), run_dir)
    assert calls.read_text().split() == ["requeue", "4242"]
    saved = torch.load(run_dir / "hpc_ckpt_1.ckpt", map_location="cpu", weights_only=False)
    assert saved["global_step"] == saved_step

    monkeypatch.delenv(requeue_at.AT)
    run(_smoke(run_dir, *REQUEUE_RUN), run_dir)  # the requeued job: same command, same dir
    metrics, rows = read_json(run_dir / "metrics.json"), csv_rows(run_dir)
    whole_metrics, whole_rows = uninterrupted
    assert metrics["resumed"] and not whole_metrics["resumed"]
    _same_metrics(metrics, whole_metrics)
    # what the uninterrupted run logged from the saved step on, and nothing else
    expected = {k: v for k, v in whole_rows.items() if k[1] >= saved_step}
    assert sorted(rows) == sorted(expected)
    for key, value in expected.items():
        assert rows[key] == pytest.approx(value, rel=1e-6), key
