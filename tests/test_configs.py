"""The config tree: every option of every group composes, instantiates and builds.

In the style of lightning-hydra-template's ``tests/test_configs.py``: options are discovered
from the YAML files under ``conf/`` (a new file is tested without editing this module), each
is composed with ``scale=smoke`` through :func:`drivelab.config.compose`, and the nodes the
training CLI instantiates (data, model, trainer, callbacks, logger) are built for real.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from drivelab import registry
from drivelab.config import CONF_DIR, SWEEPS_DIR, compose, cpu_count
from drivelab.contracts import DataSpec
from drivelab.errors import CompositionError
from drivelab.model import DrivingModel, LossSet, build_model

from fakedist import fake_site  # noqa: F401

# --------------------------------------------------------------------------- discovery

#: Config groups whose options the training CLI instantiates, as folders under conf/.
GROUPS = (
    "data",
    "model",
    "model/encoder",
    "model/temporal",
    "model/planner",
    "trainer",
    "callbacks",
    "logger",
    "paths",
    "scale",
    "experiment",
    "collect",
    "expert",  # drivelab.collect's only (not in train.yaml): tests/test_collect_checkpoint.py
    "eval",
    "controller",
    "hydra/launcher",  # composed with every sweep in tests/test_launchers.py
)
#: Groups of the RL command (conf/rl.yaml), composed and built in tests/test_rl_configs.py.
RL_GROUPS = ("env", "rl_scale")
#: Folders of YAML files a command reads itself, not Hydra options: drivelab.robustness's
#: shifts (conf/robustness/*.yaml), validated and driven in tests/test_robustness.py.
COMMAND_FILES = ("robustness",)
#: YAML files under conf/ that are not an option of one of GROUPS.
NOT_IN_A_GROUP = {
    "train.yaml",
    "robustness.yaml",
    "dagger.yaml",  # drivelab.dagger's primary config: tests/test_dagger.py
    "rl.yaml",
    "evaluate.yaml",
    "openloop.yaml",
    "raters.yaml",
    "hydra/default.yaml",
    "hydra/help/drivelab.yaml",  # --help's text: tests/test_hydra_flags.py
}


def options(group: str) -> list[str]:
    """Option names of ``group``: the YAML files directly in ``conf/<group>/``."""
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def all_yaml() -> list[Path]:
    return sorted([*CONF_DIR.rglob("*.yaml"), *SWEEPS_DIR.rglob("*.yaml")])


def _params(*groups: str) -> list:
    return [pytest.param(g, o, id=f"{g}={o}") for g in groups for o in options(g)]


# --------------------------------------------------------------------------- fixtures


@pytest.fixture
def hydra_cfg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator:
    """``make(*overrides)``: compose with scale=smoke and paths in tmp_path, set HydraConfig."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    monkeypatch.delenv("DRIVELAB_ROOT", raising=False)
    out = tmp_path / "out"

    def make(*overrides: str) -> DictConfig:
        data = [] if any(o.startswith("data=") for o in overrides) else ["data=synthetic"]
        cfg = compose(
            [
                "scale=smoke",
                *data,
                f"paths.root_dir={tmp_path}",
                f"paths.output_dir={out}",
                *overrides,
            ],
            return_hydra_config=True,
        )
        HydraConfig().set_config(cfg)
        return cfg

    make.out = out  # type: ignore[attr-defined]
    try:
        yield make
    finally:
        HydraConfig.instance().cfg = None


def smoke() -> DictConfig:
    """What scale=smoke sets (read from its file, so the tests follow edits to it)."""
    return OmegaConf.load(CONF_DIR / "scale" / "smoke.yaml")


def _class_name(target: str) -> str:
    return target.rsplit(".", 1)[-1]


# --------------------------------------------------------------------------- the tree itself


def test_groups_are_discovered():
    """Every group has options and train.yaml's default for it is one of them."""
    defaults = OmegaConf.load(CONF_DIR / "train.yaml").defaults
    chosen = {k: v for d in defaults if isinstance(d, DictConfig) for k, v in d.items()}
    for group in GROUPS:
        found = options(group)
        assert found, f"conf/{group}/ has no options"
        if group in chosen and chosen[group] is not None:
            assert chosen[group] in found, (group, chosen[group], found)
    model_defaults = OmegaConf.load(CONF_DIR / "model" / "default.yaml").defaults
    for d in model_defaults:
        if isinstance(d, DictConfig):
            ((kind, name),) = d.items()
            assert name in options(f"model/{kind}"), (kind, name)


def test_every_yaml_belongs_to_a_tested_group():
    """A YAML file outside GROUPS would go untested here: add its group to GROUPS."""
    untested = []
    for path in CONF_DIR.rglob("*.yaml"):
        rel = path.relative_to(CONF_DIR)
        if rel.as_posix() in NOT_IN_A_GROUP:
            continue
        if rel.parent.as_posix() not in (*GROUPS, *RL_GROUPS, *COMMAND_FILES):
            untested.append(rel.as_posix())
    assert not untested


@pytest.mark.parametrize("path", all_yaml(), ids=lambda p: str(p.relative_to(CONF_DIR.parent)))
def test_yaml_loads(path: Path):
    cfg = OmegaConf.load(path)
    assert isinstance(cfg, DictConfig)
    assert len(cfg) > 0, f"{path} is empty"


# --------------------------------------------------------------------------- per option


@pytest.mark.parametrize("group,option", _params("data"))
def test_data_option(hydra_cfg, group, option):
    cfg = hydra_cfg(f"{group}={option}")
    if cfg.data.get("root"):  # on-disk data: write a small TEST dataset where the config looks
        from test_shards import ids_in, write_test_dataset

        episodes = [("test_straight", s, True, "straight", 60) for s in ids_in("train", 3)]
        episodes += [("test_straight", s, True, "straight", 60) for s in ids_in("val", 1)]
        front = cfg.data.spec.get("sensor", "topdown") == "front"
        write_test_dataset(
            Path(cfg.data.root), episodes, image=cfg.data.spec.image_size, front=front
        )
    elif "sources" in cfg.data.source:  # several datasets (data=mixture): one per source
        from test_mixture import write_config_sources

        write_config_sources(cfg)
    dm = instantiate(cfg.data)
    assert isinstance(dm, L.LightningDataModule)
    spec = dm.spec
    assert isinstance(spec, DataSpec)
    declared = OmegaConf.to_container(cfg.data.spec, resolve=True)
    size = declared["image_size"]
    assert spec.image_size == ((size, size) if isinstance(size, int) else tuple(size))
    assert spec.image_size == (smoke().data.spec.image_size,) * 2
    assert spec.horizon == declared["horizon"] and spec.history == declared["history"]
    batch = next(iter(dm.train_dataloader()))
    b = cfg.data.batch_size
    if dm.batching == "chunks":  # windows cut from chunks of frames (drivelab.data.chunks)
        chunk = batch["chunk"]
        assert chunk["image"].shape[2:] == (spec.image_channels, *spec.image_size)
        assert chunk["mask"].shape == chunk["image"].shape[:2]
        b = len(batch["window_index"])
        assert 0 < b <= cfg.data.batch_size + 64 and batch["history_index"].shape == (
            b,
            spec.history,
        )
    else:
        assert batch["image"].shape == (b, spec.image_channels, *spec.image_size)
        assert batch["history_image"].shape == (
            b,
            spec.history,
            spec.image_channels,
            *spec.image_size,
        )
    assert batch["waypoints"].shape == (b, spec.horizon, 2)
    assert batch["goal"].shape == (b, spec.goal_dim) and batch["ego"].shape == (b, spec.ego_dim)


@pytest.mark.parametrize(
    "group,option", _params("model", "model/encoder", "model/temporal", "model/planner")
)
def test_model_option_builds(hydra_cfg, group, option):
    cfg = hydra_cfg(f"{group}={option}")
    dm = instantiate(cfg.data)
    model, losses = build_model(cfg.model, dm.spec)
    assert isinstance(model, DrivingModel) and isinstance(losses, LossSet)
    for kind in ("encoder", "temporal", "planner"):
        assert getattr(model, kind).plugin_name == cfg.model[kind].name
    if group != "model":
        kind = group.split("/")[1]
        assert (
            getattr(model, kind).plugin_name
            == OmegaConf.load(CONF_DIR / group / f"{option}.yaml").name
        )
    model.eval()
    with torch.no_grad():
        out = model(dm.spec.example_batch(2))
    assert out["waypoints"].shape == (2, dm.spec.horizon, 2)
    total, terms = losses(dm.spec.example_batch(2), out)
    assert total.ndim == 0 and terms


@pytest.mark.parametrize("group,option", _params("trainer"))
def test_trainer_option(hydra_cfg, tmp_path, group, option):
    cfg = hydra_cfg(f"{group}={option}")
    trainer = instantiate(cfg.trainer, logger=False, callbacks=[], default_root_dir=str(tmp_path))
    assert isinstance(trainer, L.Trainer)
    assert trainer.max_epochs == cfg.trainer.max_epochs == smoke().trainer.max_epochs
    assert trainer.logger is None


@pytest.mark.parametrize("group,option", _params("callbacks"))
def test_callbacks_option(hydra_cfg, group, option):
    cfg = hydra_cfg(f"{group}={option}")
    assert len(cfg.callbacks) > 0
    for key, node in cfg.callbacks.items():
        cb = instantiate(node)
        assert isinstance(cb, L.Callback), key
        assert type(cb).__name__ == _class_name(node._target_), key
        if isinstance(cb, L.pytorch.callbacks.ModelCheckpoint) and cb.dirpath is not None:
            assert Path(cb.dirpath).is_relative_to(hydra_cfg.out), cb.dirpath


@pytest.mark.parametrize("group,option", _params("logger"))
def test_logger_option(hydra_cfg, group, option):
    cfg = hydra_cfg(f"{group}={option}")
    assert len(cfg.logger) > 0
    for key, node in cfg.logger.items():
        lg = instantiate(node)
        assert isinstance(lg, L.pytorch.loggers.Logger), key
        assert type(lg).__name__ == _class_name(node._target_), key
        assert Path(lg.save_dir).is_relative_to(hydra_cfg.out), (key, lg.save_dir)
        if "wandb" in node._target_.lower():
            # no account, no network: must stay offline
            assert node.offline is True
            assert lg._offline is True
            assert lg._experiment is None  # instantiating does not start a run


@pytest.mark.parametrize("group,option", _params("paths"))
def test_paths_option(hydra_cfg, tmp_path, group, option):
    cfg = hydra_cfg(f"{group}={option}")
    paths = OmegaConf.to_container(cfg.paths, resolve=True)
    assert paths["root_dir"] == str(tmp_path)
    assert paths["output_dir"] == str(hydra_cfg.out)
    for key in ("data_dir", "log_dir"):
        assert Path(paths[key]).is_relative_to(tmp_path), key


@pytest.mark.parametrize("group,option", _params("experiment"))
def test_experiment_composes_and_builds(hydra_cfg, group, option):
    base = hydra_cfg()
    cfg = hydra_cfg(f"{group}={option}")
    # an experiment names its runs (outputs/<task_name>/...) so they do not mix with `train`
    assert cfg.task_name == option
    assert cfg.scale_name == "smoke"
    # it changes the model (but experiment=plain, which names the default one for a study)
    same = OmegaConf.to_container(cfg.model, resolve=True) == OmegaConf.to_container(
        base.model, resolve=True
    )
    assert same == (option == "plain")
    dm = instantiate(cfg.data)
    model, _ = build_model(cfg.model, dm.spec)
    with torch.no_grad():
        assert model.eval()(dm.spec.example_batch(2))["waypoints"].shape == (2, dm.spec.horizon, 2)


def test_experiments_take_effect(hydra_cfg):
    """The two shipped experiments really change the built model."""
    if not {"mean_pool", "wide_encoder"} <= set(options("experiment")):
        pytest.skip("the shipped experiments were renamed")
    dm = instantiate(hydra_cfg().data)
    model, _ = build_model(hydra_cfg("experiment=mean_pool").model, dm.spec)
    assert model.planner.pool == "mean" and not hasattr(model.planner, "attn")
    model, _ = build_model(hydra_cfg("experiment=wide_encoder").model, dm.spec)
    convs = [m for m in model.encoder.backbone if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [32, 64, 128]


# --------------------------------------------------------------------------- scales


@pytest.mark.parametrize("scale", options("scale"))
def test_scale_composes(scale):
    cfg = compose([f"scale={scale}"])
    assert cfg.scale_name == scale
    assert windows_seen(cfg) > 0
    if cfg.data.source.train_windows is not None:  # small: every window of the dataset
        assert cfg.data.source.train_windows > 0 and cfg.data.source.val_windows > 0
    # the scale changes sizes only: the plugins are the defaults
    base = compose([])
    for kind in ("encoder", "temporal", "planner"):
        assert cfg.model[kind].name == base.model[kind].name
    # widths are interpolated, so they follow the scale
    assert cfg.model.encoder.out_dim == cfg.model.planner.in_dim == cfg.model.width


def windows_seen(cfg: DictConfig) -> int:
    """Training windows a run of ``cfg`` sees: windows_budget, else epochs x windows."""
    if cfg.get("windows_budget") is not None:
        assert cfg.trainer.max_steps * cfg.data.batch_size >= cfg.windows_budget
        return int(cfg.windows_budget)
    return int(cfg.trainer.max_epochs * cfg.data.source.train_windows)


def test_scale_sizes_grow():
    assert {"smoke", "small", "paper"} <= set(options("scale"))
    cfgs = {s: compose([f"scale={s}"]) for s in ("smoke", "small", "paper")}
    seen = [windows_seen(cfgs[s]) for s in ("smoke", "small", "paper")]
    assert seen[0] < seen[1] < seen[2], seen
    episodes = [cfgs[s].eval.episodes_per_scenario for s in ("smoke", "small", "paper")]
    assert episodes[0] < episodes[1] < episodes[2], episodes


def test_scale_sets_sizes_and_an_experiment_wins_over_it():
    """train.yaml puts experiment after scale (as rl.yaml): `scale=` sets the sizes an
    experiment leaves alone; a size the experiment sets (its batch size) holds at every scale."""
    cfg = compose(["experiment=mean_pool", "scale=smoke"])
    sm = smoke()
    assert cfg.model.planner.pool == "mean" and cfg.model.width == sm.model.width
    assert cfg.data.spec.image_size == sm.data.spec.image_size
    assert cfg.trainer.max_epochs == sm.trainer.max_epochs
    assert cfg.data.source.train_windows == sm.data.source.train_windows
    assert sm.data.batch_size != 256
    for scale in ("smoke", "small", "paper"):
        cfg = compose(["experiment=tex_batching/chunks_b256", f"scale={scale}"])
        assert cfg.data.batch_size == 256, scale


# --------------------------------------------------------------------------- sweeps


def _compose_sweep(*overrides: str) -> DictConfig:
    return compose(
        [f"hydra.searchpath=[file://{CONF_DIR}]", *overrides],
        config_name="example",
        config_dir=SWEEPS_DIR,
        return_hydra_config=True,
    )


def test_drivelab_cpus_caps_the_default_jobs_and_workers(monkeypatch):
    """$DRIVELAB_CPUS caps what the defaults count (never raises it past the cores here);
    anything but a whole number >= 1 is refused naming the variable."""
    monkeypatch.delenv("DRIVELAB_CPUS", raising=False)
    cores = cpu_count()
    monkeypatch.setenv("DRIVELAB_CPUS", "1")
    assert cpu_count() == 1
    cfg = _compose_sweep("scale=smoke")
    assert cfg.hydra.launcher.n_jobs == 1 and cfg.workers == 1
    monkeypatch.setenv("DRIVELAB_CPUS", str(cores + 7))
    assert cpu_count() == cores
    for bad in ("0", "two", "-1", "1.5"):
        monkeypatch.setenv("DRIVELAB_CPUS", bad)
        with pytest.raises(CompositionError, match=f"DRIVELAB_CPUS={bad!r}"):
            cpu_count()


def test_sweep_example_composes():
    cfg = _compose_sweep("scale=smoke")
    assert "JoblibLauncher" in cfg.hydra.launcher._target_
    assert cfg.hydra.launcher.n_jobs == cpu_count() >= 1
    assert str(cfg.hydra.mode) == "RunMode.MULTIRUN"
    params = OmegaConf.to_container(cfg.hydra.sweeper.params)
    assert params == {"model.optimizer.lr": "1.0e-3,3.0e-3", "seed": "0,1"}
    # `train` came from conf/ through the search path, then the sweep file and the override
    assert cfg.task_name == "sweep_example" and cfg.torch_threads == 1
    assert cfg.scale_name == "smoke" and cfg.model.encoder.name == "cnn"
    assert cfg.model.optimizer.lr == 1.0e-3


def _compose_study(study: str, *overrides: str) -> DictConfig:
    return compose(
        [f"hydra.searchpath=[file://{CONF_DIR}]", *overrides],
        config_name=study,
        config_dir=SWEEPS_DIR,
    )


@pytest.mark.parametrize(
    "study,small", [("byol_table4", 51200), ("tex_k2k3", 38400), ("tex_k3", 38400)]
)
def test_a_study_budget_holds_at_its_scale_only(study, small):
    """sweeps/budget/<study>/<scale>.yaml: the study's own windows budget at `small`; the
    other scales keep theirs, and windows_budget=... on the command line wins."""
    assert _compose_study(study, "scale=small").windows_budget == small
    for scale in ("smoke", "paper"):
        plain = compose([f"scale={scale}"]).windows_budget
        assert _compose_study(study, f"scale={scale}").windows_budget == plain
    assert _compose_study(study, "scale=small", "windows_budget=640").windows_budget == 640


def test_sweep_example_with_plugin_config_folder(fake_site):  # noqa: F811
    """A plugin's config folder is merged into the sweep's own hydra.searchpath override
    (beside the config folders of the plugins installed here, e.g. drivelab-tex)."""
    fake_site(
        "dltest-sweepconf",
        "0.1",
        {registry.CONF: {"dltest_sweepconf": "dltest_sweepconf_pkg.conf"}},
        {
            "dltest_sweepconf_pkg/__init__.py": "",
            "dltest_sweepconf_pkg/conf/__init__.py": "",
            "dltest_sweepconf_pkg/conf/model/planner/dltest_plan.yaml": (
                "name: mlp\nin_dim: ${model.width}\ngoal_dim: ${data.spec.goal_dim}\n"
                "ego_dim: ${data.spec.ego_dim}\nhorizon: ${data.spec.horizon}\nhidden: 7\n"
            ),
        },
    )
    cfg = _compose_sweep("scale=smoke", "model/planner=dltest_plan")
    assert cfg.model.planner.hidden == 7  # from the plugin's folder
    assert cfg.model.encoder.name == "cnn"  # from conf/
    assert "JoblibLauncher" in cfg.hydra.launcher._target_
    paths = [str(p) for p in cfg.hydra.searchpath]
    assert paths[0] == f"file://{CONF_DIR}"
    assert any("dltest_sweepconf_pkg" in p for p in paths[1:]), paths


@pytest.mark.parametrize("option", options("controller"))
def test_controller_option_builds_the_pid(hydra_cfg, option):
    from drivelab.sim.control import PIDController

    cfg = hydra_cfg(f"controller={option}")
    controller = PIDController(**cfg.controller)
    action = controller.control(
        np.array([[2.5, 0.0], [5.0, 0.0], [7.5, 0.0], [10.0, 0.0]], np.float32), 5.0
    )
    assert action.shape == (2,) and abs(float(action[1])) < 1e-6


def test_collect_and_eval_nodes_follow_the_scale(hydra_cfg):
    from drivelab.commands.collect import planned_episodes
    from drivelab.sim.suite import suite_names

    cfg = hydra_cfg()
    smoke_cfg = smoke()
    planned = planned_episodes(OmegaConf.to_container(cfg.collect, resolve=True))
    assert len(planned) == len(suite_names()) * smoke_cfg.collect.episodes_per_scenario
    assert cfg.eval.first_seed > max(seed for _, seed in planned)
    assert cfg.eval.episodes_per_scenario == smoke_cfg.eval.episodes_per_scenario


def test_evaluate_config_composes():
    cfg = compose(["agent=oracle", "episodes=2", "scale=smoke"], config_name="evaluate")
    assert cfg.agent == "oracle" and cfg.episodes == 2 and cfg.task_name == "evaluate"
    assert "controller" in cfg and "eval" in cfg
