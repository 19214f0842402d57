"""Think2Drive at equal experience (sweeps/think2drive_steps.yaml, ``make dreamer-steps``):
the Dreamer and model-free SAC trained for the same env-step budgets with the wall clock off,
evaluated as Tab. 1's jobs are, the report's tables and the DS-against-steps figure."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from drivelab.config import CONF_DIR, SWEEPS_DIR, compose

EXPERIMENTS = ("think2drive/dreamer", "think2drive/sac")
FRACTIONS = ("0.25", "0.5", "1.0")
#: the largest budget of each scale (sweeps/budget/think2drive_steps/<scale>.yaml)
STEPS_MAX = {"smoke": 240, "small": 20000, "paper": 500000}


def _study(name: str, *overrides: str):
    return compose(
        [f"hydra.searchpath=[file://{CONF_DIR}]", *overrides],
        config_name=name,
        config_dir=SWEEPS_DIR,
        return_hydra_config=True,
    )


def _plain(node) -> dict:
    return OmegaConf.to_container(node, resolve=True)


@pytest.mark.parametrize("scale", list(STEPS_MAX))
def test_the_grid_resolves_per_scale_with_the_wall_clock_off(scale):
    """Every (experiment, fraction) of the sweep at every scale: env steps = the scale's
    largest budget x the fraction, the same for both algorithms; no wall-clock budget; and
    everything else (model, env, evaluation) as Tab. 1's study (sweeps/think2drive.yaml)."""
    params = _plain(_study("think2drive_steps", f"scale={scale}").hydra.sweeper.params)
    assert params["experiment"].split(",") == list(EXPERIMENTS)
    assert params["steps_fraction"].split(",") == list(FRACTIONS)
    assert params["seed"].split(",") == ["0", "1", "2"]
    grid = {}
    for exp in EXPERIMENTS:
        tab1 = _study("think2drive", f"scale={scale}", f"experiment={exp}")
        assert tab1.rl.time_budget_s == (1800 if scale == "small" else None)  # Tab. 1's
        for f in FRACTIONS:
            point = (f"scale={scale}", f"experiment={exp}", f"steps_fraction={f}")
            cfg = _study("think2drive_steps", *point)
            assert cfg.rl.time_budget_s is None  # off: env steps alone end the run
            grid[exp, f] = cfg.rl.env_steps
            assert cfg.rl.env_steps == round(STEPS_MAX[scale] * float(f))
            # the jobs pair with each other (and with Tab. 1's) on the same episodes
            assert _plain(cfg.eval) == _plain(tab1.eval)
            assert _plain(cfg.env) == _plain(tab1.env) and _plain(cfg.model) == _plain(tab1.model)
            same = ("env_steps", "time_budget_s")
            assert {k: v for k, v in _plain(cfg.rl).items() if k not in same} == {
                k: v for k, v in _plain(tab1.rl).items() if k not in same
            }
            assert cfg.task_name == "think2drive_steps"
    for f in FRACTIONS:
        assert grid[EXPERIMENTS[0], f] == grid[EXPERIMENTS[1], f]
    steps = [grid[EXPERIMENTS[0], f] for f in FRACTIONS]
    assert steps == sorted(set(steps)) and all(s % 2 == 0 for s in steps)  # 2 envs a step
    if scale == "small":
        assert steps == [5000, 10000, 20000]


def test_the_report_rows_select_the_swept_points():
    """Each table row and contrast selects one experiment at one swept fraction (as the
    jobs record it), every point has its Dreamer − SAC contrast, and each per-algorithm
    table's reference is its largest budget."""
    from drivelab.config import read_yaml

    spec = OmegaConf.to_container(read_yaml(SWEEPS_DIR / "think2drive_steps.yaml", "Study").report)
    tables = spec["tables"]
    assert set(tables) == {"dreamer_steps", "sac_steps", "steps"}
    for name, exp in (("dreamer_steps", EXPERIMENTS[0]), ("sac_steps", EXPERIMENTS[1])):
        rows = [r["select"] for r in tables[name]["rows"]]
        assert rows == [{"experiment": exp, "steps_fraction": float(f)} for f in FRACTIONS]
        assert tables[name]["reference"]["select"] == rows[-1]
    pairs = [(c["a"]["select"], c["b"]["select"]) for c in tables["steps"]["contrasts"]]
    assert pairs == [
        (
            {"experiment": EXPERIMENTS[0], "steps_fraction": float(f)},
            {"experiment": EXPERIMENTS[1], "steps_fraction": float(f)},
        )
        for f in FRACTIONS
    ]
    # the rows select the override's text: the fractions as the sweeper writes them
    assert {str(r["select"]["steps_fraction"]) for r in tables["steps"]["rows"]} == set(FRACTIONS)


def test_steps_figure_draws_one_line_per_algorithm_from_the_table(tmp_path):
    import pandas as pd

    from drivelab.errors import DataError
    from drivelab_dreamer.figures import figure_steps, steps_curves

    table = tmp_path / "steps.csv"
    rows = [
        ("SAC", 0.5, 120.0, 60.0, 50.0, 70.0),
        ("Dreamer", 1.0, 240.0, 55.0, 40.0, 70.0),
        ("Dreamer", 0.5, 120.0, 45.0, float("nan"), float("nan")),
        ("SAC", 1.0, 240.0, 80.0, 75.0, 85.0),
        ("SAC", 0.25, float("nan"), float("nan"), float("nan"), float("nan")),  # not run
    ]
    cols = ["algorithm", "fraction", "env_steps_mean", "ds_mean", "ds_ci_low", "ds_ci_high"]
    pd.DataFrame(rows, columns=cols).to_csv(table, index=False)
    df = steps_curves(table)
    assert df["algorithm"].tolist() == ["Dreamer", "Dreamer", "SAC", "SAC"]
    assert df["env_steps_mean"].tolist() == [120.0, 240.0, 120.0, 240.0]
    out = figure_steps(table, tmp_path / "fig" / "steps.png")
    assert out.is_file() and out.stat().st_size > 1000
    pd.DataFrame(rows, columns=cols).drop(columns="ds_ci_low").to_csv(table, index=False)
    with pytest.raises(DataError, match="ds_ci_low"):
        steps_curves(table)


@pytest.mark.slow  # 8 study jobs at smoke (2 algorithms x 2 budgets x 2 seeds), the report: ~2 min
def test_study_pairs_dreamer_with_sac_at_equal_env_steps(tmp_path):
    import json

    import pandas as pd

    from drivelab.testing import REPO, read_json, run_cli, run_report

    sweep = REPO / "sweeps" / "think2drive_steps.yaml"
    proc = run_cli(
        [
            "-m", "drivelab.rl", "--config-dir", str(REPO / "sweeps"), "--config-name",
            "think2drive_steps", "scale=smoke", "steps_fraction=0.5,1.0", "seed=0,1",
            "logger=csv", "hydra.launcher.n_jobs=1", "workers=1", "eval.gifs_per_scenario=0",
        ],
        cwd=tmp_path, timeout=900, env={"DRIVELAB_ROOT": str(tmp_path)},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = tmp_path / "outputs" / "sweeps" / "think2drive_steps-smoke"
    for exp in EXPERIMENTS:
        for steps in (120, 240):
            for seed in (0, 1):
                job = runs / exp / f"steps_{steps}" / f"seed_{seed}"
                result = read_json(job / "result.json")
                assert result["experiment"] == exp and result["seed"] == seed
                assert result["train"]["env_steps"] == steps  # the budget, not the clock, ended it
                assert result["overrides"]["steps_fraction"] == ("0.5" if steps == 120 else "1.0")
    rep = run_report(sweep, runs, tmp_path)
    assert rep.returncode == 0, rep.stderr[-3000:]
    out = tmp_path / "results" / "think2drive"

    both = pd.read_csv(out / "steps.csv")
    assert list(zip(both["algorithm"], both["fraction"], strict=True)) == [
        (a, f) for f in (0.25, 0.5, 1.0) for a in ("Dreamer", "SAC")
    ]
    ran = both[both["fraction"] > 0.25]
    assert ran["n_seeds"].tolist() == [2, 2, 2, 2]
    assert both[both["fraction"] == 0.25]["n_seeds"].tolist() == [0, 0]  # not run here
    assert ran["env_steps_mean"].tolist() == [120, 120, 240, 240]  # equal at each point
    assert (ran["env_steps_std"] == 0).all()
    per_scenario = {f"{s}_mean" for s in ("main_road_merge", "overtake", "hard_brake", "cut_in")}
    assert per_scenario | {"speed_limit_mean", "ds_mean", "sr_mean", "ds_ci_low"} <= set(both)

    pairs = pd.read_csv(out / "steps_contrasts.csv").set_index("contrast")
    assert len(pairs) == 3
    half, whole = pairs.iloc[1], pairs.iloc[2]
    for row in (half, whole):
        assert row["n_seeds_a"] == row["n_seeds_b"] == 2
        # 2 seeds x the same 5 episodes (one per scenario): every pair is one episode of both
        assert row["ds_diff_n_pairs"] == 10 and row["ds_diff_n_seeds"] == 2
        assert row["env_steps_diff_mean"] == 0  # the same experience, by construction
        assert row["ds_diff_verdict"] == "undecided"  # 2 seeds < 5
        assert row["ds_diff_ci_low"] <= row["ds_diff_mean"] <= row["ds_diff_ci_high"]
    assert pd.isna(pairs.iloc[0]["ds_diff_mean"])  # a quarter of the budget: no jobs

    jobs = json.loads((out / "steps_jobs.json").read_text())["jobs"]
    assert len(jobs) == 8
    episodes = {tuple(sorted((e["scenario"], e["seed"]) for e in j["episodes"])) for j in jobs}
    assert len(episodes) == 1 and len(next(iter(episodes))) == 5  # every job drove the same 5

    for name, algorithm in (("dreamer_steps", "Dreamer"), ("sac_steps", "SAC")):
        curve = pd.read_csv(out / f"{name}.csv")
        assert curve["algorithm"].tolist() == [algorithm] * 3
        assert curve["env_steps_mean"].tolist()[1:] == [120, 240]
        largest = curve[curve["fraction"] == 1.0].iloc[0]
        assert pd.isna(largest["ds_diff_mean"])  # the reference row
        assert curve[curve["fraction"] == 0.5].iloc[0]["ds_diff_n_pairs"] == 10

    fig = run_cli(
        ["-m", "drivelab_dreamer.figures", "steps", "--table", str(out / "steps.csv"),
         "--out", str(out / "steps.png")],
        cwd=tmp_path,
    )  # fmt: skip
    assert fig.returncode == 0, fig.stderr[-3000:]
    assert (out / "steps.png").stat().st_size > 1000
