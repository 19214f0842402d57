"""Composition: plain model nodes -> checked plugins, and the errors a user sees.

Models are built directly from plain dicts with :func:`drivelab.model.build_model` and a
:class:`drivelab.contracts.DataSpec` (no Hydra), except the CLI tests at the end, which run
``python -m drivelab.train`` and check what reaches the terminal and the run dir.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
import torch

from drivelab import registry
from drivelab.compose import build_component
from drivelab.contracts import DataSpec
from drivelab.data.datamodule import DrivingDataModule
from drivelab.data.synthetic import SyntheticSource
from drivelab.errors import CompositionError, DataError, DrivelabError, UnknownPluginError
from drivelab.model import DrivingModel, LossSet, build_losses, build_model
from drivelab.testing import train

W = 16  # every width in these tiny models
SPEC = DataSpec(image_channels=3, image_size=(32, 32), ego_dim=5, goal_dim=5, horizon=4, history=2)


def tiny_node(spec: DataSpec = SPEC, width: int = W) -> dict[str, Any]:
    """cnn / none / mlp / waypoint_l1 at ``width``, matching ``spec``."""
    return {
        "encoder": {
            "name": "cnn",
            "in_channels": spec.image_channels,
            "ego_dim": spec.ego_dim,
            "out_dim": width,
            "channels": [8, 16],
            "token_grid": 2,
        },
        "temporal": {"name": "none", "dim": width},
        "planner": {
            "name": "mlp",
            "in_dim": width,
            "goal_dim": spec.goal_dim,
            "ego_dim": spec.ego_dim,
            "horizon": spec.horizon,
            "hidden": width,
            "layers": 1,
            "heads": 2,
        },
        "losses": [{"name": "waypoint_l1", "weight": 1.0}],
    }


def build_error(
    node: dict[str, Any], spec: DataSpec = SPEC, error: type[Exception] = CompositionError
) -> str:
    with pytest.raises(error) as info:
        build_model(node, spec)
    assert type(info.value) is error, type(info.value)  # not a subclass, not a raw TypeError
    return str(info.value)


# --------------------------------------------------------------------------- valid model


def test_tiny_model_builds_and_runs():
    model, losses = build_model(tiny_node(), SPEC)
    assert isinstance(model, DrivingModel) and isinstance(losses, LossSet)
    assert (model.encoder.plugin_name, model.temporal.plugin_name, model.planner.plugin_name) == (
        "cnn",
        "none",
        "mlp",
    )
    assert model.encoder.out_dim == model.temporal.out_dim == model.planner.in_dim == W
    batch = SPEC.example_batch(3)
    out = model(batch)
    assert out["waypoints"].shape == (3, SPEC.horizon, 2)
    assert out["planner"]["attention"].shape == (3, model.encoder.num_tokens)
    total, terms = losses(batch, out)
    assert list(terms) == ["waypoint_l1"] and total.ndim == 0
    total.backward()
    assert model.planner.mlp[0].weight.grad is not None


@pytest.mark.parametrize("history_grad", [True, False])
def test_history_grad_false_encodes_history_frames_without_gradient(history_grad):
    """model.history_grad: false -> the K history frames reach the encoder under no_grad."""
    from drivelab.contracts import TemporalModule, TemporalOutput

    class HistoryOnly(TemporalModule):  # the context is the history mean: no current frame
        in_dim = out_dim = W

        def forward(self, current, history, history_mask):
            return TemporalOutput(context=history.mean(dim=1))

    model, _ = build_model({**tiny_node(), "history_grad": history_grad}, SPEC, check=False)
    model.temporal = HistoryOnly()
    batch = SPEC.example_batch(2)
    batch["history_image"] = torch.rand_like(batch["history_image"])
    current, history = model.encode_window(batch)
    assert history.shape[:2] == (2, SPEC.history)
    with torch.no_grad():  # the same features either way
        ref = model.encode(batch["history_image"].flatten(0, 1), batch["history_ego"].flatten(0, 1))
    assert torch.allclose(history.flatten(0, 1), ref, atol=1e-6)
    out = model(batch)
    out["waypoints"].sum().backward()
    grad = model.encoder.proj.weight.grad
    if history_grad:
        assert grad is not None and grad.abs().sum() > 0
    else:
        assert grad is None or grad.abs().sum() == 0


def test_model_built_from_a_dictconfig():
    from omegaconf import OmegaConf

    model, _ = build_model(OmegaConf.create(tiny_node()), SPEC)
    assert model(SPEC.example_batch(1))["waypoints"].shape == (1, SPEC.horizon, 2)


# --------------------------------------------------------------------------- plugin names


def test_unknown_plugin_name():
    node = tiny_node()
    node["planner"]["name"] = "mlpp"
    msg = build_error(node, error=UnknownPluginError)
    assert "'mlpp'" in msg
    assert registry.PLANNERS in msg  # drivelab.planners
    assert "mlp (drivelab-basic)" in msg
    assert "Did you mean: mlp?" in msg


def test_node_without_name():
    node = tiny_node()
    del node["encoder"]["name"]
    msg = build_error(node)
    assert "model.encoder has no 'name'" in msg


def test_model_missing_a_component():
    node = tiny_node()
    del node["planner"]
    msg = build_error(node)
    assert "no 'planner'" in msg and "model/planner=" in msg


def test_node_that_is_not_a_mapping():
    with pytest.raises(CompositionError, match="Expected a mapping"):
        build_component("encoder", "cnn")


# --------------------------------------------------------------------------- arguments


def test_unknown_argument_suggests_the_right_one():
    node = tiny_node()
    node["planner"]["hiden"] = 8
    msg = build_error(node)
    assert msg.startswith("planner 'mlp':")
    assert "unknown argument 'hiden' (did you mean 'hidden'?)" in msg
    assert "model.planner" in msg


def test_arguments_passed_on_to_a_base_class_are_checked_too():
    """A plugin extending a base plugin with ``**base`` accepts exactly both signatures."""
    from drivelab.compose import accepted_parameters, check_arguments

    class Base(torch.nn.Module):
        def __init__(self, width: int, heads: int = 4, dropout: float = 0.0):
            super().__init__()

    class Child(Base):
        def __init__(self, width: int, experts: int = 8, **base):
            super().__init__(width, **base)

    params, open_ended = accepted_parameters(Child)
    assert set(params) == {"width", "experts", "heads", "dropout"} and not open_ended
    check_arguments("planner", "child", Child, {"width": 8, "experts": 2, "heads": 2})
    with pytest.raises(CompositionError, match=r"unknown argument 'head' \(did you mean 'heads'"):
        check_arguments("planner", "child", Child, {"width": 8, "head": 2})
    with pytest.raises(CompositionError, match="missing required argument 'width'"):
        check_arguments("planner", "child", Child, {"heads": 2})

    class Open(torch.nn.Module):  # **kwargs that reach nn.Module: anything goes, as before
        def __init__(self, width: int, **kwargs):
            super().__init__()

    assert accepted_parameters(Open)[1]
    check_arguments("planner", "open", Open, {"width": 1, "anything": 2})


def test_tex_planner_arguments_come_from_the_shared_base():
    """emoe/moe/single declare only their own arguments; a typo in a base one is still named."""
    with pytest.raises(CompositionError, match=r"emoe.*unknown argument 'head' \(did you mean"):
        build_component(
            "planner",
            {"name": "emoe", "in_dim": W, "goal_dim": 5, "ego_dim": 5, "horizon": 4, "head": 2},
        )
    planner = build_component(
        "planner",
        {
            "name": "moe",
            "in_dim": W,
            "goal_dim": 5,
            "ego_dim": 5,
            "horizon": 4,
            "heads": 2,
            "top_k": 1,
        },
    )
    assert planner.top_k == 1


def test_missing_required_argument():
    node = tiny_node()
    del node["planner"]["horizon"]
    msg = build_error(node)
    assert "planner 'mlp'" in msg and "missing required argument 'horizon'" in msg


def test_unknown_and_missing_reported_together():
    node = tiny_node()
    node["encoder"]["outdim"] = W
    del node["encoder"]["ego_dim"]
    msg = build_error(node)
    assert "encoder 'cnn'" in msg
    assert "unknown argument 'outdim' (did you mean 'out_dim'?)" in msg
    assert "missing required argument 'ego_dim'" in msg


def test_constructor_value_error_names_the_plugin():
    node = tiny_node()
    node["planner"]["pool"] = "max"
    with pytest.raises(CompositionError) as info:
        build_model(node, SPEC)
    msg = str(info.value)
    assert msg.startswith("planner 'mlp' rejected its arguments")
    assert "'pool': 'max'" in msg and "pool must be 'attention' or 'mean'" in msg
    assert isinstance(info.value.__cause__, ValueError)


# --------------------------------------------------------------------------- widths


def test_width_mismatch_names_both_sides():
    node = tiny_node()
    node["encoder"]["out_dim"] = 32
    msg = build_error(node)
    assert msg.startswith("Width mismatch:")
    assert "encoder 'cnn' out_dim=32 but temporal 'none' in_dim=16" in msg
    assert msg.count(" but ") == 1  # only the one broken link


def test_temporal_width_mismatch_reports_both_links():
    node = tiny_node()
    node["temporal"]["dim"] = 8
    msg = build_error(node)
    assert "encoder 'cnn' out_dim=16 but temporal 'none' in_dim=8" in msg
    assert "temporal 'none' out_dim=8 but planner 'mlp' in_dim=16" in msg


def test_planner_horizon_vs_data_horizon():
    node = tiny_node()
    node["planner"]["horizon"] = 6
    msg = build_error(node)
    assert f"data horizon={SPEC.horizon} but planner 'mlp' horizon=6" in msg


def test_data_channels_vs_encoder():
    node = tiny_node()
    node["encoder"]["in_channels"] = 1
    msg = build_error(node)
    assert "data image_channels=3 but encoder 'cnn' in_channels=1" in msg


@pytest.mark.parametrize(
    "kind,key", [("encoder", "ego_dim"), ("planner", "ego_dim"), ("planner", "goal_dim")]
)
def test_data_side_widths(kind, key):
    node = tiny_node()
    node[kind][key] = 7
    msg = build_error(node)
    assert f"data {key}=5 but {kind} '{node[kind]['name']}' {key}=7" in msg


def test_no_error_on_a_different_but_consistent_spec():
    spec = DataSpec(
        image_channels=1, image_size=(16, 16), ego_dim=2, goal_dim=3, horizon=6, history=1
    )
    model, _ = build_model(tiny_node(spec, width=8), spec)
    assert model(spec.example_batch(2))["waypoints"].shape == (2, 6, 2)


# --------------------------------------------------------------------------- losses


def test_empty_losses():
    node = tiny_node()
    node["losses"] = []
    assert "model.losses is empty" in build_error(node)


def test_losses_not_a_list():
    node = tiny_node()
    node["losses"] = "waypoint_l1"
    assert "model.losses must be a list" in build_error(node)


def test_losses_as_a_dict_of_labels():
    node = tiny_node()
    node["losses"] = {"main": {"name": "waypoint_l1", "weight": 0.5}}
    _, losses = build_model(node, SPEC)
    assert losses.names == ["waypoint_l1"] and losses.weights == [0.5]


def test_unknown_loss_argument_names_losses_node():
    with pytest.raises(CompositionError) as info:
        build_losses([{"name": "waypoint_l1", "stepweights": [1.0]}])
    msg = str(info.value)
    assert "loss 'waypoint_l1'" in msg and "did you mean 'step_weights'?" in msg
    assert "model.losses" in msg


def test_loss_weight_multiplies_the_total():
    torch.manual_seed(0)
    batch = SPEC.example_batch(3)
    outputs = {"waypoints": torch.randn(3, SPEC.horizon, 2)}
    term = build_component("loss", {"name": "waypoint_l1"})
    single = LossSet([("waypoint_l1", term, 2.0)])
    total, terms = single(batch, outputs)
    expected = outputs["waypoints"].abs().mean()
    assert terms["waypoint_l1"].item() == pytest.approx(expected.item())
    assert total.item() == pytest.approx(2.0 * expected.item())
    assert total.item() != pytest.approx(terms["waypoint_l1"].item())
    # and through build_losses with the YAML weight
    total2, _ = build_losses([{"name": "waypoint_l1", "weight": 2.0}])(batch, outputs)
    assert total2.item() == pytest.approx(total.item())


def test_duplicate_loss_terms():
    node = tiny_node()
    node["losses"] = [{"name": "waypoint_l1"}, {"name": "waypoint_l1", "weight": 2.0}]
    with pytest.raises(CompositionError, match="^Two losses report a term named 'waypoint_l1'"):
        build_model(node, SPEC)  # caught by the build's dry run, before any training
    _, losses = build_model(node, SPEC, check=False)
    batch = SPEC.example_batch(2)
    with pytest.raises(CompositionError, match="term named 'waypoint_l1'"):
        losses(batch, {"waypoints": torch.zeros(2, SPEC.horizon, 2)})


# --------------------------------------------------------------------------- data spec


def _source(horizon: int = 4) -> SyntheticSource:
    spec = {
        "image_channels": 3,
        "image_size": 16,
        "ego_dim": 5,
        "goal_dim": 5,
        "horizon": horizon,
        "history": 2,
        "stride": 1,
    }
    return SyntheticSource(spec, train_windows=4, val_windows=2)


def test_declared_spec_matches_source():
    source = _source()
    declared = {
        "image_channels": 3,
        "image_size": 16,
        "ego_dim": 5,
        "goal_dim": 5,
        "horizon": 4,
        "history": 2,
        "stride": 1,
    }
    dm = DrivingDataModule(source, batch_size=2, spec=declared)
    assert dm.spec.horizon == 4 and dm.spec.image_size == (16, 16)


def test_declared_spec_differs_from_source():
    source = _source(horizon=4)
    declared = {"image_channels": 3, "image_size": 16, "horizon": 6}
    with pytest.raises(DataError) as info:
        DrivingDataModule(source, spec=declared)
    msg = str(info.value)
    assert "data.spec.horizon=6" in msg and "horizon=4" in msg
    assert "synthetic TEST data" in msg  # names the source


def test_declared_spec_image_size_mismatch():
    with pytest.raises(DataError, match=r"data.spec.image_size=32 .*image_size=\(16, 16\)"):
        DrivingDataModule(_source(), spec={"image_size": 32})


def test_declared_spec_unknown_key():
    with pytest.raises(DataError, match="unknown key 'horizn'"):
        DrivingDataModule(_source(), spec={"horizn": 4})


def test_errors_are_drivelab_errors():
    for err in (CompositionError, DataError, UnknownPluginError):
        assert issubclass(err, DrivelabError)


# --------------------------------------------------------------------------- CLI


def _first_line(text: str) -> str:
    return next((line for line in text.splitlines() if line.strip()), "")


@pytest.mark.parametrize(
    "override,error,needle",
    [
        (
            "model.planner.name=mlpp",
            "UnknownPluginError",
            "No plugin named 'mlpp' in group 'drivelab.planners'",
        ),
        (
            "model.temporal.dim=8",
            "CompositionError",
            "encoder 'cnn' out_dim=32 but temporal 'none' in_dim=8",
        ),
    ],
    ids=["unknown-plugin", "width-mismatch"],
)
def test_cli_config_error(tmp_path, override, error, needle, run_here):
    run_dir = tmp_path / "run"
    proc = train(run_dir, override, "model.width=32", cwd=tmp_path, run=run_here)
    assert proc.returncode == 2, proc.stderr[-3000:]
    first = _first_line(proc.stderr)
    assert first.startswith(f"drivelab: {error}"), proc.stderr[-3000:]
    assert needle in first
    assert (
        "Traceback" not in proc.stderr
        and "Set the environment variable HYDRA_FULL_ERROR" not in proc.stderr
    )
    assert not (run_dir / "metrics.json").exists()
    status = json.loads((run_dir / "status.json").read_text())
    assert status["status"] == "failed"
    assert status["error_type"] == error and needle in status["error"]
    assert not (run_dir / "checkpoints").exists()


def test_loss_arguments_that_contradict_the_data_fail_before_training():
    """waypoint_l1 step_weights of length 2 against horizon 4: caught by the build's dry run."""
    node = tiny_node()
    node["losses"] = [{"name": "waypoint_l1", "step_weights": [1.0, 1.0]}]
    with pytest.raises(CompositionError, match="losses .*waypoint_l1.* fail .*2 entries"):
        build_model(node, SPEC)
