"""ImitationModule's training logs: the epoch means are summed by the module every step and
logged once per epoch (no per-step ``self.log``), yet equal the mean over every step's loss,
whatever ``log_every_n_steps`` samples the per-step curve."""

from __future__ import annotations

import copy
import sys

import lightning as L
import pandas as pd
import pytest
import torch

from conftest import REPO

if str(REPO) not in sys.path:  # `bench` is a top-level folder of the checkout
    sys.path.insert(0, str(REPO))

from bench import lightning_overhead as lo  # noqa: E402


def _fit(module, batches, every: int, root):
    trainer = L.Trainer(
        accelerator="cpu",
        max_epochs=2,
        limit_val_batches=0,
        log_every_n_steps=every,
        logger=L.pytorch.loggers.CSVLogger(str(root), name="csv", version=""),
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    trainer.fit(module, train_dataloaders=lo._loader(batches))
    return pd.read_csv(root / "csv" / "metrics.csv")


def test_epoch_means_cover_every_step_and_the_curve_samples_every_nth(tmp_path):
    cfg, batches, initial = lo._setup("smoke", 8, str(tmp_path))
    batches = batches[:8]
    every_step = _fit(copy.deepcopy(initial), batches, 1, tmp_path / "every")
    sampled = _fit(copy.deepcopy(initial), batches, 4, tmp_path / "sampled")

    steps = every_step["train/loss_step"].dropna().to_numpy()
    assert len(steps) == 16  # 8 steps x 2 epochs, each logged
    epochs = every_step["train/loss_epoch"].dropna().to_numpy()
    assert epochs == pytest.approx([steps[:8].mean(), steps[8:].mean()], rel=1e-5)
    # the same training, its curve sampled every 4th step: the epoch means still hold all 8
    assert len(sampled["train/loss_step"].dropna()) == 4
    # the trajectory samples reach the loggers on the same steps (not via self.log)
    assert len(every_step["train/ade"].dropna()) == 16
    assert sorted(sampled.dropna(subset=["train/ade"])["step"]) == sorted(
        sampled.dropna(subset=["train/loss_step"])["step"]
    )
    assert sampled["train/loss_epoch"].dropna().to_numpy() == pytest.approx(epochs, rel=1e-5)
    with torch.no_grad():
        _, names = initial.losses(batches[0], initial.model(batches[0]))
    terms = [f"train/{n}" for n in names]
    assert terms and all(c in every_step.columns for c in terms)
    for c in terms:  # each loss term: one epoch mean per epoch, in both runs
        assert every_step[c].dropna().to_numpy() == pytest.approx(
            sampled[c].dropna().to_numpy(), rel=1e-5
        )


def test_a_step_outside_fit_still_accumulates(tmp_path):
    module = lo._setup("smoke", 1, str(tmp_path))[2]
    module._accumulate(torch.tensor(2.0), {"l1": torch.tensor(1.0)}, 3)
    module._accumulate(torch.tensor(4.0), {"l1": torch.tensor(3.0)}, 1)
    assert module._epoch_windows == 4
    assert float(module._epoch_sums["loss"] / 4) == pytest.approx((2 * 3 + 4) / 4)
    assert float(module._epoch_sums["l1"] / 4) == pytest.approx((1 * 3 + 3) / 4)


def test_the_progress_bar_updates_at_most_refresh_rate_times_a_second(monkeypatch):
    """drivelab's RichProgressBar: batch hooks within 1/refresh_rate s of the last update are
    skipped, the first and an epoch's last always update."""
    from drivelab.training import progress

    clock = iter([0.0, 0.1, 0.2, 0.26, 0.3, 0.31])
    monkeypatch.setattr(progress.time, "monotonic", lambda: next(clock))
    bar = progress.RichProgressBar(refresh_rate=4)  # every 0.25 s
    due = [bar._due(i, total=6) for i in range(6)]
    assert due == [True, False, False, True, False, True]  # t=0, t=0.26, and the last batch
