"""The examples of docs/extending.md work: a scenario, an expert, a reward, a metric, a study.

Every code block of that page that starts with ``# file: <name>`` is written to a temporary
folder as it stands. The example package (``stop-and-go/``) is made visible as an installed
distribution without pip: a dist-info folder with the entry points of the page's own
``pyproject.toml`` next to its ``src/`` packages, on ``sys.path`` (``PYTHONPATH`` for the
CLI runs). The pip-installed wheel is ``tests/test_plugin_install.py``'s.
"""

from __future__ import annotations

import copy
import json
import re
import runpy
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import tomllib

from drivelab import registry

from conftest import REPO, run_cli, run_report
from fakedist import make_dist

DOC = REPO / "docs" / "extending.md"
FENCE = re.compile(r"^( *)```(python|yaml|toml)\n(.*?)^\1```", re.M | re.S)
PACKAGE = "stop-and-go"


def doc_blocks() -> list[str]:
    """Every fenced python / yaml / toml block of the page, dedented."""
    return [textwrap.dedent(m.group(3)) for m in FENCE.finditer(DOC.read_text())]


def block_with(text: str) -> str:
    found = [b for b in doc_blocks() if text in b]
    assert len(found) == 1, f"docs/extending.md: {len(found)} blocks contain {text!r}"
    return found[0]


def write_examples(root: Path) -> Path:
    """The page's ``# file:`` blocks under ``root``, and the example package's dist-info
    (from its pyproject.toml) in ``<root>/stop-and-go/src``; returns that folder."""
    for block in doc_blocks():
        first, _, _ = block.partition("\n")
        if first.startswith("# file: "):
            path = root / first.removeprefix("# file: ").strip()
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(block)
    project = tomllib.loads((root / PACKAGE / "pyproject.toml").read_text())["project"]
    src = root / PACKAGE / "src"
    make_dist(src, project["name"], project["version"], project["entry-points"], {})
    return src


@pytest.fixture
def examples(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The examples written under tmp_path (on sys.path), the package seen as installed."""
    src = write_examples(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend(str(src))
    registry.refresh()
    try:
        yield tmp_path
    finally:
        sys.path[:] = [p for p in sys.path if p != str(src)]
        for name in list(sys.modules):
            if name.split(".")[0] == "stop_and_go":
                del sys.modules[name]
        for env_id in ("stopandgo/StopAndGo-v0", "stopandgo/StopAndGoGap-v0"):
            gym.registry.pop(env_id, None)
        registry.refresh()


def drive(env, policy) -> tuple[dict, list[np.ndarray]]:
    """One episode from the current state; the last ``info["drivelab"]`` and the actions."""
    actions, done, info = [], False, {}
    while not done:
        action = np.asarray(policy(env), np.float32)
        actions.append(action)
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    return info["drivelab"], actions


# ------------------------------------------------------------------------------ package
def test_the_package_is_seen_with_no_edit_to_drivelab(examples):
    from drivelab.commands.plugins import rows

    mine = {(r["group"], r["name"]) for r in rows() if r["distribution"] == "drivelab-stop-and-go"}
    assert mine == {
        (registry.SCENARIOS, "stop_and_go"),
        (registry.SCENARIOS, "stop_and_go_gap"),
        (registry.EXPERTS, "gap_keeper"),
        (registry.REWARDS, "progress"),
        (registry.METRICS, "clean_rate"),
    }
    assert not any(r["error"] for r in rows())


# ------------------------------------------------------------------------------ scenario
def test_scenario_example_is_driven_by_its_expert(examples, capsys):
    runpy.run_path(str(examples / "drive_stop_and_go.py"))
    assert capsys.readouterr().out.split() == ["True", "1.0"]  # as the page says


def test_scenario_example_is_a_test_of_its_ability(examples):
    """A constant-speed ego (zero action) runs into the leader; the recorder reads it."""
    from drivelab.schema import STEP_FIELDS
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import by_ability, make_env, suite_names

    assert "stop_and_go" in by_ability()["emergency_brake"]
    assert suite_names()[-1] == "stop_and_go" and "stop_and_go_gap" not in suite_names()
    env = make_env("stop_and_go")
    try:
        assert env.spec.id == "stopandgo/StopAndGo-v0"
        env.reset(seed=0)
        record = StepRecorder().record(env, np.zeros(2, np.float32))
        assert set(record) <= set(STEP_FIELDS) and record["image"].any()
        assert record["command"] == 1  # straight: its route is the lane it starts in
        status, _ = drive(env, lambda e: np.zeros(2, np.float32))
    finally:
        env.close()
    assert status["crashed"] and not status["success"]
    assert status["extras"]["leader_phase"] in ("brake", "hold")


# ------------------------------------------------------------------------------ expert
def test_expert_example_drives_the_scenario_deterministically(examples):
    from drivelab.sim import suite
    from drivelab.sim.expert import make_expert

    runs = []
    for _ in range(2):
        env = suite.make_env("stop_and_go_gap", render=False)
        try:
            env.reset(seed=3)
            expert = make_expert(env)
            assert type(expert).__module__ == "stop_and_go.expert"
            assert type(expert).__name__ == "GapKeeper"
            expert.reset(env)
            sim, carried = copy.deepcopy((env.unwrapped, expert))  # as the waypoint oracle
            np.testing.assert_array_equal(carried.act(sim), expert.act(env))
            runs.append(drive(env, expert.act))
        finally:
            env.close()
    (status, actions), (_, again) = runs
    assert status["success"] and not status["crashed"]
    assert len(actions) == len(again) and all(
        np.array_equal(a, b) for a, b in zip(actions, again, strict=True)
    )


# ------------------------------------------------------------------------------ reward
def test_reward_example_through_make_reward(examples):
    from drivelab.rl.observation import EnvConfigError
    from drivelab.rl.rewards import make_reward
    from drivelab.sim.suite import make_env

    reward = make_reward({"kind": "progress", "reference_speed": 25.0})
    env = make_env("stop_and_go", render=False)
    try:
        env.reset(seed=0)
        reward.reset(env)
        rewards = []
        for _ in range(5):
            _, _, _, _, info = env.step(np.zeros(2, np.float32))
            rewards.append(reward.step(env, np.zeros(2), info["drivelab"], 0.1))
    finally:
        env.close()
    # cruising at 15-20 m/s: 0.6-0.8 of the reference's distance per step, never an end
    assert all(0.5 < r < 0.9 and not stop for r, stop in rewards)
    with pytest.raises(EnvConfigError, match="crash_penalty"):
        make_reward({"kind": "progress", "crash_penalti": 2.0})


# ------------------------------------------------------------------------------ metric
def test_metric_example_on_the_facts_of_real_episodes(examples):
    from stop_and_go.metric import clean

    from drivelab.eval.metrics import aggregate
    from drivelab.sim.expert import make_expert
    from drivelab.sim.suite import make_env

    episodes = []
    for policy in ("expert", "zero"):
        env = make_env("stop_and_go", render=False)
        try:
            env.reset(seed=1)
            expert = make_expert(env)
            expert.reset(env)
            act = expert.act if policy == "expert" else (lambda e: np.zeros(2, np.float32))
            status, actions = drive(env, act)
        finally:
            env.close()
        episodes.append(
            {
                "scenario": "stop_and_go",
                "ability": "emergency_brake",
                **status,
                "steps": len(actions),
                "reward": 0.0,
                "wall_time": 0.0,
            }
        )
    assert [clean(e) for e in episodes] == [True, False]
    report = aggregate(episodes)
    assert report["overall"]["clean_rate"] == 0.5
    assert report["per_scenario"]["stop_and_go"]["clean_rate"] == 0.5


@pytest.mark.slow
def test_metric_example_on_an_evaluation(tmp_path):
    """A real evaluation in a fresh interpreter that sees the package: eval.json's tables
    hold its metric, and its scenario is evaluated by name."""
    src = write_examples(tmp_path)
    run = tmp_path / "expert-eval"
    proc = run_cli(
        [
            "-m",
            "drivelab.evaluate",
            "agent=expert",
            "scale=smoke",
            "eval.scenarios=[cut_in,stop_and_go]",
            "eval.gifs_per_scenario=0",
            "workers=1",
            f"paths.root_dir={tmp_path}",
            f"hydra.run.dir={run}",
        ],
        cwd=tmp_path,
        env={"PYTHONPATH": str(src)},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((run / "eval.json").read_text())
    assert report["overall"]["success_rate"] == 1.0 and report["overall"]["episodes"] == 2
    assert report["overall"]["clean_rate"] == 1.0  # the expert
    assert set(report["per_scenario"]) == {"cut_in", "stop_and_go"}
    assert report["per_scenario"]["stop_and_go"]["clean_rate"] == 1.0


# ------------------------------------------------------------------------------ study
def test_study_example_composes_and_its_rows_match_the_sweep(examples):
    from omegaconf import OmegaConf

    from drivelab.config import CONF_DIR, compose

    cfg = compose(
        [f"hydra.searchpath=[file://{CONF_DIR}]", "scale=smoke"],
        config_name="pool_study",
        config_dir=examples / "sweeps",
        return_hydra_config=True,
    )
    assert str(cfg.hydra.mode) == "RunMode.MULTIRUN"
    assert cfg.model.planner.name == "mlp" and cfg.eval.references is False
    swept = {
        k: str(v).split(",") for k, v in OmegaConf.to_container(cfg.hydra.sweeper.params).items()
    }
    table = OmegaConf.to_container(cfg.report.tables.pool)
    selections = [row["select"] for row in table["rows"]]
    for select in [*selections, table["reference"]["select"]]:
        for key, value in select.items():
            assert value in swept[key], f"{key}={value} is not swept ({swept})"
    assert table["reference"]["select"] in selections


@pytest.mark.slow
def test_study_example_runs_at_smoke(examples):
    root = examples
    proc = run_cli(
        [
            "-m",
            "drivelab.pipeline",
            "--config-dir",
            str(root / "sweeps"),
            "--config-name",
            "pool_study",
            "scale=smoke",
            "data=synthetic",
            "seed=0",
            "eval.scenarios=[cut_in]",
            "eval.episodes_per_scenario=1",
            "logger=csv",
            f"paths.root_dir={root}",
        ],
        cwd=root,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    runs = root / "outputs" / "sweeps" / "pool_study-smoke"
    assert len(list(runs.rglob("result.json"))) == 2
    report = run_report(root / "sweeps" / "pool_study.yaml", runs, root)
    assert report.returncode == 0, report.stderr[-3000:]
    table = pd.read_csv(root / "results" / "pool_study" / "table.csv")
    assert table["pool"].tolist() == ["attention", "mean"]
    assert table["n_seeds"].tolist() == [1, 1]
    assert table[["ds_mean", "val_ade_mean"]].notna().all().all()
