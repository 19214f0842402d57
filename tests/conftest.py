"""Shared test setup: offline wandb, no network, helpers to run drivelab's CLIs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")
os.environ.setdefault("HYDRA_FULL_ERROR", "0")


def run_cli(
    args: list[str], cwd: Path, timeout: float = 300, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess:
    """``python <args>`` in a fresh interpreter (fresh metadata), output captured."""
    full_env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", **(env or {})}
    return subprocess.run(
        [sys.executable, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
    )


def cli_ok(root: Path, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    """A drivelab command with ``paths.root_dir=root``, from ``root``; it must succeed."""
    proc = run_cli([*args, f"paths.root_dir={root}"], cwd=root, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc


def run_report(sweep: Path, runs: Path, root: Path) -> subprocess.CompletedProcess:
    """``python -m drivelab.report <sweep> --scale smoke --runs <runs> --out <root>/results``
    (the report step a study's make target runs), from ``root``."""
    args = ["-m", "drivelab.report", str(sweep), "--scale", "smoke", "--runs", str(runs)]
    return run_cli([*args, "--out", str(root / "results")], cwd=root)


def train(
    run_dir: Path, *overrides: str, cwd: Path | None = None, timeout: float = 300
) -> subprocess.CompletedProcess:
    """``python -m drivelab.train scale=smoke data=synthetic logger=csv hydra.run.dir=...``."""
    args = [
        "-m",
        "drivelab.train",
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        f"hydra.run.dir={run_dir}",
        *overrides,
    ]
    return run_cli(args, cwd=cwd or run_dir.parent, timeout=timeout)


def read_json(path: Path) -> dict:
    return json.loads(path.read_text())


def csv_rows(
    run_dir: Path, keys: tuple[str, ...] = ("train/loss_step", "train/loss_epoch", "val/loss")
) -> dict[tuple[str, int], float]:
    """A run's csv log (``logger=csv``) as {(key, logged step): value} for ``keys``."""
    import pandas as pd

    frame = pd.read_csv(run_dir / "csv" / "metrics.csv")
    return {
        (key, int(step)): float(value)
        for key in keys
        if key in frame
        for step, value in frame[["step", key]].dropna().itertuples(index=False)
    }


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory) -> Path:
    """Run dir of one finished smoke training, shared by the session: copy it to modify it."""
    run_dir = tmp_path_factory.mktemp("smoke") / "run"
    proc = train(run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir


@pytest.fixture
def rl_cfg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """``make(*overrides)``: conf/rl.yaml composed with paths in tmp_path, HydraConfig set."""
    from hydra.core.hydra_config import HydraConfig

    from drivelab.config import compose

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DRIVELAB_ROOT", raising=False)

    def make(*overrides: str):
        cfg = compose(
            [f"paths.root_dir={tmp_path}", f"paths.output_dir={tmp_path / 'out'}", *overrides],
            config_name="rl",
            return_hydra_config=True,
        )
        HydraConfig().set_config(cfg)
        return cfg

    try:
        yield make
    finally:
        HydraConfig.instance().cfg = None
