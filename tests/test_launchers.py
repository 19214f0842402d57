"""Sweeps on every launcher: the profiles in conf/hydra/launcher/ compose with every sweep,
the SLURM profile asks for what Lightning's requeue needs, sweeps/example.yaml runs end to
end on submitit (local) and on a local Ray runtime, and a SLURM-signalled run saves,
requeues and resumes (Lightning's SLURM environment, a fake ``scontrol``)."""

from __future__ import annotations

import functools
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from omegaconf import DictConfig, OmegaConf

from drivelab.config import CONF_DIR, SWEEPS_DIR, compose, cpu_count

from conftest import REPO, csv_rows, read_json, run_cli

SWEEPS = sorted(p.stem for p in SWEEPS_DIR.glob("*.yaml"))
#: launcher choice -> (the plugin module it needs, its pip extra, the launcher class)
LAUNCHERS = {
    None: ("hydra_plugins.hydra_joblib_launcher", None, "JoblibLauncher"),
    "submitit_local": ("hydra_plugins.hydra_submitit_launcher", "slurm", "LocalLauncher"),
    "submitit_slurm": ("hydra_plugins.hydra_submitit_launcher", "slurm", "SlurmLauncher"),
    "slurm": ("hydra_plugins.hydra_submitit_launcher", "slurm", "SlurmLauncher"),
    "ray": ("hydra_plugins.hydra_ray_launcher", "ray", "RayLauncher"),
    "ray_cluster": ("hydra_plugins.hydra_ray_launcher", "ray", "RayLauncher"),
}
#: what the sweeps need besides the launcher (hydra/sweeper=optuna)
SWEEP_NEEDS = {"tune_example": ("hydra_plugins.hydra_optuna_sweeper", "tune")}


def _need(module: str, extra: str | None) -> None:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed: pip install -e '.[{extra}]'")


def _compose(sweep: str, *overrides: str) -> DictConfig:
    return compose(
        [f"hydra.searchpath=[file://{CONF_DIR}]", "scale=smoke", *overrides],
        config_name=sweep,
        config_dir=SWEEPS_DIR,
        return_hydra_config=True,
    )


@functools.cache
def _default_hydra(sweep: str) -> dict:
    """The sweep's own sweeper and sweep-dir settings (its default launcher)."""
    cfg = _compose(sweep)
    return {
        "task_name": cfg.task_name,
        **{node: OmegaConf.to_container(cfg.hydra[node]) for node in ("sweeper", "sweep")},
    }


def _base_chain(name: str) -> list[str]:
    """``sweeps/base/<name>.yaml`` and the bases it includes, outermost first."""
    chain = [name]
    node = yaml.safe_load((SWEEPS_DIR / "base" / f"{name}.yaml").read_text())
    for entry in node.get("defaults") or []:
        if isinstance(entry, str) and entry != "_self_":
            chain += _base_chain(entry)
    return chain


def test_no_sweep_sets_launcher_keys():
    """Launcher settings live in the launcher profiles: the studies' shared base
    (sweeps/base/multirun.yaml) only names the default (joblib, one job per core), which any
    hydra/launcher=... on the command line replaces; every sweep includes that base."""
    multirun = yaml.safe_load((SWEEPS_DIR / "base" / "multirun.yaml").read_text())
    assert {"override /hydra/launcher": "joblib_cores"} in multirun["defaults"]
    for sweep in SWEEPS:
        node = yaml.safe_load((SWEEPS_DIR / f"{sweep}.yaml").read_text())
        assert "launcher" not in (node.get("hydra") or {}), sweep
        assert not any(
            isinstance(d, dict) and "override hydra/launcher" in d for d in node["defaults"]
        ), sweep
        bases = [d[len("base/") :] for d in node["defaults"] if str(d).startswith("base/")]
        assert len(bases) == 1 and "multirun" in _base_chain(bases[0]), sweep


@pytest.mark.parametrize("launcher", list(LAUNCHERS), ids=lambda x: x or "default")
def test_every_sweep_composes_on_the_launcher(launcher):
    module, extra, cls = LAUNCHERS[launcher]
    _need(module, extra)
    choice = [f"hydra/launcher={launcher}"] if launcher else []
    for sweep in SWEEPS:
        if sweep in SWEEP_NEEDS and importlib.util.find_spec(SWEEP_NEEDS[sweep][0]) is None:
            continue
        cfg = _compose(sweep, *choice)
        node = cfg.hydra.launcher
        assert node._target_.endswith(f".{cls}"), (sweep, node._target_)
        keys = set(node)
        if launcher is None:
            assert node.n_jobs == cpu_count(), sweep  # one job per core, as before
        else:
            assert "n_jobs" not in keys, sweep  # no joblib key leaks into another launcher
        if cls == "RayLauncher":  # ray.init / ray.remote are free dicts: no schema guards them
            assert keys == {"_target_", "ray"} and set(node.ray) == {"init", "remote"}, sweep
            assert not {"n_jobs", "backend", "prefer"} & set(node.ray.init), sweep
        # the launcher changes where the jobs run, never what the study computes
        assert str(cfg.hydra.mode) == "RunMode.MULTIRUN", sweep
        if launcher is not None:
            own = {node: OmegaConf.to_container(cfg.hydra[node]) for node in ("sweeper", "sweep")}
            assert {"task_name": cfg.task_name, **own} == _default_hydra(sweep), sweep


def test_slurm_profile_asks_for_lightnings_requeue_signal(tmp_path, monkeypatch):
    """The sbatch script submitit writes from the profile: SIGUSR1 before the time limit (the
    signal Lightning's SLURM environment handles), a requeue-able job, the resources."""
    _need("hydra_plugins.hydra_submitit_launcher", "slurm")
    import submitit
    from hydra.utils import instantiate
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
    from submitit.slurm.slurm import _make_sbatch_string

    cfg = _compose(
        "tex_table4",
        "hydra/launcher=slurm",
        "hydra.launcher.partition=gpu",
        "hydra.launcher.timeout_min=90",
        "hydra.sweep.dir=" + str(tmp_path),
    )
    launcher = instantiate(cfg.hydra.launcher)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "srun").write_text("#!/bin/sh\n")  # submitit's SLURM executor looks for srun
    (bin_dir / "srun").chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    # the launcher's own mapping of its config onto submitit (SlurmLauncher.launch)
    params = dict(launcher.params)
    executor = submitit.AutoExecutor(
        cluster="slurm",
        folder=str(tmp_path / "submitit"),
        slurm_max_num_timeout=params.pop("max_num_timeout"),
    )
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    params.pop("submitit_folder")
    executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in params.items()})
    script = _make_sbatch_string(
        command="python -m submitit.core._submit x",
        folder=str(tmp_path / "submitit"),
        map_count=40,
        **executor._executor.parameters,
    )
    lines = set(script.splitlines())
    assert "#SBATCH --signal=USR1@120" in lines  # not submitit's USR2: Lightning requeues
    assert "#SBATCH --requeue" in lines
    assert {
        "#SBATCH --partition=gpu",
        "#SBATCH --gpus-per-task=1",
        "#SBATCH --cpus-per-task=8",
        "#SBATCH --time=90",
        "#SBATCH --mem=32GB",
        "#SBATCH --array=0-39%32",
    } <= lines
    assert executor._executor.max_num_timeout == 0  # submitit's own requeue stays off


# ------------------------------------------------------------------ sweeps on the launchers


def _make_sweep(root: Path, args: str, timeout: float = 900, **env_vars: str) -> list[Path]:
    """``make sweep SWEEP=example SCALE=smoke ARGS=...`` with every output under ``root``."""
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    env = {**os.environ, "DRIVELAB_ROOT": str(root), "WANDB_MODE": "offline", **env_vars}
    proc = subprocess.run(
        [
            "make",
            "-s",
            "-C",
            str(REPO),
            "sweep",
            f"PY={sys.executable}",
            "SWEEP=example",
            "SCALE=smoke",
            f"ARGS={args} logger=csv",
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    sweeps = list((root / "outputs" / "sweep_example" / "multiruns").iterdir())
    assert len(sweeps) == 1
    return sorted(p for p in sweeps[0].iterdir() if p.name.isdigit())


def _check_example_jobs(jobs: list[Path]) -> None:
    """Four jobs (learning rate x seed), each with its own finished training."""
    assert [j.name for j in jobs] == ["0", "1", "2", "3"]
    seen = set()
    for job in jobs:
        metrics = read_json(job / "metrics.json")
        assert read_json(job / "status.json")["status"] == "succeeded"
        assert metrics["val/loss"] > 0 and metrics["steps"] > 0
        overrides = dict(
            o.split("=", 1) for o in yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text())
        )
        assert metrics["seed"] == int(overrides["seed"])
        seen.add((overrides["model.optimizer.lr"], overrides["seed"]))
        assert (job / "checkpoints" / "last.ckpt").is_file()
    assert seen == {("0.001", "0"), ("0.001", "1"), ("0.003", "0"), ("0.003", "1")}


@pytest.mark.slow  # ~1 min on 2 quiet cores: 4 smoke trainings as submitit jobs
def test_example_sweep_on_submitit_local(tmp_path):
    _need("hydra_plugins.hydra_submitit_launcher", "slurm")
    jobs = _make_sweep(tmp_path, "hydra/launcher=submitit_local")
    _check_example_jobs(jobs)
    # they ran as submitit jobs: one log folder per job
    assert len(list((jobs[0].parent / ".submitit").glob("*/*_log.out"))) == 4


@pytest.mark.slow  # ~1 min: a local Ray runtime (2 workers) started by the launcher
def test_example_sweep_on_a_local_ray_runtime(tmp_path):
    _need("hydra_plugins.hydra_ray_launcher", "ray")
    # Ray's switch for a single-node runtime on the loopback address (no other interface)
    jobs = _make_sweep(
        tmp_path,
        "hydra/launcher=ray +hydra.launcher.ray.init.num_cpus=2 "
        "+hydra.launcher.ray.init.include_dashboard=false",
        RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
    )
    _check_example_jobs(jobs)


# ------------------------------------------------------------------ SLURM requeue and resume


@pytest.mark.slow  # ~1.5 min: an uninterrupted smoke training, one stopped by the signal, resumed
def test_slurm_signal_saves_requeues_and_the_requeued_run_resumes(tmp_path):
    """What SLURM does to a job near its time limit or pre-empted (the slurm profile: signal
    USR1@120): SIGUSR1, and SIGTERM once ``scontrol requeue`` took the job back. Lightning's
    SLURM environment (detected from the SLURM_* variables srun sets) saves hpc_ckpt_1.ckpt and
    requeues; the requeued job (the same command) resumes from it at the same global step and
    ends where an uninterrupted run does. The signals are sent by the run itself
    (tests/requeue_at.py) inside the training step of epoch 1's batch 3, mid-epoch, where
    SLURM's signal mostly lands; sent from here when a file appeared, they landed anywhere
    from epoch 0's end-of-epoch logging to epoch 1's first steps, and the resumed run's rows
    were logged one step early or late (tests/test_exact_resume.py covers those points)."""
    import requeue_at
    import torch

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    calls = tmp_path / "scontrol.calls"
    (bin_dir / "scontrol").write_text(f'#!/bin/sh\necho "$@" >> {calls}\n')
    (bin_dir / "scontrol").chmod(0o755)
    env = {
        "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
        "PYTHONPATH": os.pathsep.join(
            p for p in (str(Path(requeue_at.__file__).parent), os.environ.get("PYTHONPATH")) if p
        ),
        "SLURM_NTASKS": "1",
        "SLURM_JOB_ID": "4242",
        "SLURM_JOB_NAME": "drivelab-test",
        "SLURM_NODELIST": "localhost",
        "SLURM_PROCID": "0",
        "SLURM_LOCALID": "0",
        "SLURM_NODEID": "0",
    }
    epochs, per_epoch = 3, 8  # smoke: 128 synthetic windows in batches of 16
    step = per_epoch + 3  # the step of epoch 1's batch 3, interrupted before its update

    def command(run: Path) -> list[str]:
        return [
            "-m",
            "drivelab.train",
            "scale=smoke",
            "data=synthetic",
            "logger=csv",
            f"trainer.max_epochs={epochs}",
            "+callbacks.requeue._target_=requeue_at.RequeueAt",
            f"hydra.run.dir={run}",
        ]

    whole = tmp_path / "whole"
    done = run_cli(command(whole), cwd=tmp_path, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]

    run = tmp_path / "run"
    first = run_cli(command(run), cwd=tmp_path, env={**env, requeue_at.AT: "step:1:3"}, timeout=600)
    log = first.stdout + first.stderr  # SIGTERM stopped it (Lightning exits with status 0)
    assert "Handling auto-requeue signal" in log and "Received SIGTERM" in log, log[-3000:]
    assert calls.read_text().split() == ["requeue", "4242"]
    assert read_json(run / "status.json")["status"] == "failed"
    assert not (run / "metrics.json").exists()
    saved = torch.load(run / "hpc_ckpt_1.ckpt", map_location="cpu", weights_only=False)
    assert int(saved["global_step"]) == step

    again = run_cli(command(run), cwd=tmp_path, env=env, timeout=600)  # the requeued job
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"Resuming from {run / 'hpc_ckpt_1.ckpt'}" in again.stdout + again.stderr
    metrics, uninterrupted = read_json(run / "metrics.json"), read_json(whole / "metrics.json")
    assert metrics["resumed"] and metrics["steps"] == epochs * per_epoch
    for key in ("steps", "epochs", "train_windows_seen"):
        assert metrics[key] == uninterrupted[key], key
    for key in ("val/loss", "val/ade", "val/fde"):
        assert metrics[key] == pytest.approx(uninterrupted[key], rel=1e-6), key
    # the resumed run logged, at the same steps, what the uninterrupted one logged from the
    # interrupted step on (the step trained again, the batches epoch 1 had left, its mean
    # over all 8 steps), and nothing else
    rows, expected = csv_rows(run), csv_rows(whole)
    expected = {k: v for k, v in expected.items() if k[1] >= step}
    assert sorted(rows) == sorted(expected)
    for key, value in expected.items():
        assert rows[key] == pytest.approx(value, rel=1e-6), key
    assert not list(run.glob("hpc_ckpt_*.ckpt"))  # consumed: the final state is last.ckpt
    final = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert final["global_step"] == epochs * per_epoch
