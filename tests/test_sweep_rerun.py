"""A study re-run after a failure: only the failed and the missing jobs run again, and the
report names every job still failing (a failed status.json, or no result.json)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pandas as pd
import pytest

from drivelab.commands.report import report

from conftest import read_json, run_cli

#: a study of its own: the planner's hidden width swept, -1 fails on purpose (no layer has
#: -1 units); validation metrics only (no closed loop), so it needs no dataset
STUDY = """\
defaults:
  - train
  - override data: synthetic
  - override hydra/launcher: joblib_cores
  - _self_

task_name: rerun_study
torch_threads: 1
eval:
  closed_loop: false
  references: false
  gifs_per_scenario: 0

hydra:
  mode: MULTIRUN
  sweep:
    dir: ${oc.env:DRIVELAB_ROOT,.}/outputs/sweeps/rerun_study-${scale_name}
    subdir: hidden_${model.planner.hidden}
  sweeper:
    params:
      model.planner.hidden: 16,32,-1

report:
  runs: outputs/sweeps/rerun_study-{scale}
  command: make rerun-study SCALE={scale}
  tables:
    val:
      kind: ablation
      closed_loop: false
      title: validation loss by planner width
      out: results/rerun_study
      label_columns: [hidden]
      metrics:
        - {column: val_loss, path: val.val/loss}
      rows:
        - {select: {model.planner.hidden: "16"}, hidden: "16"}
        - {select: {model.planner.hidden: "32"}, hidden: "32"}
        - {select: {model.planner.hidden: "-1"}, hidden: "-1"}
"""


@pytest.fixture
def study(tmp_path) -> Path:
    folder = tmp_path / "studies"
    folder.mkdir()
    path = folder / "rerun_study.yaml"
    path.write_text(STUDY)
    return path


def _job(
    runs: Path, name: str, status: dict | None, result: dict | None = None, hydra: bool = True
) -> Path:
    job = runs / name
    job.mkdir(parents=True)
    if hydra:  # what Hydra writes as each job starts
        (job / ".hydra").mkdir()
        (job / ".hydra" / "overrides.yaml").write_text(f"- model.planner.hidden={name}\n")
    if status is not None:
        (job / "status.json").write_text(json.dumps(status))
    if result is not None:
        (job / "result.json").write_text(json.dumps(result))
    return job


def _result(hidden: str, loss: float) -> dict:
    return {
        "experiment": "default",
        "seed": 0,
        "overrides": {"model.planner.hidden": hidden},
        "val": {"val/loss": loss},
    }


def test_report_names_every_job_still_failing(study, tmp_path, capsys):
    runs = tmp_path / "outputs" / "sweeps" / "rerun_study-smoke"
    _job(runs, "16", {"status": "succeeded"}, _result("16", 1.0))
    _job(runs, "32", {"status": "failed", "error": "RuntimeError: boom"})
    # failed on a re-run: the result.json left there is an earlier run's, not this config's
    _job(
        runs, "-1", {"status": "failed", "error": "CompositionError: bad width"}, _result("-1", 0.1)
    )
    _job(runs, "64", None)  # Hydra started it; it stopped before training wrote a status
    _job(runs, "8", {"status": "running", "config_hash": "abc"})
    _job(runs / "references", "expert", {"status": "succeeded"})  # not a job of the sweep
    written = report(study, "smoke", root=tmp_path)
    err = capsys.readouterr().err
    table = pd.read_csv(written["val"])
    assert table["n_seeds"].tolist() == [1, 0, 0]  # the stale result of -1 is not counted
    assert table["val_loss_mean"].iloc[0] == pytest.approx(1.0)
    md = written["val"].with_suffix(".md").read_text()
    # the table names each job relative to the runs folder (no machine's paths in a table)
    assert str(tmp_path) not in md
    notes = {
        line.split(": ", 1)[0].removeprefix("- "): line
        for line in md.splitlines()
        if line.startswith("- ") and line.split(": ", 1)[0][2:] in ("-1", "32", "64", "8")
    }
    assert sorted(notes) == ["-1", "32", "64", "8"]
    assert "failed (RuntimeError: boom)" in notes["32"]
    assert "bad width" in notes["-1"] and "earlier run" in notes["-1"]
    assert "no status.json" in notes["64"]
    assert "running" in notes["8"]
    assert "make rerun-study SCALE=smoke` runs only these" in md
    for name in ("-1", "32", "64", "8"):
        assert f"{runs / name}: " in err
    assert "4 job(s) without a result" in err and "make rerun-study SCALE=smoke" in err


def _sweep(study: Path, root: Path):
    env = {"DRIVELAB_ROOT": str(root)}
    return run_cli(
        [
            "-m",
            "drivelab.pipeline",
            "--config-dir",
            str(study.parent),
            "--config-name",
            study.stem,
            "scale=smoke",
            "logger=csv",
        ],
        cwd=root,
        env=env,
        timeout=900,
    )


def _report(study: Path, root: Path):
    proc = run_cli(["-m", "drivelab.report", str(study), "--scale", "smoke"], cwd=root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc, pd.read_csv(root / "results" / "rerun_study" / "table.csv")


@pytest.mark.slow  # ~1-2 min on 2 cores: three smoke trainings, one job failing twice
def test_a_rerun_runs_only_the_failed_and_missing_jobs(study, tmp_path):
    root = tmp_path
    first = _sweep(study, root)
    assert first.returncode != 0  # one job failed: the sweep says so
    runs = root / "outputs" / "sweeps" / "rerun_study-smoke"
    good, missing, bad = runs / "hidden_16", runs / "hidden_32", runs / "hidden_-1"
    assert (good / "result.json").is_file() and (missing / "result.json").is_file()
    assert read_json(bad / "status.json")["status"] == "failed"
    assert not (bad / "result.json").exists()
    proc, table = _report(study, root)
    assert table["n_seeds"].tolist() == [1, 1, 0]
    assert "rerun_study-smoke/hidden_-1: failed" in proc.stderr
    assert "1 job(s) without a result" in proc.stderr

    # before the re-run: one job lost (its folder deleted), and the failing job's folder
    # holding a result.json of another config (as after an earlier, different run there)
    shutil.rmtree(missing)
    (bad / "result.json").write_text(json.dumps({**_result("-1", 0.1), "result_hash": "old"}))
    # what the job itself wrote (Hydra rewrites .hydra/ and the log of every job it starts)
    kept = {
        p: p.stat().st_mtime_ns
        for p in good.rglob("*")
        if p.is_file() and ".hydra" not in p.parts and p.suffix != ".log"
    }
    assert {"result.json", "metrics.json", "last.ckpt"} <= {p.name for p in kept}
    bad_status = (bad / "status.json").stat().st_mtime_ns
    os.utime(bad / "status.json", ns=(bad_status - 10**9, bad_status - 10**9))

    second = _sweep(study, root)
    assert second.returncode != 0  # the bad width still fails
    log = second.stdout + second.stderr
    assert f"{good} already holds result.json for this config: skipping" in log
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # the finished job: untouched
    assert read_json(missing / "result.json")["overrides"]["model.planner.hidden"] == "32"
    assert (bad / "status.json").stat().st_mtime_ns > bad_status - 10**9  # it ran again
    assert read_json(bad / "status.json")["status"] == "failed"
    assert not (bad / "result.json").exists()  # the other config's result is set aside
    assert read_json(bad / "result.previous.json")["result_hash"] == "old"
    proc, table = _report(study, root)
    assert table["n_seeds"].tolist() == [1, 1, 0]
    assert "rerun_study-smoke/hidden_-1: failed" in proc.stderr
    assert "1 job(s) without a result" in proc.stderr
