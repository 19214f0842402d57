"""Hydra's own flags in every drivelab command, wherever plain Hydra takes them.

drivelab adds the plugin config folders to Hydra's search path as an override; it used to
append it to the end of the line, after a flag such as ``-m`` or ``--cfg job``, which
Hydra's parser then refused (``unrecognized arguments: hydra.searchpath=[...]``). The
commands run in-process here (the same ``main()`` a console script calls, with
``sys.argv``), so that only the one literal command of the issue pays for an interpreter.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest
import yaml

from drivelab.commands import collect, evaluate, openloop, pipeline, raters, robustness, train
from drivelab.config import SWEEPS_DIR
from drivelab.config.cli import hydra_argv
from drivelab.testing import cli_runner

from conftest import read_json, run_cli


def _vocab_main() -> None:
    from drivelab_oxav import vocab

    vocab.main()


def _rl_main() -> None:
    from drivelab.commands import rl as run

    run.main()


#: every drivelab command built on drivelab.config.cli.hydra_entry, and a line its config shows
COMMANDS: dict[str, tuple[Callable[[], None], str]] = {
    "train": (train.main, "task_name: train"),
    "pipeline": (pipeline.main, "task_name: train"),
    "evaluate": (evaluate.main, "task_name: evaluate"),
    "robustness": (robustness.main, "task_name: robustness"),
    "collect": (collect.main, "task_name: collect"),
    "openloop": (openloop.main, "task_name: openloop"),
    "raters": (raters.main, "task_name: raters"),
    "oxav-vocab": (_vocab_main, "max_trajectories:"),
    "rl": (_rl_main, "task_name: rl"),
}
#: a small, quick training job (the default model on synthetic data)
TINY = [
    "scale=smoke",
    "data=synthetic",
    "logger=csv",
    "trainer.max_epochs=1",
    "trainer.max_steps=1",
    "+trainer.limit_val_batches=1",
    "data.batch_size=16",
    "data.source.train_windows=16",
    "data.source.val_windows=16",
]


@pytest.fixture
def cli(tmp_path, monkeypatch, capfd):
    """``cli(main, *args)``: a command in-process in ``tmp_path``; (exit status, output)."""
    monkeypatch.chdir(tmp_path)
    with cli_runner(monkeypatch, capfd) as run:
        yield run


# --------------------------------------------------------------------------- the argv


@pytest.mark.parametrize(
    "args",
    [
        ["experiment=tex_drive", "seed=1,2", "-m"],
        ["-m", "experiment=tex_drive", "seed=1,2"],
        ["--multirun", "seed=1,2"],
        ["experiment=tex_drive", "--cfg", "job"],
        ["--cfg", "hydra", "scale=smoke"],
        ["-c", "all", "--resolve", "-p", "trainer"],
        ["scale=smoke", "--info", "searchpath"],
        ["--info"],
        ["--config-dir", "sweeps", "--config-name", "example", "scale=smoke"],
        ["-cd", "sweeps", "-cn", "example"],
    ],
    ids=lambda a: " ".join(a),
)
def test_the_search_path_joins_the_overrides_wherever_the_flags_stand(args):
    """Hydra's parser reads the same flags from the rewritten line, and the overrides with
    drivelab's fixed ones first and the plugin config folders last."""
    from hydra._internal.utils import get_args_parser

    parser = get_args_parser()
    before = parser.parse_args(args)
    after = parser.parse_args(hydra_argv(args, ["task_name=x"]))
    assert {**vars(after), "overrides": None} == {**vars(before), "overrides": None}
    assert after.overrides[: len(before.overrides) + 1] == ["task_name=x", *before.overrides]
    assert after.overrides[-1].startswith("hydra.searchpath=[")
    assert "drivelab_tex" in after.overrides[-1]  # the plugin config folders are in it


def test_a_line_hydra_refuses_is_left_for_hydra_to_report():
    args = ["a=1", "-m", "b=2"]  # two runs of overrides: plain Hydra refuses this too
    assert hydra_argv(args) == args


# --------------------------------------------------------------------------- --cfg, every command


@pytest.mark.parametrize("name,where", [*[(n, "last") for n in COMMANDS], ("train", "first")])
def test_cfg_job_in_every_command(cli, name, where):
    main, line = COMMANDS[name]
    flags = ["--cfg", "job"]
    code, out = cli(
        main, *(["scale=smoke", *flags] if where == "last" else [*flags, "scale=smoke"])
    )
    assert code == 0, out[-3000:]
    assert "unrecognized arguments" not in out
    assert line in out
    assert "scale_name: smoke" in out


def test_cfg_hydra_shows_the_search_path_with_the_plugin_folders(cli):
    code, out = cli(train.main, "scale=smoke", "--cfg", "hydra")
    assert code == 0, out[-3000:]
    shown = yaml.safe_load(out)
    paths = [str(p) for p in shown["hydra"]["searchpath"]]
    assert any("drivelab_tex" in p for p in paths), paths
    assert "scale=smoke" in shown["hydra"]["overrides"]["task"]


def test_cfg_all_and_c_alias(cli):
    code, out = cli(evaluate.main, "agent=expert", "-c", "all")
    assert code == 0, out[-3000:]
    shown = yaml.safe_load(out)
    assert shown["agent"] == "expert" and "hydra" in shown and "trainer" in shown


def test_resolve_and_package(cli):
    code, raw = cli(train.main, "scale=smoke", "--cfg", "job", "-p", "trainer")
    assert code == 0, raw[-3000:]
    assert "${drivelab_steps:" in raw  # unresolved by default
    code, out = cli(train.main, "scale=smoke", "--cfg", "job", "--resolve", "--package", "trainer")
    assert code == 0, out[-3000:]
    shown = yaml.safe_load(out.split("\n", 1)[1] if out.startswith("# @package") else out)
    assert shown["max_steps"] == -1 and shown["max_epochs"] == 4  # resolved, trainer only
    assert "model" not in shown and "${" not in out


def test_info_lists_the_plugin_config_folders(cli):
    code, out = cli(collect.main, "scale=smoke", "--info", "searchpath")
    assert code == 0, out[-3000:]
    assert "drivelab_tex" in out and "unrecognized arguments" not in out
    code, out = cli(train.main, "--info")
    assert code == 0, out[-3000:]
    assert "Defaults List" in out and "drivelab_tex" in out


@pytest.mark.parametrize("name", list(COMMANDS))
def test_help_lists_every_group_and_option_the_plugins_included(cli, name):
    """--help lists the groups and options of the search path the command composes with:
    conf/ and the plugins' config folders (drivelab.conf entry points), not the internal
    schema group."""
    main, _ = COMMANDS[name]
    code, out = cli(main, "--help")
    assert code == 0, out[-3000:]
    assert out.startswith("drivelab: compose the command's config")  # conf/hydra/help/
    groups = dict(
        line.split(": ", 1) for line in out.split("== Config ==")[0].splitlines() if ": " in line
    )
    assert {"mean_pool", "tex_drive", "wide_encoder"} <= set(groups["experiment"].split(", "))
    assert "ktp_emoe" in groups["experiment/tex_table4"]  # a plugin's nested group
    assert "ktp" in groups["model/temporal"] and "scale" in groups and "data" in groups
    assert not any(g.startswith(("drivelab_schema", "hydra")) for g in groups), sorted(groups)


def test_help_of_a_study_hides_the_bases_it_includes(cli):
    code, out = cli(
        train.main, "--config-dir", str(SWEEPS_DIR), "--config-name", "tex_k2k3", "--help"
    )
    assert code == 0, out[-3000:]
    listing = out.split("== Config ==")[0]
    assert "experiment: " in listing and "budget" not in listing and "\nbase" not in listing
    assert "windows_budget: 38400" in out  # the study's config, at the default scale (small)


def test_config_dir_and_config_name(cli):
    code, out = cli(
        train.main,
        "--config-dir",
        str(SWEEPS_DIR),
        "--config-name",
        "example",
        "scale=smoke",
        "--cfg",
        "job",
    )
    assert code == 0, out[-3000:]
    assert "task_name: sweep_example" in out and "torch_threads: 1" in out


# --------------------------------------------------------------------------- -m / --multirun


@pytest.mark.parametrize("flag", ["-m", "--multirun"])
def test_multirun_flag_at_the_end(cli, tmp_path, flag):
    sweep = tmp_path / "sweep"
    code, out = cli(train.main, *TINY, "seed=3", f"hydra.sweep.dir={sweep}", flag)
    assert code == 0, out[-3000:]
    metrics = read_json(sweep / "0" / "metrics.json")
    assert metrics["seed"] == 3 and metrics["steps"] == 1
    assert (sweep / "multirun.yaml").is_file()


def test_cfg_job_through_a_fresh_interpreter(tmp_path):
    """``python -m drivelab.train experiment=tex_drive --cfg job``, literally (the plugin
    experiment is found: the search path is in)."""
    proc = run_cli(["-m", "drivelab.train", "experiment=tex_drive", "--cfg", "job"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "task_name: tex_drive" in proc.stdout and "name: ktp" in proc.stdout


@pytest.mark.slow
def test_multirun_through_a_fresh_interpreter(tmp_path):
    """``python -m drivelab.train experiment=tex_drive seed=1,2 -m`` (at smoke, on
    synthetic data, one step per job), literally."""
    sweep = tmp_path / "sweep"
    proc = run_cli(
        [
            "-m",
            "drivelab.train",
            "experiment=tex_drive",
            *TINY,
            f"hydra.sweep.dir={sweep}",
            "seed=1,2",
            "-m",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert {read_json(sweep / j / "metrics.json")["seed"] for j in ("0", "1")} == {1, 2}
