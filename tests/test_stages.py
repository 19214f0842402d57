"""Multi-stage training (:mod:`drivelab.commands.stages`): overrides, shared stages, weights handed
on, resume."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from drivelab.commands.stages import run_stages, stage_config, stage_names
from drivelab.config import compose
from drivelab.errors import CompositionError


def _cfg(tmp_path: Path, **stages):
    cfg = compose(
        [
            "scale=smoke",
            "data=synthetic",
            "logger=csv",
            "trainer.max_epochs=1",
            f"paths.root_dir={tmp_path}",
            f"paths.output_dir={tmp_path}/job",
            "~callbacks.progress",
        ]
    )
    OmegaConf.set_struct(cfg, False)
    cfg.stage_inputs = ["note"]
    cfg.note = "a swept value only the post stage reads"
    cfg.stages = stages or {
        "pretrain": {"shared": True, "overrides": {"seed": 5, "model.optimizer.lr": 1e-3}},
        "posttrain": {"init_from": "pretrain", "overrides": {"model.optimizer.lr": 1e-4}},
    }
    return cfg


def test_a_stage_is_the_job_config_with_its_overrides(tmp_path):
    cfg = _cfg(tmp_path)
    assert stage_names(cfg) == ["pretrain", "posttrain"]
    pre = stage_config(cfg, "pretrain", tmp_path / "job")
    assert pre.seed == 5 and pre.data.seed == 5  # interpolations follow the override
    assert pre.model.optimizer.lr == 1e-3 and "stages" not in pre and "note" not in pre
    assert Path(pre.paths.output_dir).parent == tmp_path / "outputs" / "stages"
    post = stage_config(cfg, "posttrain", tmp_path / "job")
    assert post.seed == 0 and post.paths.output_dir == str(tmp_path / "job" / "posttrain")
    # the stage inputs do not change a shared stage's dir: other jobs find it
    other = _cfg(tmp_path)
    other.note = "another value"
    assert stage_config(other, "pretrain", tmp_path / "j2").paths.output_dir == pre.paths.output_dir


def test_malformed_stages_are_named(tmp_path):
    with pytest.raises(CompositionError, match="earlier stage"):
        stage_names(_cfg(tmp_path, a={"init_from": "b"}, b={}))
    with pytest.raises(CompositionError, match="unknown keys"):
        stage_names(_cfg(tmp_path, a={"override": {}}))
    with pytest.raises(CompositionError, match="model.optimiser.lr"):
        stage_config(_cfg(tmp_path, a={"overrides": {"model.optimiser.lr": 1.0}}), "a", tmp_path)


def test_post_training_starts_from_the_pretrained_weights_and_reruns_skip(tmp_path, caplog):
    cfg = _cfg(tmp_path)
    caplog.set_level("INFO")
    done = run_stages(cfg, tmp_path / "job")
    pre, post = Path(done["pretrain"]["dir"]), Path(done["posttrain"]["dir"])
    assert (pre / "checkpoints" / "last.ckpt").is_file() and done["posttrain"]["metrics"]
    assert "initialised" in caplog.text and str(pre / "checkpoints" / "last.ckpt") in caplog.text
    # the post stage's first weights are the pre stage's last ones: with lr 0 they stay so
    cfg0 = _cfg(tmp_path)
    cfg0.stages.posttrain.overrides["model.optimizer.lr"] = 0.0
    cfg0.stages.posttrain.overrides["model.optimizer.weight_decay"] = 0.0
    done0 = run_stages(cfg0, tmp_path / "job0")
    a = torch.load(pre / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    b = torch.load(
        Path(done0["posttrain"]["dir"]) / "checkpoints" / "last.ckpt", weights_only=True
    )["state_dict"]
    assert Path(done0["pretrain"]["dir"]) == pre  # shared: not trained twice
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    caplog.clear()
    run_stages(cfg, tmp_path / "job")  # everything done: both stages skipped
    assert caplog.text.count("skipping") == 2
    # a killed post stage (no metrics.json, a last.ckpt) resumes from its own checkpoint
    (post / "metrics.json").unlink()
    caplog.clear()
    run_stages(cfg, tmp_path / "job")
    assert "Resuming from" in caplog.text and (post / "metrics.json").is_file()
