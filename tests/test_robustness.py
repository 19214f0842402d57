"""drivelab.robustness: the shifted suites, the paired gaps, a smoke run, its resume, bad input."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from drivelab.errors import DrivelabError

from conftest import read_json, run_cli

SEED = 100_000
SHIFTS = ("dense", "fast_npcs", "short_gaps")
#: two scenarios every shift changes, of two abilities: the smoke run's suite
SMOKE = [
    "-m",
    "drivelab.robustness",
    "agent=constant_velocity",
    "scale=smoke",
    "eval.scenarios=[cut_in,overtake]",
    "workers=1",
]


def _cfg(*overrides: str):
    from drivelab.config import compose

    return compose(["scale=smoke", *overrides], config_name="robustness")


def _scene(name: str, overrides: dict | None, seed: int = SEED):
    """The scenario's env reset at ``seed`` with ``overrides`` (closed by the caller)."""
    from drivelab.sim.suite import make_env

    env = make_env(name, config=overrides, render=False)
    env.reset(seed=seed)
    return env


# --------------------------------------------------------------------------- the shift files


def test_every_shift_file_validates_and_changes_what_it_says():
    from drivelab.commands.robustness import available_shifts, load_shift
    from drivelab.sim.suite import check_env_overrides, default_config, suite_names

    assert set(SHIFTS) <= set(available_shifts())
    for name in available_shifts():
        shift = load_shift(name)
        assert shift.description
        assert check_env_overrides(shift.env_overrides) == shift.env_overrides
        assert set(shift.env_overrides) <= set(suite_names())  # the default suite's scenarios
        for scenario, keys in shift.env_overrides.items():
            defaults = default_config(scenario)
            for key, value in keys.items():
                assert value != defaults[key], f"{name}: {scenario}.{key} is its default"
    # each shift covers the default suite's scenarios that have a key for it
    assert set(load_shift("dense").env_overrides) == set(suite_names())
    assert set(load_shift("short_gaps").env_overrides) == set(suite_names()) - {"roundabout"}
    assert set(load_shift("fast_npcs").env_overrides) == {
        "ramp_merge",
        "main_road_merge",
        "overtake",
        "cut_in",
    }


def test_dense_puts_more_vehicles_on_the_road_at_the_same_seeds():
    from drivelab.commands.robustness import load_shift

    dense = load_shift("dense").env_overrides
    for name in dense:
        if name == "roundabout":  # only its spawn rate and cap: NPCs arrive over time
            continue
        counts = {}
        for label, cfg in (("default", None), ("dense", dense[name])):
            n = 0
            for seed in range(SEED, SEED + 3):
                env = _scene(name, cfg, seed)
                n += len(env.unwrapped.road.vehicles)
                env.close()
            counts[label] = n
        assert counts["dense"] > counts["default"], (name, counts)


def test_fast_npcs_and_short_gaps_change_the_scene_at_the_same_seed():
    """At the same seeds, the shifted cut_in starts its cutter faster and closer than the
    default suite's, inside the shift file's ranges; the shifted hard_brake leader is closer."""
    from drivelab.commands.robustness import load_shift
    from drivelab.sim.suite import default_config

    def cut_in(cfg, seed):
        env = _scene("cut_in", cfg, seed)
        u = env.unwrapped
        try:
            return (
                u.lane_s(u.cutter) - u.lane_s(u.vehicle) - u.cutter.LENGTH,
                u.cutter.speed - u.vehicle.speed,
            )
        finally:
            env.close()

    def leader_gap(cfg, seed):
        env = _scene("hard_brake", cfg, seed)
        u = env.unwrapped
        try:
            return u.lane_s(u.leader) - u.lane_s(u.vehicle)
        finally:
            env.close()

    fast = load_shift("fast_npcs").env_overrides
    short = load_shift("short_gaps").env_overrides
    gain_lo, gain_hi = fast["cut_in"]["cut_speed_gain"]
    gap_lo, gap_hi = short["cut_in"]["cut_gap"]
    # the fast range starts where the default one ends: a draw of it is a faster cutter
    assert gain_lo >= default_config("cut_in")["cut_speed_gain"][1]
    eps = 1e-6
    for seed in range(SEED, SEED + 3):
        gap, gain = cut_in(None, seed)
        _, fast_gain = cut_in(fast["cut_in"], seed)
        short_gap, _ = cut_in(short["cut_in"], seed)
        assert gain_lo - eps <= fast_gain <= gain_hi + eps and fast_gain > gain, seed
        assert gap_lo - eps <= short_gap <= gap_hi + eps and short_gap < gap, seed
        assert leader_gap(short["hard_brake"], seed) < leader_gap(None, seed), seed


def _episode(scenario: str, ability: str, seed: int, rc: float, success: bool, crashed: bool):
    """An episode summary of the evaluator's shape: DS = 100 * rc * 0.6 per crash."""
    return {
        "scenario": scenario,
        "ability": ability,
        "seed": seed,
        "episode": f"{scenario}-{seed}",
        "route_completion": rc,
        "success": success,
        "crashed": crashed,
        "hit_static": False,
        "off_road_steps": 0,
        "red_light": 0,
        "speeding_steps": 0,
        "timed_out": False,
        "steps": 100,
        "reward": 0.0,
        "wall_time": 0.1,
    }


def test_paired_gap_on_a_constructed_example():
    from drivelab.commands.robustness import paired_gap

    base = [{"scenario": "a", "seed": s, "x": x} for s, x in ((1, 1.0), (2, 2.0), (3, 3.0))]
    # the same episodes in another order: pairs by (scenario, seed), not by position
    shifted = [{"scenario": "a", "seed": s, "x": x} for s, x in ((3, 3.0), (1, 2.0), (2, 4.0))]
    gap = paired_gap(base, shifted, lambda e: e["x"])
    # differences 1, 2, 0: mean 1, std 1, t_{0.975, 2} = 4.3027 -> 1 +- 4.3027 / sqrt(3)
    assert gap["n"] == 3 and gap["mean"] == pytest.approx(1.0) and gap["std"] == pytest.approx(1.0)
    half = 4.302653 / math.sqrt(3)
    assert gap["ci_low"] == pytest.approx(1.0 - half, abs=1e-5)
    assert gap["ci_high"] == pytest.approx(1.0 + half, abs=1e-5)
    one = paired_gap(base[:1], shifted[1:2], lambda e: e["x"])
    assert one["mean"] == 1.0 and math.isnan(one["std"]) and math.isnan(one["ci_low"])
    with pytest.raises(DrivelabError, match="cannot pair"):
        paired_gap(base, shifted[:2], lambda e: e["x"])
    with pytest.raises(DrivelabError, match="cannot pair"):
        paired_gap(base, [{**shifted[0], "seed": 9}, *shifted[1:]], lambda e: e["x"])


def test_table_gaps_are_the_paired_differences_of_the_evaluator_tables():
    from drivelab.commands.robustness import DEFAULT_SUITE, expert_checks, robustness_table
    from drivelab.eval.metrics import aggregate

    def report(rows):
        eps = [_episode(*r) for r in rows]
        return {**aggregate(eps), "episodes": eps}

    base = report(
        [
            ("cut_in", "emergency_brake", 1, 1.0, True, False),  # DS 100
            ("cut_in", "emergency_brake", 2, 1.0, True, False),  # DS 100
            ("overtake", "overtaking", 1, 0.5, False, False),  # DS 50
        ]
    )
    shifted = report(
        [
            ("overtake", "overtaking", 1, 0.5, False, True),  # DS 30
            ("cut_in", "emergency_brake", 2, 0.5, False, True),  # DS 30
            ("cut_in", "emergency_brake", 1, 1.0, True, False),  # DS 100
        ]
    )
    reports = {("agent", DEFAULT_SUITE): base, ("agent", "dense"): shifted}
    table = robustness_table(reports, ["agent"], [DEFAULT_SUITE, "dense"])
    row = table.set_index(["suite", "metric", "scope"]).loc
    assert row[(DEFAULT_SUITE, "DS", "overall")]["gap_n"] == 0
    overall = row[("dense", "DS", "overall")]
    assert overall["value"] == pytest.approx((30 + 30 + 100) / 3)
    assert overall["gap_mean"] == pytest.approx(overall["value"] - 250 / 3)  # the DS difference
    assert overall["gap_std"] == pytest.approx(np.std([0.0, -70.0, -20.0], ddof=1))
    assert overall["gap_n"] == 3
    brake = row[("dense", "DS", "emergency_brake")]
    assert brake["gap_n"] == 2 and brake["gap_mean"] == pytest.approx(-35.0)
    assert row[("dense", "DS", "overtaking")]["gap_mean"] == pytest.approx(-20.0)
    sr = row[("dense", "SR", "overall")]
    assert sr["value"] == pytest.approx(1 / 3) and sr["gap_mean"] == pytest.approx(-1 / 3)
    # the expert check: below the threshold it fails, and the table warns
    from drivelab.commands.robustness import expert_column

    checks = expert_checks({("expert", k[1]): v for k, v in reports.items()}, ["dense"], 90.0)
    assert checks["dense"]["driving_score"] == pytest.approx(160 / 3) and not checks["dense"]["ok"]
    assert "WARNING" in expert_column(checks, 90.0)["dense"]
    assert (
        "WARNING"
        not in expert_column(expert_checks({("expert", "d"): base}, ["d"], 80.0), 80.0)["d"]
    )


# --------------------------------------------------------------------------- a real run


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """One smoke run (constant velocity and the expert, 1 episode of cut_in and overtake on
    the default suite and the three shifts)."""
    root = tmp_path_factory.mktemp("robust")
    proc = run_cli(
        [*SMOKE, f"paths.root_dir={root}", f"hydra.run.dir={root}/run"], cwd=root, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return root, proc


def test_smoke_run_writes_the_tables_with_paired_gaps(smoke_run):
    root, proc = smoke_run
    out = root / "run"
    result = read_json(out / "robustness.json")
    assert list(result["suites"]) == ["default", *SHIFTS]
    assert result["suites"]["dense"]["env_overrides"] == {
        "cut_in": {"left_vehicles": [2, 3]},
        "overtake": {"left_vehicles": [4, 6]},
    }
    rows = pd.DataFrame(result["rows"])
    assert set(rows["agent"]) == {"constant_velocity", "expert"}
    assert set(rows["scope"]) == {"overall", "emergency_brake", "overtaking"}
    for agent in ("constant_velocity", "expert"):
        default = read_json(out / agent / "default" / "eval.json")
        for suite in SHIFTS:
            shifted = read_json(out / agent / suite / "eval.json")
            assert sorted((e["scenario"], e["seed"]) for e in shifted["episodes"]) == [
                ("cut_in", SEED),
                ("overtake", SEED),
            ]
            r = rows[(rows.agent == agent) & (rows.suite == suite) & (rows.scope == "overall")]
            ds = r[r.metric == "DS"].iloc[0]
            assert ds["gap_n"] == 2
            want = shifted["overall"]["driving_score"] - default["overall"]["driving_score"]
            assert ds["gap_mean"] == pytest.approx(want)
        assert set(result["expert_check"]) == {"default", *SHIFTS}
    assert all(c["ok"] for c in result["expert_check"].values())  # still solvable
    csv = pd.read_csv(out / "robustness.csv")
    assert len(csv) == len(rows) and {"gap_ci_low", "gap_ci_high", "gap_std"} <= set(csv)
    md = (out / "robustness.md").read_text()
    assert "## constant_velocity" in md and "expert DS" in md and "Δ" in md
    assert (out / "robustness.png").read_bytes()[:4] == b"\x89PNG"
    assert "Traceback" not in proc.stderr


def test_a_second_run_skips_finished_evaluations_and_redoes_a_corrupt_one(smoke_run, run_here):
    root, _ = smoke_run
    out = root / "run"
    corrupt = out / "constant_velocity" / "dense" / "eval.json"
    gone = out / "expert" / "short_gaps" / "eval.json"
    first = read_json(corrupt)
    corrupt.write_text(corrupt.read_text()[:200])  # a partial file
    gone.unlink()
    kept = {p: p.stat().st_mtime_ns for p in out.glob("*/*/eval.json") if p not in (corrupt, gone)}
    assert len(kept) == 6
    for cached in (root / "data" / "references").glob("*.json"):  # the expert drives again
        cached.unlink()
    proc = run_here(
        [*SMOKE, f"paths.root_dir={root}", f"hydra.run.dir={root}/run"], cwd=root, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    logged = proc.stdout + proc.stderr
    assert logged.count(", skipped") == 6
    assert "constant_velocity on dense: " in logged and "unreadable (a partial" in logged
    assert "expert on short_gaps: not evaluated yet" in logged
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # not written again
    again = read_json(corrupt)
    for key in ("driving_score", "success_rate", "episodes"):  # driven again, the same
        assert again["overall"][key] == first["overall"][key]
    assert read_json(gone)["overall"]


def test_a_saved_evaluation_of_another_plan_is_not_reused(tmp_path):
    from dataclasses import replace

    from drivelab.commands.evaluate import EvalSettings
    from drivelab.commands.robustness import Suite, saved_report, suite_plan
    from drivelab.runs import write_json_atomic

    settings = replace(EvalSettings.from_config(_cfg("eval.scenarios=[cut_in]")), episodes=1)
    plan = suite_plan("constant_velocity", Suite("default", settings), None)
    eps = [{"scenario": "cut_in", "seed": SEED}]
    path = tmp_path / "eval.json"
    assert saved_report(path, plan, settings)[0] is None
    good = {"robustness_plan": plan, "episodes": eps, "overall": {}, "per_ability": {}}
    write_json_atomic(path, good)
    assert saved_report(path, plan, settings)[0] == good
    other = suite_plan("constant_velocity", Suite("default", replace(settings, first_seed=7)), None)
    report, why = saved_report(path, other, replace(settings, first_seed=7))
    assert report is None and "other settings" in why
    write_json_atomic(path, {**good, "episodes": eps[:0]})
    assert "episodes" in saved_report(path, plan, settings)[1]


# --------------------------------------------------------------------------- bad input


def test_bad_shift_lists_and_files_are_drivelab_errors(tmp_path):
    from drivelab.commands.evaluate import EvalSettings
    from drivelab.commands.robustness import build_suites, load_shift, resolve_shifts

    with pytest.raises(DrivelabError, match="at least one shift"):
        resolve_shifts([])
    with pytest.raises(DrivelabError, match="'denes' is not a shift.*dense, fast_npcs, short_gaps"):
        resolve_shifts(["dense", "denes"])
    with pytest.raises(DrivelabError, match="more than once"):
        resolve_shifts(["dense", "dense"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("env_overrides:\n  cut_inn:\n    cut_gap: [1.0, 2.0]\n")
    with pytest.raises(DrivelabError, match="'cut_inn' is not a scenario.*Did you mean: cut_in"):
        load_shift(str(bad))
    bad.write_text("env_overrides:\n  cut_in:\n    cut_gap: 3\n")  # a number for a range
    with pytest.raises(DrivelabError, match="give a list of 2"):
        load_shift(str(bad))
    bad.write_text("description: nothing\n")
    with pytest.raises(DrivelabError, match="changes nothing"):
        load_shift(str(bad))
    bad.write_text("env_overides:\n  cut_in: {cut_gap: [1.0, 2.0]}\n")
    with pytest.raises(DrivelabError, match="has keys"):
        load_shift(str(bad))
    # a value the scenario cannot start with: refused by the probe, before any episode
    bad.write_text("env_overrides:\n  intersection:\n    turn: sideways\n")
    settings = EvalSettings.from_config(_cfg("eval.scenarios=[intersection]"))
    with pytest.raises(DrivelabError, match="intersection does not start with"):
        build_suites(settings, [load_shift(str(bad))])
    # a shift that changes none of the scenarios evaluated: its suite would be the default
    only_roundabout = EvalSettings.from_config(_cfg("eval.scenarios=[roundabout]"))
    with pytest.raises(DrivelabError, match="changes none of the scenarios"):
        build_suites(only_roundabout, [load_shift("fast_npcs")])


def test_a_missing_or_invalid_checkpoint_is_a_drivelab_error(tmp_path):
    from drivelab.commands.evaluate import command_settings

    with pytest.raises(DrivelabError, match="needs ckpt=PATH"):
        command_settings(_cfg("agent=checkpoint"))
    with pytest.raises(DrivelabError, match="does not exist"):
        command_settings(_cfg("agent=checkpoint", f"ckpt={tmp_path}/none.ckpt"))
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(DrivelabError, match="cannot be read safely"):
        command_settings(_cfg("agent=checkpoint", f"ckpt={junk}"))


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["shifts=[dense,denes]"], "'denes' is not a shift"),
        (["shifts=[]"], "needs at least one shift"),
        (["SHIFT_FILE"], "scenario cut_in has no config key 'cut_gapp'"),
        (["agent=checkpoint", "ckpt=NONE"], "does not exist"),
    ],
)
def test_the_command_exits_2_before_any_episode(tmp_path, args, expected, run_here):
    shift = tmp_path / "typo.yaml"
    shift.write_text("env_overrides:\n  cut_in:\n    cut_gapp: [1.0, 2.0]\n")
    args = [
        f"shifts=[dense,{shift}]" if a == "SHIFT_FILE" else a.replace("NONE", str(tmp_path / "x"))
        for a in args
    ]
    proc = run_here(
        [*SMOKE, *args, f"paths.root_dir={tmp_path}", f"hydra.run.dir={tmp_path}/run"],
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert expected in proc.stderr and "Traceback" not in proc.stderr
    if "shift" in expected:
        assert "Available shifts" in proc.stderr or "Valid keys of cut_in" in proc.stderr
    assert not list((tmp_path / "run").glob("*/*/eval.json"))  # nothing driven
