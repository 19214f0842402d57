"""The plugin template (docs/plugin-template) installs and trains with no edit to drivelab.

The slow tests pip-install a renamed copy of the template into the running venv (editable
and as a wheel), check ``python -m drivelab.plugins`` and a smoke training run in fresh
interpreters, and uninstall it again, leaving ``pip list`` as it was. The fast tests use a
fake dist-info folder on ``PYTHONPATH`` / ``sys.path`` instead of pip.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import tomllib

from drivelab import config, registry
from drivelab.errors import PluginImportError

from fakedist import fake_site  # noqa: F401

REPO = Path(__file__).resolve().parents[1]
TEMPLATE = REPO / "docs" / "plugin-template"
TEMPLATE_PKG = TEMPLATE / "src" / "drivelab_plugin_template"

#: Names in the template, longest first so no replacement eats part of another.
TEMPLATE_DIST = "drivelab-plugin-template"
TEMPLATE_MODULE = "drivelab_plugin_template"
TEMPLATE_PLANNER = "template_gru"
#: the template's world: a scenario (in the default suite), its expert, a reward, a metric
TEMPLATE_SCENARIO = "template_follow"
TEMPLATE_METRIC = "template_clean_completion"
TEMPLATE_WORLD = {
    registry.SCENARIOS: {TEMPLATE_SCENARIO},
    registry.EXPERTS: {"template_follower"},
    registry.REWARDS: {"template_progress"},
    registry.METRICS: {TEMPLATE_METRIC},
}

PIP_ENV = {"PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_NO_INPUT": "1"}


def _normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _run(
    args: list[str],
    cwd: Path,
    timeout: float = 600,
    env: dict[str, str] | None = None,
    check: bool = True,
) -> subprocess.CompletedProcess[str]:
    full_env = {**os.environ, **PIP_ENV, **(env or {})}
    proc = subprocess.run(
        args, cwd=cwd, env=full_env, capture_output=True, text=True, timeout=timeout
    )
    if check and proc.returncode != 0:
        pytest.fail(
            f"{' '.join(args)} exited {proc.returncode}\n--- stdout\n{proc.stdout[-4000:]}"
            f"\n--- stderr\n{proc.stderr[-6000:]}"
        )
    return proc


def _pip(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return _run([sys.executable, "-m", "pip", *args], cwd=cwd)


def _pip_list(cwd: Path) -> list[tuple[str, str, str | None]]:
    out = _pip("list", "--format=json", cwd=cwd).stdout
    return sorted(
        (_normalize(p["name"]), p["version"], p.get("editable_project_location"))
        for p in json.loads(out)
    )


def _plugin_rows(cwd: Path, env: dict[str, str] | None = None) -> list[dict]:
    proc = _run([sys.executable, "-m", "drivelab.plugins", "--json"], cwd=cwd, env=env, check=False)
    try:
        return json.loads(proc.stdout)
    except json.JSONDecodeError:
        pytest.fail(
            f"drivelab.commands.plugins --json printed no JSON (exit {proc.returncode}):\n"
            f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
        )


def _train(
    cwd: Path, planner: str, run_dir: Path, *extra: str, env: dict[str, str] | None = None
) -> dict:
    _run(
        [
            sys.executable,
            "-m",
            "drivelab.train",
            "scale=smoke",
            "data=synthetic",
            "logger=csv",
            f"model/planner={planner}",
            f"hydra.run.dir={run_dir}",
            *extra,
        ],
        cwd=cwd,
        env=env,
    )
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert math.isfinite(metrics["val/loss"]), metrics
    return metrics


def _template_entry_points() -> dict[str, dict[str, str]]:
    return tomllib.loads((TEMPLATE / "pyproject.toml").read_text())["project"]["entry-points"]


def copy_template(dest: Path, dist: str, module: str, planner: str) -> Path:
    """Copy the template to ``dest`` with its three names replaced (text and paths)."""
    shutil.copytree(
        TEMPLATE, dest, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "dist")
    )
    subs = [(TEMPLATE_DIST, dist), (TEMPLATE_MODULE, module), (TEMPLATE_PLANNER, planner)]

    def rename(text: str) -> str:
        for old, new in subs:
            text = text.replace(old, new)
        return text

    for path in sorted(dest.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        if path.is_file():
            path.write_text(rename(path.read_text(encoding="utf-8")), encoding="utf-8")
        new_name = rename(path.name)
        if new_name != path.name:
            path.rename(path.with_name(new_name))
    leftovers = [p for p in dest.rglob("*") if any(old in p.name for old, _ in subs)]
    assert not leftovers, leftovers
    return dest


def test_template_is_complete():
    """The files the README promises, with the widths interpolated like conf/model/planner."""
    yaml = (TEMPLATE_PKG / "conf" / "model" / "planner" / f"{TEMPLATE_PLANNER}.yaml").read_text()
    for line in (
        f"name: {TEMPLATE_PLANNER}",
        "in_dim: ${model.width}",
        "goal_dim: ${data.spec.goal_dim}",
        "ego_dim: ${data.spec.ego_dim}",
        "horizon: ${data.spec.horizon}",
    ):
        assert line in yaml
    assert (TEMPLATE_PKG / "conf" / "__init__.py").is_file()
    pyproject = (TEMPLATE / "pyproject.toml").read_text()
    assert f'name = "{TEMPLATE_DIST}"' in pyproject
    assert f'{TEMPLATE_PLANNER} = "{TEMPLATE_MODULE}.planner:GRUPlanner"' in pyproject
    assert f'= "{TEMPLATE_MODULE}.conf"' in pyproject
    assert "*.yaml" in pyproject
    assert _template_entry_points() == {
        registry.PLANNERS: {TEMPLATE_PLANNER: f"{TEMPLATE_MODULE}.planner:GRUPlanner"},
        registry.SCENARIOS: {TEMPLATE_SCENARIO: f"{TEMPLATE_MODULE}.specs:TEMPLATE_FOLLOW"},
        registry.EXPERTS: {"template_follower": f"{TEMPLATE_MODULE}.expert:TemplateFollower"},
        registry.REWARDS: {"template_progress": f"{TEMPLATE_MODULE}.reward:TemplateProgressReward"},
        registry.METRICS: {TEMPLATE_METRIC: f"{TEMPLATE_MODULE}.metric:TEMPLATE_CLEAN_COMPLETION"},
        registry.CONF: {TEMPLATE_MODULE: f"{TEMPLATE_MODULE}.conf"},
    }


# --------------------------------------------------------------------------- real pip installs


@pytest.mark.slow
@pytest.mark.installs  # into this environment: under xdist, no other test runs meanwhile
@pytest.mark.parametrize("mode", ["editable", "wheel"])
def test_template_installs_lists_and_trains(mode: str, tmp_path: Path):
    dist, module, planner = f"dltmp-plugin-{mode}", f"dltmp_plugin_{mode}", f"tmp_gru_{mode}"
    src = copy_template(tmp_path / "plugin", dist, module, planner)
    before = _pip_list(tmp_path)
    assert _normalize(dist) not in {name for name, _, _ in before}, (
        f"{dist} is already installed (left over from an interrupted run?): "
        f"{sys.executable} -m pip uninstall -y {dist}"
    )
    try:
        if mode == "editable":
            _pip(
                "install",
                "--no-deps",
                "--no-build-isolation",
                "--no-index",
                "--no-cache-dir",
                "-e",
                str(src),
                cwd=tmp_path,
            )
        else:
            wheel_dir = tmp_path / "dist"
            _pip(
                "wheel",
                "--no-deps",
                "--no-build-isolation",
                "--no-index",
                "--no-cache-dir",
                "-w",
                str(wheel_dir),
                str(src),
                cwd=tmp_path,
            )
            (wheel,) = wheel_dir.glob("*.whl")
            _pip("install", "--no-deps", "--no-index", "--no-cache-dir", str(wheel), cwd=tmp_path)

        rows = _plugin_rows(tmp_path)
        ours = [r for r in rows if _normalize(r["distribution"]) == _normalize(dist)]
        assert {(r["group"], r["name"]) for r in ours} == {
            (registry.PLANNERS, planner),
            (registry.CONF, module),
            *((group, name) for group, names in TEMPLATE_WORLD.items() for name in names),
        }, ours
        assert not [r for r in ours if r["error"]], ours
        (planner_row,) = [r for r in ours if r["group"] == registry.PLANNERS]
        assert planner_row["error"] is None, planner_row
        assert planner_row["doc"].startswith("GRU waypoint decoder"), planner_row

        run_dir = tmp_path / "run"
        metrics = _train(tmp_path, planner, run_dir)
        assert metrics["epochs"] >= 1
        status = json.loads((run_dir / "status.json").read_text())
        assert status["status"] == "succeeded"
    finally:
        _pip("uninstall", "-y", dist, cwd=tmp_path)

    rows = _plugin_rows(tmp_path)
    assert not [r for r in rows if _normalize(r["distribution"]) == _normalize(dist)], rows
    assert _pip_list(tmp_path) == before


# --------------------------------------------------------------------------- fake dist-info

FAKE_DIST = "dltest-fake-gru"
FAKE_MODULE = "dltest_fake_gru_pkg"
FAKE_PLANNER = "dltest_fake_gru"


def _fake_gru_dist(fake_site) -> Path:  # noqa: F811
    """The template's planner and YAML as a fake installed distribution; returns its root."""
    yaml_src = TEMPLATE_PKG / "conf" / "model" / "planner" / f"{TEMPLATE_PLANNER}.yaml"
    return fake_site(
        FAKE_DIST,
        "0.0.1",
        {
            registry.CONF: {FAKE_MODULE: f"{FAKE_MODULE}.conf"},
            registry.PLANNERS: {FAKE_PLANNER: f"{FAKE_MODULE}.planner:GRUPlanner"},
        },
        {
            f"{FAKE_MODULE}/__init__.py": '"""Fake GRU plugin."""\n',
            f"{FAKE_MODULE}/planner.py": (TEMPLATE_PKG / "planner.py").read_text(),
            f"{FAKE_MODULE}/conf/__init__.py": "",
            f"{FAKE_MODULE}/conf/model/planner/{FAKE_PLANNER}.yaml": yaml_src.read_text().replace(
                TEMPLATE_PLANNER, FAKE_PLANNER
            ),
        },
    )


def test_fake_dist_config_folder_trains(fake_site, tmp_path):  # noqa: F811
    root = _fake_gru_dist(fake_site)

    # in-process: the config folder is on the plugin search path, and Hydra composes it
    conf_dir = (root / FAKE_MODULE / "conf").resolve()
    assert f"file://{conf_dir}" in config.plugin_searchpath()
    cfg = config.compose([f"model/planner={FAKE_PLANNER}", "scale=smoke", "data=synthetic"])
    assert cfg.model.planner.name == FAKE_PLANNER
    assert cfg.model.planner.in_dim == cfg.model.width == 32
    assert cfg.model.planner.horizon == cfg.data.spec.horizon

    # a fresh interpreter finds the fake distribution through PYTHONPATH and trains with it
    pythonpath = os.pathsep.join(p for p in (str(root), os.environ.get("PYTHONPATH")) if p)
    env = {"PYTHONPATH": pythonpath}
    rows = _plugin_rows(tmp_path, env=env)
    assert any(
        r["name"] == FAKE_PLANNER and r["distribution"] == FAKE_DIST and r["error"] is None
        for r in rows
    ), rows
    _train(tmp_path, FAKE_PLANNER, tmp_path / "run", "trainer.max_epochs=1", env=env)


def test_template_planner_contract(fake_site):  # noqa: F811
    import torch

    from drivelab.compose import build_component
    from drivelab.contracts import Planner

    _fake_gru_dist(fake_site)
    for offsets in (True, False):
        planner = build_component(
            "planner",
            {
                "name": FAKE_PLANNER,
                "in_dim": 16,
                "goal_dim": 5,
                "ego_dim": 5,
                "horizon": 4,
                "hidden": 8,
                "offsets": offsets,
            },
        )
        assert isinstance(planner, Planner)
        out = planner(torch.randn(3, 7, 16), torch.randn(3, 5), torch.randn(3, 5))
        assert out.waypoints.shape == (3, 4, 2)
        out.waypoints.sum().backward()
        assert all(p.grad is not None for p in planner.parameters())


def test_conf_entry_point_that_is_not_a_package(fake_site):  # noqa: F811
    fake_site(
        "dltest-badconf",
        "2.0",
        {registry.CONF: {"badconf": "dltest_badconf_mod"}},
        {"dltest_badconf_mod.py": "VALUE = 1\n"},
    )
    with pytest.raises(PluginImportError, match="dltest-badconf 2.0") as info:
        config.plugin_searchpath()
    assert "not an importable package" in str(info.value)
    with pytest.raises(PluginImportError, match="dltest-badconf"):
        config.with_plugin_searchpath(["model/planner=mlp"])


# --------------------------------------------------------------------------- the template's world

WORLD_MODULE = "dltest_tmpl_world"


def _fake_world_dist(fake_site) -> Path:  # noqa: F811
    """The template's scenario, expert, reward and metric as a fake installed distribution
    (its package renamed), with the entry points of the template's own pyproject.toml."""
    groups = tuple(TEMPLATE_WORLD)
    entry_points = {
        g: {n: v.replace(TEMPLATE_MODULE, WORLD_MODULE) for n, v in eps.items()}
        for g, eps in _template_entry_points().items()
        if g in groups
    }
    modules = {f"{WORLD_MODULE}/__init__.py": ""}
    for name in ("scenario", "specs", "expert", "reward", "metric"):
        text = (TEMPLATE_PKG / f"{name}.py").read_text().replace(TEMPLATE_MODULE, WORLD_MODULE)
        modules[f"{WORLD_MODULE}/{name}.py"] = text
    return fake_site("dltest-tmpl-world", "0.1", entry_points, modules)


def test_template_world_drives_rewards_and_scores(fake_site):  # noqa: F811
    """The template's scenario joins the suite and its expert drives it to the finish; its
    reward is what ``env.reward.kind`` names; its metric is a column of every table."""
    import gymnasium as gym

    from drivelab.eval.metrics import aggregate
    from drivelab.rl.rewards import make_reward
    from drivelab.sim.expert import make_expert
    from drivelab.sim.suite import SCENARIOS, make_env, suite_names

    _fake_world_dist(fake_site)
    try:
        assert suite_names()[-1] == TEMPLATE_SCENARIO
        spec = SCENARIOS[TEMPLATE_SCENARIO]
        env = make_env(TEMPLATE_SCENARIO, render=False)
        try:
            env.reset(seed=0)
            expert = make_expert(env)
            assert type(expert).__name__ == "TemplateFollower"
            expert.reset(env)
            reward = make_reward({"kind": "template_progress", "reference_speed": 10.0})
            reward.reset(env)
            done, rewards, steps = False, [], 0
            while not done:
                _, _, terminated, truncated, info = env.step(expert.act(env))
                rewards.append(reward.step(env, None, info["drivelab"], 0.1)[0])
                done, steps = terminated or truncated, steps + 1
        finally:
            env.close()
    finally:
        gym.registry.pop(spec.env_id, None)
    status = info["drivelab"]
    assert status["success"] and not status["crashed"]
    # r sums to the route driven over v_ref * dt: 150 m / (10 m/s * 0.1 s)
    assert sum(rewards) == pytest.approx(150.0 / 1.0, rel=0.05)
    summary = {
        "scenario": TEMPLATE_SCENARIO,
        "ability": spec.ability,
        **status,
        "steps": steps,
        "reward": 0.0,
        "wall_time": 0.0,
    }
    crashed = {**summary, "crashed": True, "success": False}
    report = aggregate([summary, crashed])
    assert report["overall"][TEMPLATE_METRIC] == pytest.approx(0.5)
    assert report["per_ability"]["emergency_brake"][TEMPLATE_METRIC] == pytest.approx(0.5)


#: a study over the template's scenario (two seeds of the default model on its expert data)
WORLD_STUDY = """\
defaults:
  - train
  - override data: expert
  - override hydra/launcher: joblib_cores
  - _self_

task_name: world_study
torch_threads: 1
workers: 1
data:
  num_workers: 0
collect:
  scenarios: [template_follow]
  episodes_per_scenario: 3
eval:
  scenarios: [template_follow]
  episodes_per_scenario: 1
  references: false
  gifs_per_scenario: 0

hydra:
  mode: MULTIRUN
  sweep:
    dir: ${oc.env:DRIVELAB_ROOT,.}/outputs/sweeps/world_study-${scale_name}
    subdir: seed_${seed}
  sweeper:
    params:
      seed: 0,1

report:
  runs: outputs/sweeps/world_study-{scale}
  command: python -m drivelab.pipeline --config-name world_study scale={scale}
  tables:
    world:
      kind: ablation
      title: the template's scenario
      out: results/world_study
      label_columns: [model]
      metrics:
        - {column: clean, path: overall.template_clean_completion}
      rows:
        - {select: {}, model: default}
"""


@pytest.mark.slow
@pytest.mark.installs  # its scenario joins the default suite: no other test runs meanwhile
def test_template_scenario_as_a_wheel_is_collected_trained_evaluated_and_swept(tmp_path):
    """The template installed as a wheel: drivelab lists its scenario in the default suite,
    collects expert episodes of it (its own expert), trains on them, drives the checkpoint
    through it (its metric in eval.json) and runs a two-seed study on it, with the report
    reading the metric by name. Uninstalled after, leaving pip list as it was."""
    dist, module, planner = "dltmp-world-wheel", "dltmp_world_wheel", "tmp_gru_world"
    src = copy_template(tmp_path / "plugin", dist, module, planner)
    before = _pip_list(tmp_path)
    assert _normalize(dist) not in {name for name, _, _ in before}
    root = tmp_path / "root"
    root.mkdir()
    try:
        wheel_dir = tmp_path / "dist"
        _pip("wheel", "--no-deps", "--no-build-isolation", "--no-index", "--no-cache-dir",
             "-w", str(wheel_dir), str(src), cwd=tmp_path)  # fmt: skip
        (wheel,) = wheel_dir.glob("*.whl")
        _pip("install", "--no-deps", "--no-index", "--no-cache-dir", str(wheel), cwd=tmp_path)

        rows = {(r["group"], r["name"]): r for r in _plugin_rows(tmp_path)}
        scenario = rows[(registry.SCENARIOS, TEMPLATE_SCENARIO)]
        assert _normalize(scenario["distribution"]) == _normalize(dist)
        assert scenario["doc"].endswith("default suite: plugintemplate/TemplateFollow-v0")
        suite = _run(
            [sys.executable, "-c", "from drivelab.sim.suite import suite_names as s; print(s())"],
            cwd=tmp_path,
        )
        assert f"'{TEMPLATE_SCENARIO}']" in suite.stdout  # last: order 1000

        common = ["scale=smoke", "data=expert", "workers=1", f"paths.root_dir={root}"]
        scenarios = f"[{TEMPLATE_SCENARIO}]"
        _run([sys.executable, "-m", "drivelab.collect", *common,
              f"collect.scenarios={scenarios}", "collect.episodes_per_scenario=3",
              f"hydra.run.dir={root}/collect-run"], cwd=root)  # fmt: skip
        manifest = json.loads((root / "data" / "expert-smoke" / "manifest.json").read_text())
        episodes = manifest["episodes"]
        assert [e["episode_id"] for e in episodes] == [
            f"{TEMPLATE_SCENARIO}-{i:05d}" for i in range(3)
        ]
        assert all(e["outcome"]["success"] for e in episodes)  # driven by its own expert

        run = root / "train"
        _run([sys.executable, "-m", "drivelab.train", *common, "logger=csv",
              f"hydra.run.dir={run}"], cwd=root)  # fmt: skip
        metrics = json.loads((run / "metrics.json").read_text())
        assert math.isfinite(metrics["val/ade"]) and "expert data" in metrics["data"]

        _run([sys.executable, "-m", "drivelab.evaluate", "agent=checkpoint",
              f"ckpt={run}/checkpoints/last.ckpt", *common, "eval.episodes_per_scenario=1",
              f"eval.scenarios={scenarios}", "eval.gifs_per_scenario=0",
              f"hydra.run.dir={root}/eval"], cwd=root)  # fmt: skip
        report = json.loads((root / "eval" / "eval.json").read_text())
        assert set(report["per_scenario"]) == {TEMPLATE_SCENARIO}
        assert report["per_ability"]["emergency_brake"]["episodes"] == 1
        assert 0.0 <= report["overall"][TEMPLATE_METRIC] <= 1.0

        study = tmp_path / "sweeps" / "world_study.yaml"
        study.parent.mkdir()
        study.write_text(WORLD_STUDY)
        _run([sys.executable, "-m", "drivelab.pipeline", "--config-dir", str(study.parent),
              "--config-name", "world_study", "scale=smoke", "logger=csv"],
             cwd=root, env={"DRIVELAB_ROOT": str(root)}, timeout=1200)  # fmt: skip
        results = sorted((root / "outputs" / "sweeps" / "world_study-smoke").rglob("result.json"))
        assert [p.parent.name for p in results] == ["seed_0", "seed_1"]
        for path in results:
            result = json.loads(path.read_text())
            assert set(result["per_scenario"]) == {TEMPLATE_SCENARIO}
            assert TEMPLATE_METRIC in result["overall"]
        _run([sys.executable, "-m", "drivelab.report", str(study), "--scale", "smoke"], cwd=root)
        table = pd.read_csv(root / "results" / "world_study" / "table.csv")
        assert table["n_seeds"].tolist() == [2] and table["clean_mean"].notna().all()
    finally:
        _pip("uninstall", "-y", dist, cwd=tmp_path)
    assert _pip_list(tmp_path) == before
