"""trainer.precision=bf16-mixed and model.compile for every study's model, on a CPU.

Every imitation model a study in sweeps/ trains is composed at scale=smoke, and its total
loss on one fixed random batch (weights at init) is compared between float32 and bf16
autocast, then between eager and compiled forwards. Tolerances (stated in docs/performance.md):

- bf16 autocast: ``|loss_bf16 - loss_fp32| <= BF16_RTOL * |loss_fp32| + BF16_ATOL``. bfloat16
  keeps 8 mantissa bits (about 0.4% per rounding) and the losses of small values (BYOL's
  2 - 2 cos, a few hundredths at init) lose the most, relatively;
- torch.compile: the same kernels' maths reordered, ``COMPILE_RTOL`` relative.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
import yaml
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf

from drivelab.compiling import compile_components, compile_options, compile_targets
from drivelab.compose import build_component, example_chunk_batch
from drivelab.config import CONF_DIR, SWEEPS_DIR, compose
from drivelab.config.checks import _spec
from drivelab.errors import CompositionError
from drivelab.model import build_model

BF16_RTOL, BF16_ATOL = 0.05, 0.02
COMPILE_RTOL = 1e-4
#: in the fast tier (the default model and the full TEX-Drive); the slow tier runs every case
FAST_CASES = ("example", "tex_table4/ktp_emoe")


def study_experiments() -> Iterator[tuple[str, str | None]]:
    """(study, experiment) for every imitation study in sweeps/ (its first default is
    ``train``), each experiment its sweeper names (or the study's own when it names none)."""
    for path in sorted(SWEEPS_DIR.glob("*.yaml")):
        doc = yaml.safe_load(path.read_text())
        if not doc.get("defaults") or doc["defaults"][0] != "train":
            continue
        params = ((doc.get("hydra") or {}).get("sweeper") or {}).get("params") or {}
        names = str(params["experiment"]).split(",") if "experiment" in params else [None]
        for name in names:
            yield path.stem, name.strip() if name else None


def _models() -> list:
    """One case per experiment (several studies train the same one: Tables 3 and 4, the
    TEX-Drive sweeps over tex_drive); a study without experiments is its own case."""
    seen: dict[str, tuple[str, str | None]] = {}
    for study, exp in study_experiments():
        seen.setdefault(exp or study, (study, exp))
    return [
        pytest.param(s, e, id=key, marks=() if key in FAST_CASES else pytest.mark.slow)
        for key, (s, e) in seen.items()
    ]


def _compose_study(study: str, experiment: str | None, tmp_path: Path, *more: str):
    overrides = [
        f"hydra.searchpath=[file://{CONF_DIR}]",
        "scale=smoke",
        f"paths.root_dir={tmp_path}",
    ]
    if experiment:
        overrides.append(f"experiment={experiment}")
    cfg = compose(
        [*overrides, *more], config_name=study, config_dir=SWEEPS_DIR, return_hydra_config=True
    )
    HydraConfig.instance().set_config(cfg)
    return cfg


def _random_like(value, gen: torch.Generator):
    """The dry-run batch with every float tensor drawn in [0, 1) (masks, indices kept)."""
    if torch.is_tensor(value) and value.is_floating_point():
        return torch.rand(value.shape, generator=gen)
    if isinstance(value, dict):
        return {k: _random_like(v, gen) for k, v in value.items()}
    return value


def _model_and_batch(cfg, *, compile_value=None):
    spec = _spec(cfg)
    node = OmegaConf.to_container(cfg.model, resolve=True)
    if compile_value is not None:
        node["compile"] = compile_value
    torch.manual_seed(0)
    model, losses = build_model(node, spec)
    planner = model.planner
    if hasattr(planner, "anchors_loaded"):  # the diffusion planner's vocabulary: data-derived
        planner.anchors_loaded.fill_(True)  # (a smoke run builds it); its anchors stay at init
    recurrent = bool(getattr(model.temporal, "recurrent", False))
    batch = example_chunk_batch(spec) if recurrent else spec.example_batch(4)
    return model.train(), losses, _random_like(batch, torch.Generator().manual_seed(0))


def _loss(model, losses, batch) -> torch.Tensor:
    torch.manual_seed(1)  # the same noise draws (diffusion timesteps, dropout) on both sides
    total = losses(batch, model(batch))
    return total[0] if isinstance(total, tuple) else total


def test_every_imitation_study_is_covered():
    """The list below the tests reads sweeps/: a study added there is tested here."""
    studies = {s for s, _ in study_experiments()}
    assert {"tex_table4", "oxav_table2", "byol_table4", "tex_k2k3"} <= studies


@pytest.mark.parametrize("study,experiment", _models())
def test_bf16_autocast_loss_is_finite_and_near_fp32(study, experiment, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    model, losses, batch = _model_and_batch(_compose_study(study, experiment, tmp_path))
    fp32 = _loss(model, losses, batch)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        bf16 = _loss(model, losses, batch)
    assert torch.isfinite(bf16), (study, experiment, float(bf16))
    bf16.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    bf16, fp32 = float(bf16), float(fp32)
    assert abs(bf16 - fp32) <= BF16_RTOL * abs(fp32) + BF16_ATOL, (bf16, fp32)


def test_bf16_mixed_training_clips_gradients(tmp_path, monkeypatch):
    """Lightning's AMP plugin refuses to clip beside the fused AdamW; drivelab's hook clips
    under bf16-mixed all the same: the gradients the optimiser steps with have norm <= the
    clip (AdamW's step is scale-free, so the weights would hardly show it)."""
    import lightning as L
    from hydra.utils import instantiate

    from drivelab.training.imitation import ImitationModule

    monkeypatch.chdir(tmp_path)
    cfg = compose(
        ["scale=smoke", "data=synthetic", f"paths.root_dir={tmp_path}"], return_hydra_config=True
    )
    HydraConfig.instance().set_config(cfg)
    dm = instantiate(cfg.data)
    seen: list[float] = []

    class Probe(L.Callback):
        """The gradient norm the optimiser stepped with (read after its step: the
        closure, with Lightning's clip, runs inside it)."""

        def on_train_start(self, trainer, module):
            def norm(optimizer, args, kwargs):
                grads = [p.grad for g in optimizer.param_groups for p in g["params"]]
                grads = [g.flatten() for g in grads if g is not None]
                seen.append(float(torch.cat(grads).norm()))

            trainer.optimizers[0].register_step_post_hook(norm)

    for clip in (None, 1e-3):
        module = ImitationModule(
            model=OmegaConf.to_container(cfg.model, resolve=True),
            spec=asdict(dm.spec),
            optimizer=OmegaConf.to_container(cfg.model.optimizer, resolve=True),
        )
        L.Trainer(
            precision="bf16-mixed",
            gradient_clip_val=clip,
            max_steps=2,
            logger=False,
            enable_checkpointing=False,
            enable_progress_bar=False,
            callbacks=[Probe()],
            default_root_dir=tmp_path,
        ).fit(module, datamodule=dm)
    unclipped, clipped = seen[:2], seen[2:]
    assert min(unclipped) > 1e-2 and max(clipped) <= 1e-3 * 1.001, seen


def test_compile_options_refuse_what_torch_compile_does_not_take():
    assert compile_options(False) is None and compile_options(None) is None
    assert compile_options(True) == {}
    assert compile_options({"backend": "aot_eager", "mode": None}) == {"backend": "aot_eager"}
    with pytest.raises(CompositionError, match="unknown key"):
        compile_options({"backnd": "inductor"})
    with pytest.raises(CompositionError, match="true, false"):
        compile_options("yes")


def test_compile_keeps_parameter_names_and_compiles_each_target():
    """nn.Module.compile in place: a checkpoint's keys stay the eager model's."""
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2))
    keys = list(net.state_dict())
    assert compile_components([net], {"backend": "eager"}) == 1
    assert list(net.state_dict()) == keys
    assert net._compiled_call_impl is not None
    assert compile_components([net], False) == 0


def test_an_acting_planner_compiles_its_networks():
    """An RL planner's act and update call its networks, not its forward: those compile."""
    sac = build_component("planner", {"name": "sac", "in_dim": 8, "goal_dim": 5, "ego_dim": 5})
    targets = compile_targets(sac)
    assert sac.actor in targets and all(c in targets for c in sac.critics)


def _architecture(cfg) -> str:
    """The components a model composes (names, widths, losses): hyper-parameter variants of
    one model (Table 3's mu and tau, the batching study's batch sizes) share it."""
    node = OmegaConf.to_container(cfg.model, resolve=True)
    keep = {k: node[k] for k in ("encoder", "temporal", "planner") if k in node}
    keep["losses"] = sorted(str(loss.get("name")) for loss in node.get("losses") or [])
    keep["batching"] = str(cfg.data.get("batching", ""))
    return yaml.safe_dump(keep, sort_keys=True)


_COMPILED: dict[str, str] = {}

#: compiled by inductor (minutes each on a CPU: its C++ codegen); every other case by
#: aot_eager, which traces the same graphs (dynamo, AOT autograd) without generating code
INDUCTOR_CASES = ("example", "tex_table4/ktp_emoe", "oxav/diffusion_ltf")


@pytest.mark.slow
@pytest.mark.parametrize("study,experiment", [pytest.param(*p.values, id=p.id) for p in _models()])
def test_compiled_model_matches_eager(study, experiment, tmp_path, monkeypatch):
    """model.compile on every study's model: the same loss as eager on a fixed batch, and
    finite gradients. Inductor draws its own random numbers unless told to fall back to
    eager's (the diffusion planner's timesteps and noise): the test tells it to."""
    import torch._inductor.config as inductor_config

    monkeypatch.chdir(tmp_path)
    # a cache of its own: two workers compiling into one cache race on its files
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))
    cfg = _compose_study(study, experiment, tmp_path)
    case = experiment or study
    backend = {} if case in INDUCTOR_CASES else {"backend": "aot_eager"}
    arch = _architecture(cfg)
    if case not in INDUCTOR_CASES and _COMPILED.setdefault(arch, case) != case:
        pytest.skip(f"the same components as {_COMPILED[arch]} (only hyper-parameters differ)")
    eager = _loss(*_model_and_batch(cfg))
    model, losses, batch = _model_and_batch(cfg, compile_value=backend or True)
    with inductor_config.patch(fallback_random=True):
        compiled = _loss(model, losses, batch)
        compiled.backward()
    assert torch.isfinite(compiled)
    compiled, eager = float(compiled.detach()), float(eager.detach())
    assert abs(compiled - eager) <= COMPILE_RTOL * abs(eager) + 1e-6, (compiled, eager)
    torch._dynamo.reset()


@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        pytest.param(["model.compile=true"], id="sac-compiled"),
        pytest.param(["experiment=think2drive/dreamer"], id="dreamer"),
    ],
)
def test_rl_trains_under_bf16_mixed(tmp_path, args):
    """An RL run under bf16-mixed ends with its updates done: a non-finite update loss
    would have stopped it (ReinforcementModule's DivergenceError), and bfloat16 actions
    reach the envs as float32."""
    from drivelab.testing import cli_ok, read_json

    run = tmp_path / "run"
    cli_ok(
        tmp_path,
        "-m",
        "drivelab.rl",
        "scale=smoke",
        "trainer.precision=bf16-mixed",
        "evaluate=false",
        f"hydra.run.dir={run}",
        *args,
    )
    metrics = read_json(run / "metrics.json")
    assert metrics["updates"] > 0 and metrics["env_steps"] > 0
