"""Randomised traffic for collection (``+collect.randomize``, drivelab.sim.randomize): the
scenarios' declarations, resolving the user's value, the per-episode env config, a real
collection's manifest and resume, and that evaluation never applies it."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import pytest

from drivelab.errors import DataError, DrivelabError, PluginError
from drivelab.sim.randomize import (
    check_declarations,
    declarations,
    randomized_config,
    resolve_randomize,
)
from drivelab.sim.spec import ScenarioSpec
from drivelab.sim.suite import SCENARIOS, default_config, make_env, suite_names

from conftest import REPO

# --------------------------------------------------------------------------- declarations


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_installed_scenario_declares_valid_ranges(name):
    """Each declared key is in the env's default_config() and its limits contain the default
    (declarations() raises otherwise); every suite scenario declares something."""
    defaults = default_config(name)
    declared = declarations(name)
    assert set(declared) == set(SCENARIOS[name].randomize)
    for key, d in declared.items():
        values = d.default if d.ranged else [d.default]
        assert defaults[key] == d.default
        assert d.lo <= min(values) and max(values) <= d.hi, (name, key)
        assert d.lo < d.hi, (name, key)  # declaring a key that cannot widen says nothing
    if name in suite_names():
        assert declared, f"{name} is in the default suite but declares no randomisation"


def test_spec_refuses_a_malformed_declaration():
    base = dict(env_id="x/Y-v0", entry_point="m:C", ability="merging", expert="idm")
    with pytest.raises(DrivelabError, match=r"lo <= hi"):
        ScenarioSpec(**base, randomize={"vehicles_count": (5, 2)})
    with pytest.raises(DrivelabError, match=r"randomize"):
        ScenarioSpec(**base, randomize={"vehicles_count": ("a", 2)})
    assert ScenarioSpec(**base).randomize == {}
    assert ScenarioSpec(**base, randomize={"k": [1, 2]}).randomize == {"k": (1, 2)}


def test_declarations_are_checked_against_the_default_config():
    defaults = {"count": 4, "gap": [10.0, 20.0], "mode": "a", "scaling": 2.5}
    where = "Scenario 'demo': randomize"
    ok = check_declarations({"count": (2, 6), "gap": (5.0, 30.0)}, defaults, where)
    assert ok["count"].integer and not ok["count"].ranged and ok["gap"].ranged
    bad = [
        ({"cuont": (2, 6)}, "not a key.*Did you mean: count"),
        ({"scaling": (2.0, 3.0)}, "fixed by drivelab"),
        ({"gap": (12.0, 30.0)}, "does not contain the default"),
        ({"count": (5, 8)}, "does not contain the default"),
        ({"count": (2.5, 6)}, "integer"),
        ({"mode": (0, 1)}, "cannot be widened"),
    ]
    for declared, message in bad:
        with pytest.raises(PluginError, match=f"Scenario 'demo'.*{message}"):
            check_declarations(declared, defaults, where)


# --------------------------------------------------------------------------- resolving


def test_resolve_declared_fraction_and_mapping():
    names = ["ramp_merge", "intersection"]
    full = resolve_randomize("declared", names)
    assert list(full) == names
    for name in names:
        for key, d in declarations(name).items():
            assert full[name][key] == [d.lo, d.hi]
    assert resolve_randomize(1.0, names) == full
    half = resolve_randomize(0.5, names)
    # a range key: halfway from each default bound to its limit; a count rounds to nearest
    lo, hi = default_config("ramp_merge")["lane1_gap"]
    d = declarations("ramp_merge")["lane1_gap"]
    assert half["ramp_merge"]["lane1_gap"] == [(lo + d.lo) / 2, (hi + d.hi) / 2]
    assert half["intersection"]["initial_vehicle_count"] == [7, 10]  # 8 -> [5, 11]: 6.5, 9.5
    mapping = resolve_randomize({"intersection": {"spawn_probability": 0.7}}, names)
    assert mapping == {"intersection": {"spawn_probability": [0.7, 0.7]}}
    assert resolve_randomize(None, names) == {}


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (
            {"cut_in": {"gap": [3, 8]}},
            r"cut_in does not declare 'gap'.*cut_in declares .*cut_gap within \[3, 14\]",
        ),
        ({"cut_in": {"cut_gap": [1.0, 8.0]}}, r"outside the declared limits \[3, 14\]"),
        ({"cut_in": {"cut_gap": [9.0, 8.0]}}, r"lo <= hi"),
        ({"cut_in": {"left_vehicles": [0, 1.5]}}, r"a count; give integers"),
        ({"overtake": {"left_vehicles": [1, 2]}}, r"'overtake' is not a scenario of this run"),
        (0, r"must lie in \(0, 1\]"),
        (1.5, r"must lie in \(0, 1\]"),
        (-0.2, r"must lie in \(0, 1\]"),
        (True, r"give 'declared', a fraction"),
        ("widest", r"is not a randomisation"),
        ([0.5], r"give 'declared', a fraction"),
    ],
)
def test_resolve_refuses(value, message):
    with pytest.raises(DrivelabError, match=message):
        resolve_randomize(value, ["cut_in", "hard_brake"])


# --------------------------------------------------------------------------- one episode


def test_episode_config_is_deterministic_and_differs_from_the_default():
    assert randomized_config("intersection", None, 0) is None
    assert randomized_config("intersection", {"cut_in": {"cut_gap": [3, 8]}}, 0) is None
    configs = [randomized_config("intersection", "declared", seed) for seed in range(6)]
    assert configs[0] == randomized_config("intersection", "declared", 0)  # (scenario, seed)
    assert len({json.dumps(c, sort_keys=True) for c in configs}) > 1  # scalars drawn per seed
    defaults = default_config("intersection")
    for c in configs:
        assert 5 <= c["initial_vehicle_count"] <= 11 and 0.3 <= c["spawn_probability"] <= 0.9
        assert isinstance(c["initial_vehicle_count"], int)
        assert c != {k: defaults[k] for k in c}
    # a range key is passed on as the range (the env draws from it with its seeded RNG)
    assert randomized_config("cut_in", "declared", 3)["cut_gap"] == [3.0, 14.0]
    # the resolved form gives the same config as the user's value
    resolved = resolve_randomize("declared", ["intersection"])
    assert randomized_config("intersection", resolved, 4) == configs[4]


def test_randomized_env_differs_from_the_default_at_the_same_seed():
    def scene(name, config):
        env = make_env(name, config=config, render=False)
        try:
            env.reset(seed=2)
            road = env.unwrapped.road
            return len(road.vehicles), float(env.unwrapped.vehicle.speed)
        finally:
            env.close()

    assert scene("roundabout", {"ring_vehicles": 0}) == scene("roundabout", None)
    assert scene("roundabout", {"ring_vehicles": 3})[0] == scene("roundabout", None)[0] + 3
    wide = {"ego_speed": [14.0, 22.0], "left_vehicles": [6, 6]}
    assert scene("overtake", wide) != scene("overtake", None)


# --------------------------------------------------------------------------- collection


def _collect_cfg(tmp_path: Path, name: str, *overrides: str):
    from drivelab.config import compose

    return compose(
        [
            "scale=smoke",
            "data=expert",
            f"paths.root_dir={tmp_path}",
            f"data.root={tmp_path / name}",
            "collect.scenarios=[overtake]",
            "collect.episodes_per_scenario=1",
            "collect.val_fraction=0.0",
            "workers=1",
            *overrides,
        ]
    )


def test_collection_records_randomize_and_refuses_another_on_resume(tmp_path):
    from drivelab.commands.collect import collect
    from drivelab.data.shards import read_episode

    plain_summary = collect(_collect_cfg(tmp_path, "plain"))
    summary = collect(_collect_cfg(tmp_path, "rand", "+collect.randomize=declared"))
    plain = json.loads((tmp_path / "plain" / "manifest.json").read_text())
    rand = json.loads((tmp_path / "rand" / "manifest.json").read_text())
    assert "randomize" not in plain["collection"]  # the default manifest: as it always was
    assert "randomize" not in plain_summary
    assert rand["collection"]["randomize"] == resolve_randomize("declared", ["overtake"])
    assert summary["randomize"] == rand["collection"]["randomize"]
    assert summary["randomize_min_success"] == 0.8
    assert isinstance(summary["randomize_below_min_success"], list)
    (a, a_meta), (b, b_meta) = (
        read_episode(tmp_path / d / m["episodes"][0]["shard"])
        for d, m in (("plain", plain), ("rand", rand))
    )
    assert "randomized" not in a_meta["extra"]
    assert b_meta["extra"]["randomized"] == randomized_config("overtake", "declared", 0)
    assert a["ego"][0, 0] != b["ego"][0, 0]  # ego_speed [16, 20] -> [14, 22]: same draw, wider
    again = collect(_collect_cfg(tmp_path, "rand", "+collect.randomize=declared"))
    assert again["collected_now"] == 0  # the same randomize resumes
    for name, overrides in (
        ("rand", ("+collect.randomize=0.5",)),
        ("rand", ()),
        ("plain", ("+collect.randomize=declared",)),
    ):
        with pytest.raises(DataError, match=r"collect.randomize=.*another data directory"):
            collect(_collect_cfg(tmp_path, name, *overrides))


def test_collection_refuses_bad_randomize_before_anything_is_written(tmp_path):
    from drivelab.commands.collect import collect

    for overrides, message in (
        (("+collect.randomize.overtake.stopped_probability=[0.1,0.5]",), "outside the declared"),
        (("+collect.randomize.overtake.vehicles_count=[2,5]",), "does not declare"),
        (("+collect.randomize_min_success=0.9",), "collect.randomize is not"),
        (("+collect.randomize=declared", "+collect.randomize_min_success=2"), r"in \[0, 1\]"),
    ):
        with pytest.raises(DrivelabError, match=message):
            collect(_collect_cfg(tmp_path, "bad", *overrides))
        assert not (tmp_path / "bad").exists()


def test_low_expert_success_is_reported(caplog):
    from drivelab.commands.collect import print_summary, randomize_report

    summary = {
        "per_scenario": {
            "cut_in": {"episodes": 4, "success_rate": 0.5, "train": 4, "val": 0, "frames": 9},
            "overtake": {"episodes": 4, "success_rate": 1.0, "train": 4, "val": 0, "frames": 9},
        }
    }
    ranges = resolve_randomize("declared", ["cut_in", "overtake"])
    with caplog.at_level(logging.WARNING, logger="drivelab.collect"):
        report = randomize_report(summary, ranges, 0.8)
    assert report["randomize_below_min_success"] == ["cut_in"]
    assert "the expert solves cut_in in only 50%" in caplog.text and "overtake" not in caplog.text
    assert randomize_report(summary, ranges, 0.5)["randomize_below_min_success"] == []
    print_summary({**summary, **report})  # the table renders the randomised columns


def test_cli_refuses_an_undeclared_key_with_exit_2(tmp_path, run_here):
    proc = run_here(
        [
            "-m",
            "drivelab.collect",
            "scale=smoke",
            "collect.scenarios=[cut_in]",
            "+collect.randomize.cut_in.gap=[3,8]",
            f"data.root={tmp_path / 'data'}",
            f"paths.root_dir={tmp_path}",
        ],
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert (
        "cut_in does not declare 'gap'" in proc.stderr and "cut_gap within [3, 14]" in proc.stderr
    )
    assert not (tmp_path / "data").exists()


# --------------------------------------------------------------------------- evaluation


def test_evaluation_never_reads_collect_randomize():
    """Evaluation's settings are the same with and without collect.randomize, and no module
    of evaluation mentions it: the closed loop runs the default ranges (or eval.env_overrides)."""
    from drivelab.commands.evaluate import eval_settings
    from drivelab.config import compose

    plain = eval_settings(compose(["scale=smoke", "data=synthetic"]))
    rand = compose(["scale=smoke", "data=synthetic", "+collect.randomize=declared"])
    assert rand.collect.randomize == "declared"
    assert eval_settings(rand) == plain
    # DAgger's rollouts (drivelab.eval.dagger) drive the student in the randomised traffic of
    # dagger.randomize by design: they collect data, they score nothing
    sources = [
        REPO / "src/drivelab/commands/evaluate.py",
        *(p for p in (REPO / "src/drivelab/eval").rglob("*.py") if p.name != "dagger.py"),
    ]
    for path in sources:
        text = path.read_text().replace("randomize_behavior", "")
        assert not re.search(r"randomi[sz]", text), f"{path} reads the collection's randomisation"


# --------------------------------------------------------------------------- docs


def test_docs_table_is_the_declarations():
    """docs/randomize.md lists every built-in scenario's declarations as they are."""
    text = (REPO / "docs" / "randomize.md").read_text()
    rows = re.findall(r"^\| (\w+) \| `(\w+)` \| (.+?) \| \[(.+?)\] \|", text, re.M)
    table = {(s, k): w for s, k, _, w in rows}
    want = {
        (name, key): f"{d.lo:g}, {d.hi:g}"
        for name in suite_names()
        for key, d in declarations(name).items()
    }
    assert table == want
    assert (
        'make collect ARGS="+collect.randomize=declared data.root=data/expert-small-rand"' in text
    )
