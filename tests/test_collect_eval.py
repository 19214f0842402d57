"""Collection and closed-loop evaluation end to end on real scenarios (small and fast ones)."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drivelab.testing import session_dir

from conftest import read_json, run_cli

SCENARIOS = "collect.scenarios=[overtake,hard_brake]"


def collect(
    root: Path, *extra: str, timeout: float = 600, run=run_cli
) -> subprocess.CompletedProcess:
    """``python -m drivelab.collect`` of the module's scenarios into ``root``, by ``run``
    (a fresh interpreter unless given ``run_here``)."""
    return run(
        [
            "-m",
            "drivelab.collect",
            "scale=smoke",
            "data=expert",
            SCENARIOS,
            f"paths.root_dir={root}",
            f"hydra.run.dir={root}/collect-run",
            *extra,
        ],
        cwd=root,
        timeout=timeout,
    )


def manifest(root: Path) -> dict:
    """manifest.json with its episode list keyed by episode id."""
    m = read_json(root / "data" / "expert-smoke" / "manifest.json")
    m["episodes"] = {e["episode_id"]: e for e in m["episodes"]}
    return m


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A collected smoke dataset (2 episodes of each scenario), collected once per session
    (``session_dir``: the xdist workers share it) and copied for this module's worker,
    whose tests change it."""

    def build(folder: Path) -> None:
        proc = collect(folder, "workers=2")
        assert proc.returncode == 0, proc.stderr[-3000:]

    root = tmp_path_factory.mktemp("collect")
    shutil.copytree(session_dir(tmp_path_factory, "collect-eval", build), root, dirs_exist_ok=True)
    return root


def test_collection_writes_every_planned_episode_with_checksums(dataset):
    m = manifest(dataset)
    ids = sorted(m["episodes"])
    assert ids == ["hard_brake-00000", "hard_brake-00001", "overtake-00000", "overtake-00001"]
    for rec in m["episodes"].values():
        shard = dataset / "data" / "expert-smoke" / rec["shard"]
        assert shard.stat().st_size == rec["size"] and len(rec["sha256"]) == 64
        assert isinstance(rec["outcome"]["success"], bool) and rec["length"] > 50
        assert rec["split"] in ("train", "val")


def test_rerun_collects_nothing_new(dataset, run_here):
    before = manifest(dataset)
    proc = collect(dataset, "workers=1", run=run_here)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "0 to collect" in proc.stderr + proc.stdout
    assert manifest(dataset)["episodes"] == before["episodes"]


def test_corrupt_shard_is_named_and_collected_again(dataset, run_here):
    m = manifest(dataset)
    rec = m["episodes"]["overtake-00001"]
    shard = dataset / "data" / "expert-smoke" / rec["shard"]
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 3])
    proc = collect(dataset, "workers=1", run=run_here)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stderr + proc.stdout
    assert "1 to collect" in out
    new = manifest(dataset)["episodes"]["overtake-00001"]
    assert new["length"] == rec["length"] and new["outcome"] == rec["outcome"]  # same episode
    from drivelab.data.shards import verify_shard

    verify_shard(shard, new["sha256"], size=new["size"], length=new["length"])


def test_killed_collection_resumes_without_duplicates(dataset, tmp_path, run_here):
    """The module's dataset (2 episodes per scenario) grown to 3 per scenario by a collection
    SIGKILLed after its first new episode; the same command again adds only the rest."""
    root = tmp_path / "root"
    shutil.copytree(dataset / "data", root / "data")
    before = set(manifest(root)["episodes"])
    assert len(before) == 4
    args = [
        sys.executable,
        "-m",
        "drivelab.collect",
        "scale=smoke",
        "data=expert",
        SCENARIOS,
        "collect.episodes_per_scenario=3",
        "workers=1",
        f"paths.root_dir={root}",
        f"hydra.run.dir={root}/run",
    ]
    proc = subprocess.Popen(args, cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if len(manifest(root)["episodes"]) > len(before):
                break
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.2)
    assert proc.poll() is None, "collection finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = set(manifest(root)["episodes"])
    assert before < done_before and len(done_before) < 6
    again = run_here(args[1:], cwd=root)  # the resume in this process
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"{6 - len(done_before)} to collect" in again.stderr + again.stdout
    after = manifest(root)["episodes"]
    assert sorted(after) == sorted(
        f"{s}-{i:05d}" for s in ("hard_brake", "overtake") for i in range(3)
    )
    shards = list((root / "data" / "expert-smoke" / "shards").rglob("*.h5"))
    assert len(shards) == 6  # no duplicate, no orphan temp file counted as a shard


def test_train_on_collected_data_then_evaluate_the_checkpoint(dataset, tmp_path, run_here):
    run_dir = tmp_path / "train"
    proc = run_cli(
        [
            "-m",
            "drivelab.train",
            "scale=smoke",
            "data=expert",
            "logger=csv",
            f"paths.root_dir={dataset}",
            f"hydra.run.dir={run_dir}",
        ],
        cwd=dataset,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = read_json(run_dir / "metrics.json")
    assert "expert data" in metrics["data"] and metrics["val/ade"] > 0
    ev = run_here(
        [
            "-m",
            "drivelab.evaluate",
            "agent=checkpoint",
            f"ckpt={run_dir}/checkpoints/last.ckpt",
            "scale=smoke",
            "episodes=1",
            "eval.scenarios=[overtake]",
            "workers=1",
            f"paths.root_dir={dataset}",
            f"hydra.run.dir={tmp_path}/eval",
        ],
        cwd=dataset,
    )
    assert ev.returncode == 0, ev.stderr[-3000:]
    report = read_json(tmp_path / "eval" / "eval.json")
    for section in (
        report["overall"],
        report["per_scenario"]["overtake"],
        report["per_ability"]["overtaking"],
    ):
        for key in (
            "driving_score",
            "success_rate",
            "route_completion",
            "crash_rate",
            "overtime_rate",
            "episodes",
        ):
            assert key in section, key
        assert 0 <= section["driving_score"] <= 100 and 0 <= section["success_rate"] <= 1
    assert "multi_ability" in report["overall"]
    assert list((tmp_path / "eval" / "gifs").glob("*.gif"))
    extras = list((tmp_path / "eval" / "extras").glob("*.npz"))
    assert extras  # the planner's per-step extras (attention weights of the mlp planner)


@pytest.mark.slow  # > 10 s: the default suite stays under 10 min on 2 cores
def test_constant_velocity_does_not_score_like_the_expert(tmp_path):
    """On a stopped/slow leader and a hard-braking leader, keeping speed must be punished."""
    reports = {}
    for agent in ("expert", "constant_velocity"):
        proc = run_cli(
            [
                "-m",
                "drivelab.evaluate",
                f"agent={agent}",
                "scale=smoke",
                "episodes=2",
                "eval.scenarios=[overtake,hard_brake]",
                "eval.gifs_per_scenario=0",  # the scores are the point here (test_gifs.py)
                "workers=2",
                f"paths.root_dir={tmp_path}",
                f"hydra.run.dir={tmp_path}/{agent}",
            ],
            cwd=tmp_path,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        reports[agent] = read_json(tmp_path / agent / "eval.json")["overall"]
    assert reports["expert"]["success_rate"] == 1.0
    assert reports["constant_velocity"]["crash_rate"] >= 0.5
    assert reports["expert"]["driving_score"] > reports["constant_velocity"]["driving_score"] + 30
