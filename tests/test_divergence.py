"""A non-finite loss stops training with a DivergenceError naming the step and the loss term;
status.json says failed and no metrics.json is written (nothing a sweep report would rank)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from drivelab.config import compose
from drivelab.errors import DivergenceError

from conftest import read_json, train


def _smoke(run_dir: Path, *overrides: str):
    """The smoke config of ``tests/conftest.train`` with its files in ``run_dir``, in-process."""
    return compose(
        [
            "scale=smoke",
            "data=synthetic",
            "logger=csv",
            f"paths.root_dir={run_dir}",
            f"paths.output_dir={run_dir}",
            *overrides,
        ]
    )


def _run_in_process(run_dir: Path, *overrides: str) -> DivergenceError:
    from drivelab.commands.train import run

    with pytest.raises(DivergenceError) as info:
        run(_smoke(run_dir, *overrides), run_dir)
    status = read_json(run_dir / "status.json")
    assert status["status"] == "failed" and status["error_type"] == "DivergenceError"
    assert status["error"] == str(info.value)
    assert not (run_dir / "metrics.json").exists()
    return info.value


def test_an_exploding_learning_rate_stops_at_the_first_nan_step(tmp_path):
    """lr = 1e30: the first update is finite, the loss of the next step is not."""
    exc = _run_in_process(tmp_path / "run", "model.optimizer.lr=1e30")
    text = str(exc)
    assert "diverged at step 1 (epoch 0, batch 1)" in text
    assert "loss term waypoint_l1 = nan" in text and "model.optimizer.lr" in text


def test_an_overflowing_loss_weight_names_the_total_not_a_term(tmp_path):
    """A finite term times a weight past float32's range: the total is inf at step 0."""
    exc = _run_in_process(tmp_path / "run", "model.losses.0.weight=1e39")
    text = str(exc)
    assert "diverged at step 0 (epoch 0, batch 0)" in text
    assert "weighted total loss = inf" in text and "waypoint_l1 are finite" in text
    assert "check the data" in text  # at step 0 the inputs are suspects too


def test_non_finite_final_metrics_fail_the_run():
    from drivelab.commands.train import _check_finite_metrics

    _check_finite_metrics({"val/loss": 1.0, "val/ade": 2.0})
    with pytest.raises(DivergenceError, match=r"val/ade = nan"):
        _check_finite_metrics({"val/loss": 1.0, "val/ade": math.nan})


@pytest.mark.slow  # a CLI run (~20 s on 2 busy cores): make test-slow
def test_cli_exits_2_with_one_paragraph_and_no_metrics(tmp_path):
    run_dir = tmp_path / "run"
    proc = train(run_dir, "model.optimizer.lr=1e30")
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "drivelab: DivergenceError: Training diverged at step 1" in proc.stderr
    assert "waypoint_l1 = nan" in proc.stderr and "Traceback" not in proc.stderr
    assert read_json(run_dir / "status.json")["status"] == "failed"
    assert not (run_dir / "metrics.json").exists()
