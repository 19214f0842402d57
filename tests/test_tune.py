"""Hyper-parameter search: hydra/sweeper=optuna over drivelab.commands.train, whose return value is
the validation metric the sweep names (``objective``)."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys

import pytest
import yaml
from omegaconf import OmegaConf

from drivelab.commands.train import objective
from drivelab.errors import CompositionError

from conftest import REPO, read_json

METRICS = {"val/loss": 2.5, "val/ade": 3.25, "steps": 40, "seed": 0}


def test_the_objective_is_the_named_validation_metric():
    assert objective(OmegaConf.create({}), METRICS) == 2.5  # default: val/loss
    assert objective(OmegaConf.create({"objective": "val/ade"}), METRICS) == 3.25
    with pytest.raises(CompositionError, match=r"objective=val/fde .* val/ade, val/loss"):
        objective(OmegaConf.create({"objective": "val/fde"}), METRICS)


@pytest.mark.slow  # ~1 min on 2 cores: 4 smoke trainings, 2 at a time
def test_tune_example_finds_the_best_trial_and_writes_it_to_the_sweep_dir(tmp_path):
    if importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is None:
        pytest.skip("hydra-optuna-sweeper is not installed: pip install -e '.[tune]'")
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    env = {**os.environ, "DRIVELAB_ROOT": str(tmp_path), "WANDB_MODE": "offline"}
    proc = subprocess.run(
        [
            "make",
            "-s",
            "-C",
            str(REPO),
            "sweep",
            f"PY={sys.executable}",
            "SWEEP=tune_example",
            "SCALE=smoke",
            "ARGS=logger=csv hydra.sweeper.n_trials=4",
        ],
        capture_output=True,
        text=True,
        timeout=900,
        env=env,
    )
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    (sweep,) = (tmp_path / "outputs" / "tune_example" / "multiruns").iterdir()
    best = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    trials = {}
    for job in sorted(p for p in sweep.iterdir() if p.name.isdigit()):
        overrides = dict(
            o.split("=", 1) for o in yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text())
        )
        trials[job.name] = (read_json(job / "metrics.json")["val/loss"], overrides)
    assert sorted(trials) == ["0", "1", "2", "3"]
    loss, overrides = min(trials.values(), key=lambda t: t[0])
    # the sweeper minimised what the trials returned: their final val/loss
    assert best["best_value"] == pytest.approx(loss)
    assert set(best["best_params"]) == {"model.optimizer.lr", "model.optimizer.weight_decay"}
    for key, value in best["best_params"].items():
        assert float(overrides[key]) == pytest.approx(value)
    assert 3e-4 <= best["best_params"]["model.optimizer.lr"] <= 1e-2
    # the trials searched: no two share a learning rate
    assert len({t[1]["model.optimizer.lr"] for t in trials.values()}) == 4
