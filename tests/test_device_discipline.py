"""Device discipline (issue 26): the models keep to the device of their inputs and weights.

Every registered encoder, temporal module, planner, loss and trajectory predictor (the
registry's groups: a pip-installed plugin's components are cases without an edit here) is
built on the CPU inside a model of the config tree that carries it (tests/devicecheck.py).
With CPU inputs, the imitation step (forward, losses, backward, optimiser step, post-update
hooks), the validation step and the closed-loop agent's plan steps, or the RL module's
environment steps and updates and the policy agent's decisions, then run while
``torch.device("meta")`` is the default device: a tensor made without ``device=`` lands on
meta and the first op that meets a CPU tensor fails, as it would fail on an accelerator
(where it lands on the CPU). The world's groups (scenarios, experts, rewards, states,
metrics) are numpy code outside the models.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from drivelab import registry

from devicecheck import KINDS, Built, carrier, hydra_of, imitation_module, run

CASES = [
    pytest.param(kind, name, id=f"{kind}={name}")
    for kind, group in KINDS.items()
    for name in registry.available(group)
]


@pytest.fixture(scope="session")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The configs' ``paths.root_dir``: where a component's TEST DATA is written."""
    return tmp_path_factory.mktemp("device")


def test_every_model_group_is_checked():
    """A new group of model components (drivelab.registry.KIND_TO_GROUP) joins KINDS."""
    assert KINDS == registry.KIND_TO_GROUP


@pytest.mark.parametrize("kind,name", CASES)
def test_component_runs_with_meta_as_the_default_device(kind, name, root, monkeypatch):
    run(carrier(kind, name, root), monkeypatch)


def _zeros(waypoints: torch.Tensor) -> torch.Tensor:
    return waypoints + torch.zeros(waypoints.shape[-1])  # meta: an op refuses it


def _index(waypoints: torch.Tensor) -> torch.Tensor:
    return waypoints[torch.arange(waypoints.shape[0])]  # meta: torch returns garbage


@pytest.mark.parametrize("plant", [_zeros, _index], ids=["zeros", "index"])
def test_a_tensor_made_without_a_device_fails_the_check(plant, root, monkeypatch):
    """The check can fail: the default model's planner makes a tensor without ``device=``."""
    default = carrier("planner", "mlp", root)
    with hydra_of(default.cfg):
        module = imitation_module(default.cfg)
    planted = Built(default.carrier, default.command, default.cfg, module)
    planner = type(planted.module.model.planner)
    forward = planner.forward

    def planted_forward(self, *args, **kwargs):
        out = forward(self, *args, **kwargs)
        out.waypoints = plant(out.waypoints)
        return out

    monkeypatch.setattr(planner, "forward", planted_forward)
    with pytest.raises(AssertionError, match="meta"):
        run(planted, monkeypatch)
