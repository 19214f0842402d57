"""eval.json depends on the episodes only: not on ``workers``, ``eval.batch_envs`` or how
the episodes were sharded (up to a model's float rounding)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

SCENARIOS = ["overtake", "hard_brake"]
#: facts of how a run went, not of what it drove
TIMING = {
    "wall_time",
    "agent_cpu_s",
    "sim_cpu_s",
    "observe_cpu_s",
    "avg_wall_time",
    "wall_time_s",
    "episodes_per_minute",
    "agent_cpu_over_sim",
    "observe_cpu_over_sim",
    "batch_envs",
    "merged",
}


@pytest.fixture(scope="module")
def settings():
    from drivelab.commands.evaluate import eval_settings
    from drivelab.config import compose

    return eval_settings(compose(["scale=smoke", "data=synthetic"]))


def same(a, b, rel: float = 0.0, path: str = "eval.json") -> None:
    """Assert two reports agree (timing keys aside), floats within ``rel``."""
    if isinstance(a, dict) and isinstance(b, dict):
        keys = (set(a) | set(b)) - TIMING
        assert set(a) - TIMING == set(b) - TIMING, (path, sorted(set(a) ^ set(b)))
        for k in sorted(keys):
            same(a[k], b[k], rel, f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            same(x, y, rel, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float) and rel:
        assert math.isclose(a, b, rel_tol=rel, abs_tol=rel), (path, a, b)
    else:
        assert a == b, (path, a, b)


def test_merged_shards_equal_one_process(settings, tmp_path):
    """Two shards written as ``drivelab.evaluate eval.shard=I/2`` writes them, merged, against
    one process over the same episodes: the metrics, the episode list and the GIFs."""
    from drivelab.commands.evaluate import evaluate, merge, part_name
    from drivelab.data.manifest import ShardSpec
    from drivelab.runs import write_json_atomic

    one = evaluate(
        "constant_velocity",
        settings,
        ["hard_brake"],
        2,
        100_000,
        1,
        tmp_path / "one",
        gifs_per_scenario=1,
    )
    one["ckpt"] = None
    for i in range(2):
        out = tmp_path / "sharded" / str(i)
        part = evaluate(
            "constant_velocity",
            settings,
            ["hard_brake"],
            2,
            100_000,
            1,
            out,
            gifs_per_scenario=1,
            shard=ShardSpec(i, 2),
        )
        assert part["shard"] == f"{i}/2" and len(part["episodes"]) == 1
        write_json_atomic(out / part_name(ShardSpec(i, 2)), {**part, "ckpt": None})
    merged = merge(tmp_path / "sharded")
    same(merged, one)
    assert merged["merged"]["shards"] == 2
    gifs = sorted(p.name for p in (tmp_path / "sharded" / "gifs").glob("*.gif"))
    assert gifs == sorted(p.name for p in (tmp_path / "one" / "gifs").glob("*.gif"))
    assert not list((tmp_path / "sharded").glob("*/gifs/*.gif"))  # moved, or dropped
    assert (tmp_path / "sharded" / "eval.json").is_file()


def test_merge_names_the_missing_shard_and_writes_nothing(settings, tmp_path):
    from drivelab.commands.evaluate import evaluate, merge, part_name
    from drivelab.data.manifest import ShardSpec
    from drivelab.errors import DrivelabError
    from drivelab.runs import write_json_atomic

    part = evaluate(
        "constant_velocity",
        settings,
        ["hard_brake"],
        3,
        100_000,
        1,
        None,
        gifs_per_scenario=0,
        shard=ShardSpec(1, 3),
    )
    assert [e["seed"] for e in part["episodes"]] == [100_001]
    write_json_atomic(tmp_path / "1" / part_name(ShardSpec(1, 3)), part)
    with pytest.raises(DrivelabError, match=r"shard\(s\) 0/3, 2/3 have no report"):
        merge(tmp_path)
    assert not (tmp_path / "eval.json").exists()
    with pytest.raises(DrivelabError, match="Nothing to merge"):
        merge(tmp_path / "1" / "empty")
    with pytest.raises(DrivelabError, match="eval.shard=3/4 gets no episode"):
        evaluate(
            "constant_velocity",
            settings,
            ["hard_brake"],
            3,
            100_000,
            1,
            None,
            0,
            shard=ShardSpec(3, 4),
        )


def test_eval_json_does_not_depend_on_batch_envs(settings):
    """The constant-velocity planner has no weights: batching cannot even round."""
    from drivelab.commands.evaluate import evaluate

    reports = [
        evaluate(
            "constant_velocity",
            {**settings, "batch_envs": b},
            SCENARIOS,
            2,
            100_000,
            1,
            None,
            gifs_per_scenario=0,
        )
        for b in (1, 3)
    ]
    same(reports[0], reports[1])


@pytest.mark.slow
def test_eval_json_does_not_depend_on_workers_or_batch_envs(smoke_run: Path):
    """A trained model, one process one episode at a time against 2 worker processes with
    3 episodes in lockstep: the same report up to float rounding (measured: route completion
    within 1e-8 for the default model and KTP + E-MoE at smoke)."""
    from drivelab.commands.evaluate import eval_settings, evaluate
    from drivelab.config import compose

    settings = eval_settings(
        compose(["scale=smoke", "data=synthetic"]), str(smoke_run / "checkpoints" / "last.ckpt")
    )
    a = evaluate(
        "checkpoint",
        {**settings, "batch_envs": 1},
        SCENARIOS,
        3,
        100_000,
        1,
        None,
        gifs_per_scenario=0,
    )
    b = evaluate(
        "checkpoint",
        {**settings, "batch_envs": 3},
        SCENARIOS,
        3,
        100_000,
        2,
        None,
        gifs_per_scenario=0,
    )
    same(a, b, rel=1e-6)
