"""The config is checked before any work starts (drivelab.config.checks, drivelab.config.schema,
drivelab.config.cli): every problem at once, one paragraph, exit status 2, nothing started.

Configs are composed in-process; the command line runs in-process too (``main()`` with
``sys.argv``), since what is tested is drivelab's handling, not the interpreter.
"""

from __future__ import annotations

import ast
import errno
import json
import os
import subprocess
from pathlib import Path

import pytest
from hydra.core.hydra_config import HydraConfig
from hydra.errors import ConfigCompositionException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ValidationError

from drivelab.commands import collect, evaluate, train
from drivelab.config import CONF_DIR, checks, compose
from drivelab.config.checks import ConfigError, OutputDirError, check_config
from drivelab.errors import CompositionError, UnknownPluginError
from drivelab.sim.suite import SCENARIOS
from drivelab.testing import cli_runner

from conftest import REPO, read_json


@pytest.fixture
def make(tmp_path, monkeypatch):
    """``make(*overrides, name="train")``: compose at scale=smoke with paths in tmp_path
    (no dataset there) and HydraConfig set, as in a job."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DRIVELAB_ROOT", raising=False)
    monkeypatch.setenv("WANDB_MODE", "offline")

    def build(*overrides: str, name: str = "train") -> DictConfig:
        cfg = compose(
            [
                "scale=smoke",
                f"paths.root_dir={tmp_path}",
                f"hydra.run.dir={tmp_path / 'run'}",
                *overrides,
            ],
            config_name=name,
            return_hydra_config=True,
        )
        with_runtime = cfg.copy()
        OmegaConf.update(with_runtime, "hydra.runtime.output_dir", str(tmp_path / "run"))
        HydraConfig.instance().set_config(with_runtime)
        job = cfg.copy()
        OmegaConf.set_struct(job, False)
        del job["hydra"]
        OmegaConf.set_struct(job, True)
        return job

    try:
        yield build
    finally:
        HydraConfig.instance().cfg = None


@pytest.fixture
def cli(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    with cli_runner(monkeypatch, capfd) as run:
        yield run


# --------------------------------------------------------------------------- config before data


def test_a_mistyped_planner_is_named_before_the_missing_dataset(make, tmp_path):
    """data=expert (the default) and no dataset in this checkout: the planner is named."""
    cfg = make("model.planner.name=mlpp")
    assert not Path(cfg.data.root).exists()
    run_dir = tmp_path / "run"
    with pytest.raises(UnknownPluginError, match="No plugin named 'mlpp'.*Did you mean: mlp"):
        train.run(cfg, run_dir=run_dir)
    status = read_json(run_dir / "status.json")
    assert status["status"] == "failed" and status["error_type"] == "UnknownPluginError"
    assert not (run_dir / "metrics.json").exists() and not (run_dir / "checkpoints").exists()
    with pytest.raises(UnknownPluginError):  # the pipeline too: before it would collect
        check_config(cfg, "pipeline")
    check_config(make(), "train", run_dir=tmp_path / "run2")  # the checks need no dataset


def test_every_problem_is_reported_at_once(make):
    cfg = make(
        "workers=0",
        "model.planner.name=mlpp",
        "+model.encoder.outdim=3",
        "collect.episodes_per_scenario=0",
        "model.optimizer.lr=-1.0",
    )
    with pytest.raises(ConfigError) as info:
        check_config(cfg, "pipeline")
    msg = str(info.value)
    assert msg.startswith("5 problems in the config, found before any work started: (1) ")
    for needle in (
        "workers=0: it must be an integer >= 1",
        "collect.episodes_per_scenario=0: it must be an integer >= 1",
        "model.optimizer.lr=-1.0: it must be a finite number >= 0",
        "UnknownPluginError: No plugin named 'mlpp'",
        "unknown argument 'outdim' (did you mean 'out_dim'?)",
    ):
        assert needle in msg, needle
    assert "\n" not in msg  # one paragraph


def test_widths_and_losses_are_checked_from_the_spec_alone(make):
    cfg = make("data=expert", "model.temporal.dim=8")
    with pytest.raises(CompositionError, match="out_dim=32 but temporal 'none' in_dim=8"):
        check_config(cfg, "train", run_dir=Path(cfg.paths.root_dir))
    cfg = make("+model.losses.0.step_weights=[1.0,1.0]")
    with pytest.raises(CompositionError, match="losses .*waypoint_l1.* fail"):
        check_config(cfg, "train", run_dir=Path(cfg.paths.root_dir))


# --------------------------------------------------------------------------- values, by schema


def test_a_wrong_type_is_rejected_by_hydra_through_the_schema(make):
    with pytest.raises(ConfigCompositionException) as info:
        make("trainer.max_epochs=abc")
    assert isinstance(info.value.__cause__, ValidationError)
    for bad in (
        "collect.episodes_per_scenario=many",
        "eval.scenarios=3",
        "data.batch_size=[1]",
        "controller.long_kp=fast",
    ):
        with pytest.raises(ConfigCompositionException):
            make(bad)


def test_a_wrong_type_on_the_command_line_is_one_paragraph_before_anything(cli, tmp_path):
    run_dir = tmp_path / "run"
    code, out = cli(
        train.main,
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        "trainer.max_epochs=abc",
        f"hydra.run.dir={run_dir}",
    )
    assert code == 2, out[-3000:]
    assert (
        "drivelab: ConfigError: trainer.max_epochs=abc: trainer.max_epochs takes null or "
        "an integer, not 'abc'"
    ) in out
    assert "Traceback" not in out and "HYDRA_FULL_ERROR" not in out
    assert not run_dir.exists() and not (tmp_path / "wandb").exists()  # nothing started


def test_deleting_a_typed_field_says_what_can_be_deleted(cli, tmp_path):
    """OmegaConf refuses ``~`` on a structured config's field; the error says so and names
    the forms that work (its entries, its value), instead of a type error about None."""
    run_dir = tmp_path / "run"
    code, out = cli(train.main, "scale=smoke", "~eval.variants", f"hydra.run.dir={run_dir}")
    assert code == 2, out[-3000:]
    assert (
        "drivelab: ConfigError: ~eval.variants: eval.variants is a field of drivelab's typed "
        "config schema and cannot be deleted"
    ) in out
    assert "~eval.variants.<name>" in out and "not None" not in out
    assert not run_dir.exists()


@pytest.mark.parametrize(
    "command,overrides,needle",
    [
        ("evaluate", ["agent=expert", "episodes=0"], "episodes=0: it must be null"),
        (
            "collect",
            ["collect.episodes_per_scenario=-3"],
            "collect.episodes_per_scenario=-3: it must be an integer >= 1",
        ),
        ("collect", ["workers=0"], "workers=0: it must be an integer >= 1"),
        ("evaluate", ["agent=expert", "workers=0"], "workers=0: it must be an integer >= 1"),
        ("evaluate", ["agent=expert", "eval.batch_envs=0"], "eval.batch_envs=0"),
    ],
    ids=[
        "episodes=0",
        "episodes_per_scenario=-3",
        "collect-workers=0",
        "evaluate-workers=0",
        "batch_envs=0",
    ],
)
def test_values_out_of_range_stop_the_command_before_any_worker(
    make, monkeypatch, tmp_path, command, overrides, needle
):
    def no_work(*args, **kwargs):
        raise AssertionError("work started")

    monkeypatch.setattr(evaluate, "evaluate", no_work)
    monkeypatch.setattr(collect, "collect", no_work)
    cfg = make(*overrides, name="evaluate" if command == "evaluate" else "train")
    task = evaluate.run if command == "evaluate" else collect._task
    with pytest.raises(ConfigError, match="it must be") as info:
        task(cfg)
    assert needle in str(info.value)
    assert not Path(cfg.data.root).exists()  # no dataset directory was made


def test_the_range_checks_are_the_schema_fields_ranges(make, monkeypatch):
    """One source per key: a range is a schema field's metadata, and the checks follow it
    (the range of data.batching lives on DataSchema only, its choices with the data layer)."""
    import dataclasses

    from drivelab.config import schema
    from drivelab.data.datamodule import BATCHINGS

    rules = {r.path: r for r in schema.range_rules()}
    batching = next(f for f in dataclasses.fields(schema.DataSchema) if f.name == "batching")
    assert rules["data.batching"].range is batching.metadata["range"]
    assert rules["data.batching"].range.want() == f"one of {', '.join(BATCHINGS)}"
    assert rules["episodes"].section == "evaluate" and rules["seed"].section == "root"
    assert rules["data.source.train_windows"].section == "data"  # an open node's known keys
    cfg = make("data=synthetic", "data.batching=sideways", "data.spec.history=-1")
    problems = [str(p) for p in checks.range_problems(cfg, ["data"])]
    assert problems == [
        "data.batching='sideways': it must be one of windows, chunks",
        "data.spec.history=-1: it must be an integer >= 0 (K1 history frames)",
    ]
    monkeypatch.setattr(checks, "RULES", [schema.Rule("data.batch_size", schema.Ints(99), "data")])
    assert [str(p) for p in checks.range_problems(cfg, ["data"])] == [
        "data.batch_size=16: it must be an integer >= 99"
    ]


def test_the_data_options_share_the_schema_defaults():
    """What every data option holds (the spec widths, the DataModule, the seed) is the
    schema's default, set in no YAML; an option's own values (batch size) are its YAML's."""
    from drivelab.config.schema import SpecSchema

    widths = {f: getattr(SpecSchema(), f) for f in ("image_channels", "ego_dim", "history")}
    for option in ("expert", "synthetic", "mixture", "expert_front"):
        raw = OmegaConf.load(CONF_DIR / "data" / f"{option}.yaml")
        assert "spec" not in raw or set(raw.spec) <= {"sensor"}, option
        assert "_target_" not in raw and "seed" not in raw, option
        cfg = compose([f"data={option}", "seed=7"])
        assert {k: cfg.data.spec[k] for k in widths} == widths, option
        assert cfg.data._target_ == "drivelab.data.DrivingDataModule" and cfg.data.seed == 7
    assert compose(["data=synthetic", "scale=small"]).data.batch_size == 32


def test_the_schemas_keep_every_key_and_type_of_the_yaml():
    """A schema adds only its defaults: the composed groups hold the YAML's keys and the
    schema's defaulted fields, and each literal value keeps its Python type (an int stays an
    int: config hashes are unchanged)."""
    import dataclasses

    from omegaconf import MISSING

    from drivelab.config.schema import SCHEMAS

    def defaulted(name: str) -> set[str]:
        return {f.name for f in dataclasses.fields(SCHEMAS[name][1]) if f.default != MISSING}

    files = {
        "trainer": "trainer/default.yaml",
        "data_expert": "data/expert.yaml",
        "data_synthetic": "data/synthetic.yaml",
        "data_mixture": "data/mixture.yaml",
        "collect": "collect/default.yaml",
        "eval": "eval/default.yaml",
        "controller": "controller/pid.yaml",
        "paths": "paths/default.yaml",
    }
    # options that extend another of their group: the schema after the base option
    extends = {"data_expert_front": "data/expert_front.yaml", "collect_front": "collect/front.yaml"}
    assert set(files) | set(extends) | {"openloop", "raters", "robustness"} == set(SCHEMAS)
    for name, rel in extends.items():
        group, option = rel.split("/")
        raw = OmegaConf.load(CONF_DIR / rel)
        assert f"/drivelab_schema/{name}@_here_" in raw.defaults, rel
        node = compose([f"{group}={option.removesuffix('.yaml')}", "~scale"])[group]
        for key in raw:
            if key != "defaults" and not OmegaConf.is_config(raw._get_node(key)):
                got, want = node._get_node(key)._value(), raw._get_node(key)._value()
                assert got == want and type(got) is type(want), (rel, key)
    for name, rel in files.items():
        group, option = rel.split("/")
        cfg = (
            compose(
                [f"{group}={option.removesuffix('.yaml')}", "~scale"], return_hydra_config=False
            )
            if group != "paths"
            else compose(["~scale"])
        )
        raw = OmegaConf.load(CONF_DIR / rel)
        assert raw.defaults[0] == f"/drivelab_schema/{name}@_here_", rel
        del raw["defaults"]
        node = cfg[group]
        assert set(node.keys()) == set(raw.keys()) | defaulted(name), rel

        def same(a, b, where):
            for key in b:
                va, vb = a._get_node(key), b._get_node(key)
                if OmegaConf.is_dict(vb) and OmegaConf.is_dict(va) and not va._is_interpolation():
                    assert list(va.keys()) == list(vb.keys()), f"{where}.{key}"
                    same(va, vb, f"{where}.{key}")
                elif not vb._is_interpolation() and not OmegaConf.is_config(vb):
                    got, want = va._value(), vb._value()
                    assert got == want and type(got) is type(want), (f"{where}.{key}", got, want)

        same(node, raw, group)


def test_plugin_nodes_stay_open_for_their_arguments(make):
    cfg = make("+model.planner.hiddn=8")  # composes: the plugin checks its own arguments
    with pytest.raises(
        CompositionError,
        match=r"unknown argument 'hiddn' \(did you mean "
        r"'hidden'\?\)",
    ):
        check_config(cfg, "train", run_dir=Path(cfg.paths.root_dir))


# --------------------------------------------------------------------------- plugin constructors


def test_any_constructor_exception_becomes_a_composition_error(make):
    """mlp's attention pooling: torch's MultiheadAttention asserts 7 % 4 == 0."""
    cfg = make("data=synthetic", "model.planner.in_dim=7")
    with pytest.raises(CompositionError) as info:
        check_config(cfg, "train", run_dir=Path(cfg.paths.root_dir))
    msg = str(info.value)
    assert msg.startswith("planner 'mlp' rejected its arguments {'in_dim': 7,")
    assert "AssertionError: embed_dim must be divisible by num_heads" in msg
    assert isinstance(info.value.__cause__, AssertionError)


def test_a_constructor_exception_on_the_command_line(cli, tmp_path):
    code, out = cli(
        train.main,
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        "model.planner.in_dim=7",
        f"hydra.run.dir={tmp_path / 'run'}",
    )
    assert code == 2 and "drivelab: CompositionError: planner 'mlp' rejected" in out, out[-2000:]
    assert "Traceback" not in out


# --------------------------------------------------------------------------- scenario names


@pytest.mark.parametrize("command", ["evaluate", "collect"])
def test_an_unknown_scenario_is_refused_before_any_worker(make, monkeypatch, command):
    def no_work(*args, **kwargs):
        raise AssertionError("a worker started")

    monkeypatch.setattr(evaluate, "evaluate", no_work)
    monkeypatch.setattr(collect, "collect", no_work)
    if command == "evaluate":
        cfg, task = (
            make("agent=expert", "eval.scenarios=[cut_inn,overtake]", name="evaluate"),
            evaluate.run,
        )
    else:
        cfg, task = make("collect.scenarios=[roundabot]"), collect._task
    with pytest.raises(ConfigError) as info:
        task(cfg)
    msg = str(info.value)
    assert "unknown scenario(s)" in msg and (
        "'cut_inn' (did you mean 'cut_in'?)" in msg
        or "'roundabot' (did you mean 'roundabout'?)" in msg
    )
    assert all(name in msg for name in SCENARIOS)  # the suite is listed


def test_mixture_sources_scenarios_are_checked(make):
    cfg = make("data=mixture", "data.source.sources.synth.collect.scenarios=[ramp_merge,nope]")
    with pytest.raises(
        ConfigError,
        match=r"data.source.sources.synth.collect.scenarios names "
        r"unknown scenario\(s\) 'nope'",
    ):
        check_config(cfg, "collect_mixture")


# --------------------------------------------------------------------------- misspelt arguments


def test_a_misspelt_plugin_argument_gets_the_plugins_message_on_both_paths(cli, tmp_path):
    """``model.temporal.lamda=2`` (Hydra: "not in struct") and ``+model.temporal.lamda=2``
    (composes; the plugin's signature check) print the same paragraph."""
    said = []
    for arg in ("model.temporal.lamda=2.0", "+model.temporal.lamda=2.0"):
        code, out = cli(
            train.main,
            "scale=smoke",
            "data=synthetic",
            "model/temporal=ktp",
            arg,
            f"hydra.run.dir={tmp_path / 'run'}",
        )
        assert code == 2, out[-3000:]
        assert "is not in struct" not in out and "HYDRA_FULL_ERROR" not in out
        said.append(next(line for line in out.splitlines() if line.startswith("drivelab:")))
    assert said[0] == said[1]
    assert said[0].startswith(
        "drivelab: CompositionError: temporal 'ktp': unknown argument "
        "'lamda' (did you mean 'lam'?). It accepts: dim, history"
    )
    assert "lam=1.0" in said[0]


@pytest.mark.parametrize(
    "arg,needle",
    [
        (
            "collect.episodes_per_scenari=3",
            "collect has no key 'episodes_per_scenari' (did you mean 'episodes_per_scenario'?)",
        ),
        ("eval.episodes=3", "eval has no key 'episodes' (did you mean 'episodes_per_scenario'?)"),
        ("traner.max_epochs=3", "the config has no key 'traner' (did you mean 'trainer'?)"),
        ("trainer.max_epoch=3", "unknown argument 'max_epoch' (did you mean 'max_epochs'?)"),
        ("+trainer.max_epoch=3", "unknown argument 'max_epoch' (did you mean 'max_epochs'?)"),
        ("+callbacks.checkpoint.monitr=x", "unknown argument 'monitr' (did you mean 'monitor'?)"),
        ("model.optimizer.lrr=1", "model.optimizer has no key 'lrr' (did you mean 'lr'?)"),
    ],
)
def test_a_misspelt_key_of_another_group_gets_a_did_you_mean(cli, tmp_path, arg, needle):
    code, out = cli(
        train.main,
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        arg,
        f"hydra.run.dir={tmp_path / 'run'}",
    )
    assert code == 2, out[-3000:]
    assert needle in out
    assert "Traceback" not in out and "HYDRA_FULL_ERROR" not in out


def test_composition_errors_are_all_listed_with_the_checks(cli, tmp_path):
    code, out = cli(
        evaluate.main,
        "agent=expert",
        "trainer.max_epochs=abc",
        "experiment=tex_drvie",
        "episodes=0",
        "eval.scenarios=[nope]",
        f"hydra.run.dir={tmp_path / 'run'}",
    )
    assert code == 2, out[-3000:]
    assert "drivelab: ConfigError: 4 problems in the config" in out
    for needle in (
        "config group 'experiment' has no option 'tex_drvie' (did you mean 'tex_drive'?)",
        "trainer.max_epochs takes null or an integer",
        "episodes=0: it must be",
        "unknown scenario(s) 'nope'",
    ):
        assert needle in out, needle
    assert not (tmp_path / "run").exists()


# --------------------------------------------------------------------------- each error once


def test_each_error_is_printed_once(cli, tmp_path):
    run_dir = tmp_path / "run"
    code, out = cli(
        train.main,
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        "model.planner.name=mlpp",
        f"hydra.run.dir={run_dir}",
    )
    assert code == 2
    assert out.count("No plugin named 'mlpp'") == 1, out
    assert "drivelab: UnknownPluginError: No plugin named 'mlpp'" in out
    logs = "".join(p.read_text() for p in run_dir.glob("*.log"))
    assert "No plugin named 'mlpp'" in logs  # the job's log file keeps its record


def test_each_error_of_a_multirun_job_is_printed_once(cli, tmp_path):
    sweep = tmp_path / "sweep"
    code, out = cli(
        train.main,
        "scale=smoke",
        "data=synthetic",
        "logger=csv",
        "workers=0",
        "seed=1",
        f"hydra.sweep.dir={sweep}",
        "-m",
    )
    assert code == 2
    assert out.count("workers=0: it must be an integer >= 1") == 1, out[-3000:]
    assert "drivelab: a job of the multirun failed (ConfigError" in out
    assert "Traceback" not in out
    assert read_json(sweep / "0" / "status.json")["status"] == "failed"


# --------------------------------------------------------------------------- output dirs


def test_a_run_dir_that_cannot_be_created_is_one_paragraph(cli, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    code, out = cli(
        train.main, "scale=smoke", "data=synthetic", "logger=csv", f"hydra.run.dir={blocker}/run"
    )
    assert code == 2, out[-3000:]
    assert "drivelab: OutputDirError: the run dir" in out and "nothing was run" in out
    assert "Traceback" not in out and blocker.read_text() == "not a directory"


def _unwritable_dir(tmp_path: Path) -> Path:
    """A directory this process cannot create entries in: a read-only one, or for root
    (whom permissions do not stop) sysfs; skipped where neither refuses a new entry."""
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o555)
        return locked
    try:
        (Path("/sys") / "drivelab-probe").mkdir()
    except OSError:
        return Path("/sys")
    (Path("/sys") / "drivelab-probe").rmdir()
    pytest.skip("no directory here refuses root")


def test_an_unwritable_run_dir_is_one_paragraph(cli, tmp_path):
    locked = _unwritable_dir(tmp_path)
    try:
        code, out = cli(
            train.main,
            "scale=smoke",
            "data=synthetic",
            "logger=csv",
            f"hydra.run.dir={locked}/drivelab-run",
        )
    finally:
        if locked.is_relative_to(tmp_path):
            locked.chmod(0o755)
    assert code == 2, out[-3000:]
    assert "drivelab: OutputDirError: the run dir" in out and "Traceback" not in out
    assert not (locked / "drivelab-run").exists()


def test_too_little_free_space_stops_training_before_it_writes(make, tmp_path, monkeypatch):
    monkeypatch.setenv("DRIVELAB_MIN_FREE_MB", str(10**12))  # more than any disk has
    cfg = make("data=synthetic", "logger=csv")
    run_dir = tmp_path / "run"
    with pytest.raises(
        OutputDirError,
        match=r"hydra.run.dir=.* MiB free on its disk, "
        r"drivelab needs at least",
    ):
        train.run(cfg, run_dir=run_dir)
    assert not (run_dir / "metrics.json").exists() and not (run_dir / "checkpoints").exists()
    assert read_json(run_dir / "status.json")["error_type"] == "OutputDirError"


def test_a_full_disk_on_the_first_write_is_named(make, tmp_path, monkeypatch):
    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(checks.os, "write", full)
    cfg = make("data=synthetic")
    with pytest.raises(OutputDirError, match="the disk is full"):
        check_config(cfg, "train", run_dir=tmp_path / "run")
    assert not [p for p in tmp_path.rglob(".drivelab-write-check-*")]  # the probe is gone


def test_collection_into_an_unwritable_data_root_stops_first(make, tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(
        collect, "collect", lambda cfg: (_ for _ in ()).throw(AssertionError("collection started"))
    )
    cfg = make(f"data.root={blocker}/expert")
    with pytest.raises(OutputDirError, match=r"data.root=.*a-file is not a directory"):
        collect._task(cfg)


# --------------------------------------------------------------------------- make help, imports


def test_make_help_lists_every_documented_target():
    makefile = (REPO / "Makefile").read_text()
    documented = [
        line.split(":", 1)[0]
        for line in makefile.splitlines()
        if "## " in line and not line.startswith(("\t", "#", " ")) and ":" in line
    ]
    assert {"sweep-k2k3", "oxav-table2", "oxav-table3"} <= set(documented)
    out = subprocess.run(
        ["make", "-s", "help"], cwd=REPO, capture_output=True, text=True, timeout=60, check=True
    ).stdout
    listed = [line.split()[0] for line in out.splitlines() if line.strip()]
    assert listed == documented


def test_compose_does_not_import_the_model_layer():
    """drivelab.model builds on drivelab.compose, so compose imports nothing of model's,
    not even inside a function (the layers import downward only)."""
    tree = ast.parse((REPO / "src" / "drivelab" / "compose.py").read_text())
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} | {
        a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names
    }
    assert "drivelab.model" not in imported and not any(
        m and m.startswith("drivelab.model.") for m in imported
    )
    model = ast.parse((REPO / "src" / "drivelab" / "model.py").read_text())
    assert "drivelab.compose" in {
        n.module for n in ast.walk(model) if isinstance(n, ast.ImportFrom)
    }


def test_errors_pickle_for_joblib_workers():
    import pickle

    for err in (ConfigError("x"), OutputDirError("y")):
        again = pickle.loads(pickle.dumps(err))
        assert type(again) is type(err) and str(again) == str(err)
    assert json.dumps([str(ConfigError("z"))])
