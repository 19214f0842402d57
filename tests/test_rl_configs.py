"""Every option of the RL command's groups (env, rl_scale: conf/ and the plugins' config
folders) composes and builds."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivelab.commands.rl import build_module, rl_problems
from drivelab.config import CONF_DIR, plugin_searchpath


def options(group: str) -> list[str]:
    roots = [CONF_DIR, *(Path(p.removeprefix("file://")) for p in plugin_searchpath())]
    return sorted({p.stem for root in roots for p in (root / group).glob("*.yaml")})


@pytest.mark.parametrize("env", options("env"))
def test_env_option_composes_checks_and_builds(rl_cfg, env):
    cfg = rl_cfg(f"env={env}", "scale=smoke")
    assert not rl_problems(cfg)
    module = build_module(cfg)
    assert module.rl["scenarios"] == list(cfg.env.scenarios)
    assert module.planner.produces == "actions"


@pytest.mark.parametrize("scale", options("rl_scale"))
def test_each_scale_composes_with_its_rl_budget(rl_cfg, scale):
    cfg = rl_cfg(f"scale={scale}")
    assert cfg.scale_name == scale
    from omegaconf import OmegaConf

    rl_scale = OmegaConf.load(CONF_DIR / "rl_scale" / f"{scale}.yaml")
    assert cfg.rl.env_steps == rl_scale.rl.env_steps
    for key in cfg:  # every interpolation resolves (no data node to lean on)
        node = cfg[key]
        if key != "hydra" and OmegaConf.is_config(node):
            OmegaConf.to_container(node, resolve=True)


def test_budgets_grow_with_the_scale(rl_cfg):
    steps = [rl_cfg(f"scale={s}").rl.env_steps for s in ("smoke", "small", "paper")]
    assert steps == sorted(steps) and len(set(steps)) == 3


def test_state_width_follows_the_encoder(rl_cfg):
    cfg = rl_cfg("scale=smoke", "model.encoder.predictions=true", "env.neighbours=3")
    assert cfg.model.state_width == 3 * (5 + 2 * 10)
    cfg = rl_cfg("scale=smoke", "model.encoder.hidden=64")
    assert cfg.model.state_width == 64 and cfg.model.planner.in_dim == 64
