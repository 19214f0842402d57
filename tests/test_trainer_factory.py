"""drivelab.training.trainer.build_trainer: the one Lightning Trainer factory of train and rl."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from drivelab.config import compose
from drivelab.errors import CompositionError
from drivelab.training.trainer import build_trainer


def _cfg(tmp_path, *overrides):
    return compose(
        [
            "scale=smoke",
            "data=synthetic",
            "logger=csv",
            f"paths.root_dir={tmp_path}",
            f"paths.output_dir={tmp_path}/out",
            *overrides,
        ]
    )


def test_build_trainer_roots_the_trainer_with_the_configs_callbacks_and_loggers(tmp_path):
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import CSVLogger

    cfg = _cfg(tmp_path)
    trainer, loggers = build_trainer(cfg, tmp_path / "run", SimpleNamespace(), max_epochs=3)
    assert trainer.max_epochs == 3  # an override wins over cfg.trainer
    assert trainer.default_root_dir == str(tmp_path / "run")
    assert [type(lg) for lg in loggers] == [CSVLogger] and trainer.loggers == loggers
    # conf/callbacks/default.yaml: best.ckpt (checkpoint) and last.ckpt (last)
    assert len([c for c in trainer.callbacks if isinstance(c, ModelCheckpoint)]) == 2


def test_build_trainer_names_the_node_it_cannot_build(tmp_path):
    cfg = _cfg(tmp_path, "+trainer.no_such_argument=1")
    with pytest.raises(CompositionError, match="`trainer`"):
        build_trainer(cfg, tmp_path, SimpleNamespace())
