"""The examples of docs/extending.md work: a scenario, an expert, a metric and a study.

Every code block of that page that starts with ``# file: <name>`` is written to a temporary
folder as it stands, and run the way the page says; the blocks that edit drivelab's own
files (the suite's line, the scenario's ``make_expert``) are executed against the copies.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import re
import runpy
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import REPO, run_cli, run_report

DOC = REPO / "docs" / "extending.md"
FENCE = re.compile(r"^( *)```(python|yaml)\n(.*?)^\1```", re.M | re.S)


def doc_blocks() -> list[str]:
    """Every fenced python / yaml block of the page, dedented."""
    return [textwrap.dedent(m.group(3)) for m in FENCE.finditer(DOC.read_text())]


def block_with(text: str) -> str:
    found = [b for b in doc_blocks() if text in b]
    assert len(found) == 1, f"docs/extending.md: {len(found)} blocks contain {text!r}"
    return found[0]


@pytest.fixture
def examples(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The page's ``# file:`` blocks written under tmp_path (on sys.path), and the example
    scenario added to the suite by the page's own ``ScenarioSpec`` line."""
    from drivelab.sim import suite

    for block in doc_blocks():
        first, _, body = block.partition("\n")
        if first.startswith("# file: "):
            path = tmp_path / first.removeprefix("# file: ").strip()
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(block)
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in ("stop_and_go", "gap_keeper", "clean_runs"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    line = block_with('"drivelab/StopAndGo-v0"')  # the suite entry (ScenarioSpec)
    spec = eval(
        line.strip().rstrip(","),
        {
            "ScenarioSpec": suite.ScenarioSpec,  # noqa: S307
            "_S": "drivelab.sim.scenarios",
        },
    )
    assert spec.entry_point == "drivelab.sim.scenarios.stop_and_go:StopAndGoEnv"
    # the copy lives in tmp_path, not in src/drivelab/sim/scenarios/
    monkeypatch.setitem(
        suite.SCENARIOS,
        spec.name,
        dataclasses.replace(spec, entry_point="stop_and_go:StopAndGoEnv"),
    )
    return tmp_path


def drive(env, policy) -> tuple[dict, list[np.ndarray]]:
    """One episode from the current state; the last ``info["drivelab"]`` and the actions."""
    actions, done, info = [], False, {}
    while not done:
        action = np.asarray(policy(env), np.float32)
        actions.append(action)
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    return info["drivelab"], actions


# ------------------------------------------------------------------------------ scenario
def test_scenario_example_is_driven_by_its_expert(examples, capsys):
    runpy.run_path(str(examples / "drive_stop_and_go.py"))
    assert capsys.readouterr().out.split() == ["True", "1.0"]  # as the page says


def test_scenario_example_is_a_test_of_its_ability(examples):
    """A constant-speed ego (zero action) runs into the leader; the recorder reads it."""
    from drivelab.schema import STEP_FIELDS
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import by_ability, make_env

    assert "stop_and_go" in by_ability()["emergency_brake"]
    env = make_env("stop_and_go")
    try:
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
def test_expert_example_drives_the_scenario_deterministically(examples, monkeypatch):
    import gap_keeper
    import stop_and_go

    from drivelab.sim import suite
    from drivelab.sim.expert import make_expert

    # the page's make_expert method, in a copy of the scenario, its import pointing at the copy
    monkeypatch.setitem(sys.modules, "drivelab.sim.expert_gap", gap_keeper)
    namespace: dict = {}
    exec(textwrap.dedent(block_with("def make_expert")), namespace)  # noqa: S102
    cls = type(
        "StopAndGoGapEnv", (stop_and_go.StopAndGoEnv,), {"make_expert": namespace["make_expert"]}
    )
    monkeypatch.setattr(stop_and_go, "StopAndGoGapEnv", cls, raising=False)
    monkeypatch.setitem(
        suite.SCENARIOS,
        "stop_and_go_gap",
        dataclasses.replace(
            suite.SCENARIOS["stop_and_go"],
            name="stop_and_go_gap",
            env_id="drivelab/StopAndGoGap-v0",
            entry_point="stop_and_go:StopAndGoGapEnv",
        ),
    )

    runs = []
    for _ in range(2):
        env = suite.make_env("stop_and_go_gap", render=False)
        try:
            env.reset(seed=3)
            expert = make_expert(env)
            assert isinstance(expert, gap_keeper.GapKeeper)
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


# ------------------------------------------------------------------------------ metric
def test_metric_example_on_the_facts_of_real_episodes(examples, tmp_path):
    import clean_runs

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
            status, _ = drive(env, act)
        finally:
            env.close()
        episodes.append({"scenario": "stop_and_go", **status})
    assert [clean_runs.clean(e) for e in episodes] == [True, False]
    path = tmp_path / "eval.json"
    path.write_text(json.dumps({"episodes": episodes}))
    assert clean_runs.clean_rate(path) == {"stop_and_go": 0.5, "overall": 0.5}


@pytest.mark.slow
def test_metric_example_on_an_evaluation(examples, tmp_path):
    """The script as the page runs it, on the eval.json of a real evaluation."""
    run = tmp_path / "expert-eval"
    proc = run_cli(
        [
            "-m",
            "drivelab.evaluate",
            "agent=expert",
            "scale=smoke",
            "eval.scenarios=[cut_in,traffic_light]",
            "eval.gifs_per_scenario=0",
            "workers=1",
            f"paths.root_dir={tmp_path}",
            f"hydra.run.dir={run}",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = run_cli([str(examples / "clean_runs.py"), str(run / "eval.json")], cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    rates = json.loads(out.stdout)
    assert rates == {"cut_in": 1.0, "traffic_light": 1.0, "overall": 1.0}  # the expert
    report = json.loads((run / "eval.json").read_text())
    assert report["overall"]["success_rate"] == 1.0 and report["overall"]["episodes"] == 2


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
