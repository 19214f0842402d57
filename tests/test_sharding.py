"""Sharded collection and evaluation: ``collect.shard`` / ``eval.shard`` split the episodes,
each shard writes its own part, a merge writes the one manifest / eval.json."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drivelab.data.manifest import ShardSpec
from drivelab.errors import DrivelabError

from conftest import read_json, run_cli

COLLECT = [
    "scale=smoke",
    "data=expert",
    "collect.scenarios=[hard_brake]",
    "collect.episodes_per_scenario=2",
    "workers=1",
]


def test_shard_spec_splits_every_episode_once_in_a_stable_order():
    assert ShardSpec.parse("1/3") == ShardSpec(1, 3) and str(ShardSpec(1, 3)) == "1/3"
    assert ShardSpec.parse(None) is None and ShardSpec.parse("") is None
    plan = [(s, seed) for s in ("a", "b", "c") for seed in range(5)]
    for n in (1, 2, 4, 15, 20):
        parts = [ShardSpec(i, n).take(plan) for i in range(n)]
        assert sorted(x for p in parts for x in p) == sorted(plan)
        assert sum(map(len, parts)) == len(plan)
        assert parts == [ShardSpec.parse(f"{i}/{n}").take(plan) for i in range(n)]
        for i, part in enumerate(parts):  # the order of the plan is kept, owner() agrees
            assert part == sorted(part, key=plan.index)
            assert all(ShardSpec(i, n).owner(plan.index(x)) == i for x in part)
    assert {s for s, _ in ShardSpec(0, 2).take(plan)} == {"a", "b", "c"}  # scenarios mixed
    for bad in ("3/2", "2/2", "-1/2", "1/0", "a/b", "2", "1/2/3", "1.5/2"):
        with pytest.raises(DrivelabError, match=r"eval\.shard=.* write I/N"):
            ShardSpec.parse(bad, "eval.shard")


def _collect(root: Path, *overrides: str) -> dict:
    from drivelab.commands.collect import collect
    from drivelab.config import compose

    return collect(
        compose(
            [*COLLECT, f"paths.root_dir={root}", "+collect.shard=null", "+merge=false", *overrides]
        )
    )


def _episodes(root: Path) -> dict:
    manifest = read_json(root / "data" / "expert-smoke" / "manifest.json")
    assert manifest is not None
    # the shard files' bytes hold their creation time; the episodes themselves must agree
    drop = ("sha256", "size")
    return {
        e["episode_id"]: {k: v for k, v in e.items() if k not in drop} for e in manifest["episodes"]
    }


def test_collection_shards_write_their_own_parts_and_merge_into_one_manifest(tmp_path):
    data = tmp_path / "sharded" / "data" / "expert-smoke"
    first = _collect(tmp_path / "sharded", "collect.shard=0/2")
    assert first["shard"] == "0/2" and first["episodes"] == 1
    assert (data / "parts" / "manifest-0-of-2.json").is_file()
    assert not (data / "manifest.json").exists()  # shards never write the dataset's manifest
    with pytest.raises(
        DrivelabError,
        match=r"shard 1/2: 1 episode\(s\) missing .*"
        r"collect\.shard=1/2",
    ):
        _collect(tmp_path / "sharded", "merge=true")
    assert not (data / "manifest.json").exists()
    _collect(tmp_path / "sharded", "collect.shard=1/2")
    merged = _collect(tmp_path / "sharded", "merge=true")
    assert merged["episodes"] == 2 and len(merged["merged_parts"]) == 2
    assert not (data / "parts").exists()  # merged parts are gone
    again = _collect(tmp_path / "sharded", "collect.shard=1/2")  # done: nothing to collect
    assert again["collected_now"] == 0
    with pytest.raises(DrivelabError, match="drop collect.shard"):
        _collect(tmp_path / "sharded", "merge=true", "collect.shard=0/2")


@pytest.mark.slow
def test_bad_shard_spec_exits_2_naming_the_form(tmp_path):
    proc = run_cli(
        [
            "-m",
            "drivelab.collect",
            *COLLECT,
            "collect.shard=3/2",
            f"paths.root_dir={tmp_path}",
            f"hydra.run.dir={tmp_path}/run",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "collect.shard='3/2' is not a shard: write I/N with 0 <= I < N" in proc.stderr
    assert not (tmp_path / "data").exists()


@pytest.mark.slow
def test_multiruns_over_shards_fill_one_dataset_and_one_eval_json(tmp_path):
    """On Hydra's basic launcher, through the commands a user types."""
    args = [*COLLECT, "collect.episodes_per_scenario=3", f"paths.root_dir={tmp_path}"]
    proc = run_cli(
        [
            "-m",
            "drivelab.collect",
            "hydra.mode=MULTIRUN",
            *args,
            "collect.shard=0/2,1/2",
            f"hydra.sweep.dir={tmp_path}/collect",
        ],
        cwd=tmp_path,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = run_cli(
        ["-m", "drivelab.collect", "merge=true", *args, f"hydra.run.dir={tmp_path}/merge"],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert sorted(_episodes(tmp_path)) == [f"hard_brake-0000{i}" for i in range(3)]
    _collect(tmp_path / "single", "collect.episodes_per_scenario=3")  # one process
    assert _episodes(tmp_path) == _episodes(tmp_path / "single")

    ev = [
        "agent=constant_velocity",
        "scale=smoke",
        "episodes=2",
        "eval.scenarios=[overtake,hard_brake]",
        "workers=1",
        f"paths.root_dir={tmp_path}",
    ]
    proc = run_cli(
        [
            "-m",
            "drivelab.evaluate",
            "hydra.mode=MULTIRUN",
            *ev,
            "eval.shard=0/2,1/2",
            f"hydra.sweep.dir={tmp_path}/eval",
        ],
        cwd=tmp_path,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not (tmp_path / "eval" / "eval.json").exists()
    proc = run_cli(
        [
            "-m",
            "drivelab.evaluate",
            "merge=true",
            f"paths.root_dir={tmp_path}",
            f"hydra.run.dir={tmp_path}/eval",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    merged = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert [e["episode"] for e in merged["episodes"]] == [
        "hard_brake-100000",
        "hard_brake-100001",
        "overtake-100000",
        "overtake-100001",
    ]
    assert merged["merged"]["shards"] == 2
    gifs = sorted(p.name for p in (tmp_path / "eval" / "gifs").glob("*.gif"))
    assert len(gifs) == 4 and sum(n.endswith("-worst.gif") for n in gifs) == 2
