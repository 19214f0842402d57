"""The study report step: reads result.json files only, mean/std over seeds, skips failures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from drivelab.commands.report import report
from drivelab.errors import DrivelabError

ROOT = Path(__file__).resolve().parents[1]


def _job(
    runs: Path,
    name: str,
    experiment: str,
    seed: int,
    ds: float,
    sr: float,
    ma: float,
    overrides: dict | None = None,
    spec: dict | None = None,
    episodes: list[float] | None = None,
    n_episodes: int | None = None,
) -> None:
    """A finished job's result.json; ``episodes``: per-episode DS (scenario, eval seed from
    the index), the first ``round(sr * n)`` of them successes."""
    job = runs / name
    job.mkdir(parents=True)
    (job / "status.json").write_text(json.dumps({"status": "succeeded"}))
    n = len(episodes) if episodes is not None else n_episodes
    per_ability = {
        a: {"success_rate": sr, "episodes": n}
        for a in ("merging", "overtaking", "emergency_brake", "give_way", "traffic_sign")
    }
    result = {
        "experiment": experiment,
        "seed": seed,
        "overrides": {"experiment": experiment, "seed": str(seed), **(overrides or {})},
        "overall": {"driving_score": ds, "success_rate": sr, "multi_ability": ma, "episodes": n},
        "per_ability": per_ability,
        "specialization": spec,
    }
    if episodes is not None:
        wins = round(sr * len(episodes))
        result["episodes"] = [
            {
                "scenario": ("cut_in", "intersection")[i % 2],
                "seed": 100000 + i // 2,
                "driving_score": float(d),
                "success": i < wins,
                "route_completion": 1.0,
                "crashed": False,
            }
            for i, d in enumerate(episodes)
        ]
    (job / "result.json").write_text(json.dumps(result))


def test_table4_rows_in_paper_order_mean_std_and_failed_jobs_noted(tmp_path, capsys):
    runs = tmp_path / "outputs/sweeps/tex_table4-smoke"
    _job(
        runs,
        "a",
        "tex_table4/ktp_emoe",
        0,
        60.0,
        0.5,
        0.4,
        spec={"routing_entropy": 0.4, "temporal_persistence": 5.0, "utilization_entropy": 0.6},
    )
    _job(
        runs,
        "b",
        "tex_table4/ktp_emoe",
        1,
        70.0,
        0.7,
        0.6,
        spec={"routing_entropy": 0.6, "temporal_persistence": 3.0, "utilization_entropy": 0.8},
    )
    _job(runs, "c", "tex_table4/none_single", 0, 20.0, 0.1, 0.1)
    failed = runs / "d"
    failed.mkdir()
    (failed / "status.json").write_text(json.dumps({"status": "failed", "error": "boom"}))
    ref = runs / "references" / "constant_velocity"
    ref.mkdir(parents=True)
    (ref / "eval.json").write_text(
        json.dumps(
            {
                "overall": {
                    "driving_score": 37.0,
                    "success_rate": 0.11,
                    "multi_ability": 0.1,
                    "crash_rate": 0.59,
                    "episodes": 27,
                }
            }
        )
    )
    written = report(ROOT / "sweeps/tex_table4.yaml", "smoke", root=tmp_path)
    df = pd.read_csv(written["table4"])
    assert list(df.columns[:9]) == [
        "ktp",
        "emoe",
        "ds_mean",
        "ds_std",
        "sr_mean",
        "sr_std",
        "ma_mean",
        "ma_std",
        "n_seeds",
    ]
    assert len(df) == 7 and df.iloc[0]["ktp"] == "✗" and df.iloc[-1]["emoe"] == "✓"
    last = df.iloc[-1]
    assert last["ds_mean"] == pytest.approx(65.0)
    assert last["ds_std"] == pytest.approx(np.std([60, 70], ddof=1), abs=1e-3)
    assert last["sr_mean"] == pytest.approx(60.0)  # percent, like the paper
    assert last["n_seeds"] == 2 and last["paper_ds"] == pytest.approx(68.22)
    assert df.iloc[0]["n_seeds"] == 1 and np.isnan(df.iloc[0]["ds_std"])
    assert df.iloc[1]["n_seeds"] == 0  # a row with no finished job stays, empty
    md = written["table4"].with_suffix(".md").read_text()
    assert "boom" in md and "constant_velocity | 37.00" in md
    assert "boom" in capsys.readouterr().err
    t3 = pd.read_csv(written["table3"])
    assert t3.iloc[1]["temporal_persistence_mean"] == pytest.approx(4.0)
    assert t3.iloc[1]["paper_routing_entropy"] == pytest.approx(0.49)
    # re-runnable: the same inputs give the same files
    again = report(ROOT / "sweeps/tex_table4.yaml", "smoke", root=tmp_path)
    assert pd.read_csv(again["table4"]).equals(df)


def test_k2k3_curves_share_the_baseline_point(tmp_path):
    runs = tmp_path / "outputs/sweeps/tex_k2k3-smoke"
    for k2, ds in ((1, 50.0), (3, 60.0), (5, 55.0)):
        _job(runs, f"k2_{k2}", "tex_drive", 0, ds, 0.5, 0.5, {"model.temporal.k2": str(k2)})
    for k3, ds in ((1, 58.0), (4, 40.0)):
        _job(runs, f"k3_{k3}", "tex_drive", 0, ds, 0.5, 0.5, {"model.planner.top_k": str(k3)})
    written = report(ROOT / "sweeps/tex_k2k3.yaml", "smoke", root=tmp_path)
    k2 = pd.read_csv(written["k2"])
    k3 = pd.read_csv(written["k3"])
    assert k2["k2"].tolist() == [1, 3, 5] and k2["ds_mean"].tolist() == [50.0, 60.0, 55.0]
    assert k3["k3"].tolist() == [1, 2, 4] and k3["ds_mean"].tolist() == [58.0, 60.0, 40.0]
    assert written["figure"].is_file() and written["figure"].stat().st_size > 1000


def test_report_errors_say_what_to_do(tmp_path):
    with pytest.raises(DrivelabError, match="run the study first"):
        report(ROOT / "sweeps/tex_table4.yaml", "smoke", root=tmp_path)
    with pytest.raises(DrivelabError, match="no `report:` section"):
        report(ROOT / "sweeps/example.yaml", "smoke", root=tmp_path)


def test_result_hash_follows_evaluation_settings_but_not_bookkeeping():
    """A finished sweep job is skipped only if training AND evaluation settings are the same."""
    from drivelab.commands.pipeline import result_hash
    from drivelab.config import compose

    def h(*overrides: str) -> str:
        return result_hash(
            compose(
                [
                    "scale=smoke",
                    "paths.root_dir=/nonexistent",
                    "paths.output_dir=/nonexistent/run",
                    *overrides,
                ]
            )
        )

    base = h()
    assert h("workers=1", "torch_threads=1") == base
    assert h("eval.episodes_per_scenario=7") != base
    assert h("controller.lat_kp=2.0") != base
    assert h("seed=3") != base


NEW_TABLE4_COLUMNS = [
    "ds_ci_low",
    "ds_ci_high",
    "sr_ci_low",
    "sr_ci_high",
    "ma_ci_low",
    "ma_ci_high",
    "sr_wilson_low",
    "sr_wilson_high",
    "n_episodes",
    "ds_diff_mean",
    "ds_diff_ci_low",
    "ds_diff_ci_high",
    "ds_diff_seed_ci_low",
    "ds_diff_seed_ci_high",
    "ds_diff_n_pairs",
    "ds_diff_n_seeds",
    "ds_diff_significant",
    "ds_diff_seed_p",
    "ds_diff_verdict",
]
T975_2 = 4.302653  # Student t, 0.975 quantile, df = 2 (= 0.95 / sqrt(2 * 0.975 * 0.025))
ALT = np.array([1.0, -1.0] * 5)  # zero-mean episode pattern over 10 episodes


def test_table4_confidence_intervals_and_paired_differences(tmp_path):
    runs = tmp_path / "outputs/sweeps/tex_table4-smoke"
    full = {k: 60.0 + 5 * k + 2 * ALT for k in range(3)}  # per-seed mean DS 60, 65, 70
    for k, eps in full.items():
        _job(
            runs,
            f"full{k}",
            "tex_table4/ktp_emoe",
            k,
            float(eps.mean()),
            0.5,
            0.4,
            episodes=list(eps),
        )
    for k, off in enumerate([-1.0, 0.0, 1.0]):  # full - TP + MoE: 10 + off per seed
        eps = full[k] - (10 + off + ALT)
        eps = eps[:8] if k == 2 else eps  # one evaluation episode pair missing on seed 2
        _job(
            runs,
            f"tpmoe{k}",
            "tex_table4/tp_moe",
            k,
            float(eps.mean()),
            0.5,
            0.4,
            episodes=list(eps),
        )
    for k, off in enumerate([-0.5, 0.5]):  # no history + single: no difference
        eps = full[k] - (off + 5 * ALT)
        _job(
            runs,
            f"single{k}",
            "tex_table4/none_single",
            k,
            float(eps.mean()),
            0.3,
            0.3,
            episodes=list(eps),
        )
    _job(
        runs,
        "ktps0",
        "tex_table4/ktp_single",
        0,
        57.0,
        0.4,
        0.4,
        episodes=list(full[0] - (3 + 4 * ALT)),
    )
    _job(
        runs,
        "tps5",
        "tex_table4/tp_single",
        5,
        50.0,
        0.4,
        0.4,  # no training seed shared
        episodes=list(full[0] - 5),
    )
    written = report(ROOT / "sweeps/tex_table4.yaml", "smoke", root=tmp_path)
    df = pd.read_csv(written["table4"])
    old = [
        "ktp",
        "emoe",
        "ds_mean",
        "ds_std",
        "sr_mean",
        "sr_std",
        "ma_mean",
        "ma_std",
        "n_seeds",
        "paper_ds",
        "paper_sr",
        "paper_ma",
    ]
    assert list(df.columns) == old + NEW_TABLE4_COLUMNS
    by = {
        e: df.iloc[i]
        for i, e in enumerate(
            [
                "none_single",
                "none_moe",
                "none_emoe",
                "tp_single",
                "ktp_single",
                "tp_moe",
                "ktp_emoe",
            ]
        )
    }
    ref = by["ktp_emoe"]
    half = T975_2 * 5.0 / np.sqrt(3)  # DS 60, 65, 70: std 5
    assert (ref["ds_mean"], ref["ds_std"]) == pytest.approx((65.0, 5.0))
    assert (ref["ds_ci_low"], ref["ds_ci_high"]) == pytest.approx((65 - half, 65 + half), abs=1e-3)
    assert (ref["sr_ci_low"], ref["sr_ci_high"]) == (50.0, 50.0)  # same SR on every seed
    # 15 of 30 pooled episodes: Wilson [0.3315, 0.6685]
    assert (ref["sr_wilson_low"], ref["sr_wilson_high"]) == pytest.approx((33.15, 66.85), abs=0.01)
    assert ref["n_episodes"] == 30
    assert ref[NEW_TABLE4_COLUMNS[9:]].isna().all()  # the reference row: blank
    tp = by["tp_moe"]
    assert tp["ds_diff_mean"] == pytest.approx(10.0)
    assert tp["ds_diff_ci_low"] < 10.0 < tp["ds_diff_ci_high"] and tp["ds_diff_ci_low"] > 0
    # a clear difference, but 3 seeds < MIN_SEEDS: undecided (the bootstrap excludes 0)
    assert bool(tp["ds_diff_significant"]) is False and tp["ds_diff_verdict"] == "undecided"
    t = 10.0 / (1.0 / np.sqrt(3))  # df = 2: two-sided p = 1 - t / sqrt(2 + t^2)
    assert tp["ds_diff_seed_p"] == pytest.approx(1 - t / np.sqrt(2 + t * t), abs=1e-4)
    assert tp["ds_diff_n_pairs"] == 28 and tp["ds_diff_n_seeds"] == 3
    seed_half = T975_2 * 1.0 / np.sqrt(3)  # per-seed mean differences 9, 10, 11
    assert (tp["ds_diff_seed_ci_low"], tp["ds_diff_seed_ci_high"]) == pytest.approx(
        (10 - seed_half, 10 + seed_half), abs=1e-3
    )
    assert (tp["sr_wilson_low"], tp["sr_wilson_high"]) == pytest.approx(
        (32.63, 67.37), abs=0.01
    )  # 14/28
    single = by["none_single"]
    assert single["ds_diff_mean"] == pytest.approx(0.0, abs=1e-9)
    assert single["ds_diff_ci_low"] < 0 < single["ds_diff_ci_high"]
    assert bool(single["ds_diff_significant"]) is False and single["ds_diff_n_pairs"] == 20
    one = by["ktp_single"]  # one seed: no t interval, the bootstrap over episodes only
    assert one["n_seeds"] == 1 and np.isnan(one["ds_ci_low"]) and np.isnan(one["ds_ci_high"])
    assert np.isnan(one["ds_diff_seed_ci_low"]) and one["ds_diff_n_pairs"] == 10
    assert one["ds_diff_mean"] == pytest.approx(3.0)
    assert by["tp_single"]["ds_diff_n_pairs"] == 0 and np.isnan(by["tp_single"]["ds_diff_mean"])
    assert by["none_moe"]["n_seeds"] == 0 and np.isnan(by["none_moe"]["ds_ci_low"])
    md = written["table4"].with_suffix(".md").read_text()
    assert f"| 65.0 ± 5.0 [{65 - half:.1f}, {65 + half:.1f}] |" in md
    assert "| [33.2, 66.8] |" in md  # SR's Wilson interval beside it
    lines = md.splitlines()
    assert "- No difference is decided." in lines  # 3 seeds at most: nothing is decided
    undecided = next(ln for ln in lines if ln.startswith("- Undecided"))
    assert "KTP + E-MoE vs TP + MoE (+10.0 DS, seed t [" in undecided
    assert "p = 0.003; bootstrap [" in undecided and "undecided (3 seeds < 5)" in undecided
    assert "KTP + E-MoE vs KTP + single (+3.0 DS, seed t – (one seed)" in undecided
    assert "undecided (1 seed < 5)" in undecided
    assert "KTP + E-MoE vs no history + single (+0.0 DS, seed t [" in undecided
    assert "| undecided |" in md and "at least 5 paired" in md
    unpaired = next(ln for ln in lines if ln.startswith("- Not compared"))
    assert "TP + single" in unpaired and "no history + MoE" in unpaired
    t2 = pd.read_csv(written["table2"])  # per ability: t interval and pooled Wilson
    assert {"merging_ci_low", "merging_wilson_high", "mean_ci_low"} <= set(t2.columns)
    assert t2.iloc[1]["merging_wilson_low"] == pytest.approx(33.15, abs=0.01)
    again = report(ROOT / "sweeps/tex_table4.yaml", "smoke", root=tmp_path)
    assert pd.read_csv(again["table4"]).equals(df)  # the bootstrap is seeded
    assert again["table4"].with_suffix(".md").read_text() == md


def test_k2k3_curves_pair_against_the_full_models_point(tmp_path):
    runs = tmp_path / "outputs/sweeps/tex_k2k3-smoke"
    for k2, ds in ((1, 50.0), (3, 60.0), (5, 59.0)):
        _job(
            runs,
            f"k2_{k2}",
            "tex_drive",
            0,
            ds,
            0.5,
            0.5,
            {"model.temporal.k2": str(k2)},
            episodes=list(ds + (5.0 if k2 == 5 else 1.0) * ALT),
        )
    for k3, ds in ((1, 58.0), (4, 40.0)):
        _job(
            runs,
            f"k3_{k3}",
            "tex_drive",
            0,
            ds,
            0.5,
            0.5,
            {"model.planner.top_k": str(k3)},
            episodes=list(ds + 0 * ALT),
        )
    written = report(ROOT / "sweeps/tex_k2k3.yaml", "smoke", root=tmp_path)
    k2 = pd.read_csv(written["k2"]).set_index("k2")
    k3 = pd.read_csv(written["k3"]).set_index("k3")
    assert np.isnan(k2.loc[3, "ds_diff_mean"]) and np.isnan(k3.loc[2, "ds_diff_mean"])
    assert k2.loc[1, "ds_diff_mean"] == pytest.approx(10.0)
    assert bool(k2.loc[1, "ds_diff_significant"]) is False  # one seed: undecided
    assert k2.loc[1, "ds_diff_verdict"] == "undecided" and np.isnan(k2.loc[1, "ds_diff_seed_p"])
    assert k3.loc[4, "ds_diff_mean"] == pytest.approx(20.0)
    assert k3.loc[1, "ds_diff_n_pairs"] == 10 and k3.loc[1, "ds_diff_n_seeds"] == 1
    assert k2[["ds_ci_low", "ds_diff_seed_ci_low"]].isna().all().all()  # one seed each
    md = written["k2"].with_suffix(".md").read_text()
    assert "- No difference is decided." in md
    assert "k2 = 3 vs k2 = 1 (+10.0 DS, seed t – (one seed), p –; bootstrap [" in md
    assert "undecided (1 seed < 5)" in md and "k2 = 3 vs k2 = 5 (+1.0 DS, seed t" in md


def test_episode_records_score_like_aggregate_and_old_jobs_use_eval_json(tmp_path):
    from drivelab.commands.report import episode_records
    from drivelab.eval.metrics import aggregate, episode_driving_score

    def summary(i: int, **kw) -> dict:
        return {
            "scenario": "cut_in",
            "ability": "emergency_brake",
            "seed": 100000 + i,
            "route_completion": 1.0,
            "success": True,
            "crashed": False,
            "hit_static": False,
            "off_road_steps": 0,
            "red_light": 0,
            "speeding_steps": 0,
            "timed_out": False,
            "steps": 100,
            "reward": 1.0,
            "wall_time": 0.1,
            **kw,
        }

    summaries = [
        summary(0),
        summary(1, route_completion=0.5, success=False, crashed=True),
        summary(2, success=False, timed_out=True, route_completion=0.8),
        summary(3, off_road_steps=25, red_light=1),
    ]
    records = episode_records(summaries)
    assert [r["driving_score"] for r in records] == pytest.approx(
        [episode_driving_score(s) for s in summaries], abs=1e-4
    )
    assert records[1]["driving_score"] == pytest.approx(100 * 0.5 * 0.6)
    agg = aggregate(summaries)["overall"]
    assert np.mean([r["driving_score"] for r in records]) == pytest.approx(
        agg["driving_score"], abs=1e-4
    )
    assert np.mean([r["crashed"] for r in records]) == agg["crash_rate"]
    assert np.mean([r["success"] for r in records]) == agg["success_rate"]
    assert records[0] == {
        "scenario": "cut_in",
        "seed": 100000,
        "driving_score": 100.0,
        "success": True,
        "route_completion": 1.0,
        "crashed": False,
    }
    # a job from before result.json carried `episodes`: its eval.json's summaries pair it
    runs = tmp_path / "outputs/sweeps/tex_table4-smoke"
    _job(runs, "old", "tex_table4/ktp_emoe", 0, agg["driving_score"], 0.5, 0.4, n_episodes=4)
    (runs / "old" / "eval.json").write_text(json.dumps({"episodes": summaries}))
    _job(runs, "new", "tex_table4/tp_moe", 0, 40.0, 0.5, 0.4)
    result = json.loads((runs / "new" / "result.json").read_text())
    result["episodes"] = [{**r, "driving_score": r["driving_score"] - 7.0} for r in records]
    (runs / "new" / "result.json").write_text(json.dumps(result))
    df = pd.read_csv(report(ROOT / "sweeps/tex_table4.yaml", "smoke", root=tmp_path)["table4"])
    assert df.iloc[5]["ds_diff_n_pairs"] == 4
    assert df.iloc[5]["ds_diff_mean"] == pytest.approx(7.0)


def test_table4_contrasts_pair_one_component_against_another(tmp_path):
    runs = tmp_path / "outputs/sweeps/tex_table4-smoke"
    base = {k: 50.0 + 3 * k + 2 * ALT for k in range(5)}  # MIN_SEEDS seeds
    for k, eps in base.items():  # KTP - TP (single decoder): 4 + 0.5 ALT on every seed
        _job(
            runs,
            f"tp{k}",
            "tex_table4/tp_single",
            k,
            float(eps.mean()),
            0.4,
            0.4,
            episodes=list(eps),
        )
        ktp = eps + 4 + 0.5 * ALT
        _job(
            runs,
            f"ktp{k}",
            "tex_table4/ktp_single",
            k,
            float(ktp.mean()),
            0.4,
            0.4,
            episodes=list(ktp),
        )
        moe = eps + 3 * ALT  # MoE - single (TP): mean 0, not significant
        _job(
            runs, f"moe{k}", "tex_table4/tp_moe", k, float(moe.mean()), 0.4, 0.4, episodes=list(moe)
        )
    written = report(ROOT / "sweeps/tex_table4.yaml", "smoke", root=tmp_path)
    df = pd.read_csv(written["table4_contrasts"]).set_index("contrast")
    ktp_tp = df.loc["KTP − TP (single decoder)"]
    assert ktp_tp["ds_diff_mean"] == pytest.approx(4.0)
    assert 0 < ktp_tp["ds_diff_ci_low"] < 4.0 < ktp_tp["ds_diff_ci_high"]
    assert bool(ktp_tp["ds_diff_significant"]) is True and ktp_tp["ds_diff_n_pairs"] == 50
    assert ktp_tp["ds_diff_verdict"] == "a > b" and ktp_tp["ds_diff_seed_p"] == 0.0
    moe = df.loc["MoE − single (TP)"]
    assert moe["ds_diff_mean"] == pytest.approx(0.0, abs=1e-9)
    assert bool(moe["ds_diff_significant"]) is False and moe["ds_diff_verdict"] == "undecided"
    assert np.isnan(df.loc["TP − no history (single decoder)"]["ds_diff_mean"])  # no jobs
    lines = written["table4"].with_suffix(".md").read_text().splitlines()
    line = next(ln for ln in lines if ln.startswith("- KTP − TP (single decoder): "))
    assert line.startswith("- KTP − TP (single decoder): +4.0 DS, seed t [4.0, 4.0], p < 0.001;")
    assert line.endswith("] * (50 pairs, 5 seeds) → a > b")
    line = next(ln for ln in lines if ln.startswith("- MoE − single (TP): "))
    assert line.endswith("(50 pairs, 5 seeds) → undecided (the seed t CI includes 0)")
    assert any(ln.startswith("- TP − no history (single decoder): not compared") for ln in lines)


def test_a_contrast_without_both_sides_is_an_error(tmp_path):
    from drivelab.commands.report import contrasts

    with pytest.raises(DrivelabError, match="needs `a` and `b`"):
        contrasts([], {"contrasts": [{"a": {"experiment": "x"}}]})


def test_open_loop_contrasts_pair_each_metric_by_training_seed(tmp_path):
    # oxav Table 4 (closed_loop: false): per-seed differences of FDE and TR, t interval
    runs = tmp_path / "outputs/sweeps/oxav_table4-smoke"
    for post, fde_shift, tr_noise in (
        ("none", 0.0, (0.0,) * 5),
        ("synth", 0.5, (0.01, -0.01, 0.0, 0.01, -0.01)),
        ("plan", 0.0, (0.3, -0.3, 0.0, 0.3, -0.3)),
    ):
        for seed in range(5):  # MIN_SEEDS post-training seeds
            job = runs / post / f"seed_{seed}"
            job.mkdir(parents=True)
            (job / "status.json").write_text(json.dumps({"status": "succeeded"}))
            fde = 2.0 + 0.4 * seed + fde_shift  # seeds differ a lot, the pairing removes it
            tr = 7.5 + 0.3 * seed + tr_noise[seed]
            (job / "result.json").write_text(
                json.dumps(
                    {
                        "seed": seed,
                        "overrides": {"oxav.post": post, "seed": str(seed)},
                        "openloop": {
                            "overall": {"fde": fde},
                            "trust_region": {"overall": {"score": tr}},
                        },
                    }
                )
            )
    written = report(ROOT / "sweeps/oxav_table4.yaml", "smoke", root=tmp_path)
    df = pd.read_csv(written["table4_contrasts"]).set_index("contrast")
    synth = df.loc["synth − none"]
    assert synth["fde_diff_mean"] == pytest.approx(0.5) and synth["fde_diff_n_seeds"] == 5
    assert synth["fde_diff_ci_low"] == pytest.approx(0.5)  # the same shift on every seed
    assert bool(synth["fde_diff_significant"]) is True and synth["fde_diff_verdict"] == "a > b"
    assert bool(synth["tr_diff_significant"]) is False  # +-0.01 around 0
    assert synth["tr_diff_verdict"] == "undecided" and synth["tr_diff_seed_p"] > 0.5
    plan = df.loc["plan − none"]
    assert plan["tr_diff_mean"] == pytest.approx(0.0, abs=1e-9)
    assert plan["tr_diff_ci_low"] < -0.3 and plan["tr_diff_ci_high"] > 0.3
    assert "ds_diff_mean" not in df.columns  # no closed loop in this table
    md = written["table4"].with_suffix(".md").read_text()
    assert "- synth − none: fde +0.50 [+0.50, +0.50] * p < 0.001 (5 seeds) → a > b; tr +0.00" in md
    assert list(df.columns)[-4:] == [
        "fde_diff_seed_p",
        "fde_diff_verdict",
        "tr_diff_seed_p",
        "tr_diff_verdict",
    ]  # the new columns after the old ones
    assert "- percep − none: fde not compared" in md  # no percep jobs


SETUPS = ("stf_obstacles_ac", "stf_obstacles_acd", "stf_obstacles_abcd")


def _obstacle_job(runs: Path, model: str, seed: int, ds: dict[str, float], wins: dict) -> None:
    """An STF-SAC obstacle job: one evaluation of the three setups, 4 episodes each (setup
    ``s``: DS ``ds[s]`` on every episode, the first ``wins[s]`` successes)."""
    episodes = [
        {
            "scenario": s,
            "seed": 1000 + i,
            "driving_score": ds[s],
            "success": i < wins[s],
            "route_completion": 1.0,
            "crashed": i >= wins[s],
        }
        for s in SETUPS
        for i in range(4)
    ]
    per_scenario = {
        s: {
            "driving_score": ds[s],
            "success_rate": wins[s] / 4,
            "crash_rate": 1 - wins[s] / 4,
            "overtime_rate": 0.0,
            "avg_reward": 10.0,
            "avg_time": 5.0,
            "episodes": 4,
        }
        for s in SETUPS
    }
    pooled_sr = sum(wins.values()) / 12
    job = runs / "stf_obstacles" / model / f"seed_{seed}"
    job.mkdir(parents=True)
    (job / "status.json").write_text(json.dumps({"status": "succeeded"}))
    result = {
        "experiment": f"stf_sac/{model}",
        "seed": seed,
        "overrides": {"experiment": f"stf_sac/{model}", "env": "stf_obstacles", "seed": str(seed)},
        "overall": {
            "driving_score": sum(ds.values()) / 3,
            "success_rate": pooled_sr,
            "multi_ability": pooled_sr,
            "episodes": 12,
        },
        "per_scenario": per_scenario,
        "episodes": episodes,
    }
    (job / "result.json").write_text(json.dumps(result))


def test_stf_sac_obstacle_tables_read_their_own_setup_not_the_pooled_overall(tmp_path):
    runs = tmp_path / "outputs/sweeps/stf_sac-smoke"
    for seed in range(5):
        _obstacle_job(
            runs, "stf", seed, {"stf_obstacles_ac": 90.0, "stf_obstacles_acd": 70.0,
                                "stf_obstacles_abcd": 50.0 + seed},
            {"stf_obstacles_ac": 4, "stf_obstacles_acd": 3, "stf_obstacles_abcd": 1},
        )  # fmt: skip
        _obstacle_job(
            runs, "none", seed, {"stf_obstacles_ac": 80.0, "stf_obstacles_acd": 72.0,
                                 "stf_obstacles_abcd": 50.0},
            {"stf_obstacles_ac": 2, "stf_obstacles_acd": 3, "stf_obstacles_abcd": 1},
        )  # fmt: skip
    written = report(ROOT / "sweeps/stf_sac.yaml", "smoke", root=tmp_path)
    ac = pd.read_csv(written["obstacles_ac"]).set_index("model")
    stf, none = ac.loc["STF-SAC (ours)"], ac.loc["SAC, no predictor (not in the paper)"]
    assert stf["ds_mean"] == pytest.approx(90.0) and stf["sr_mean"] == pytest.approx(100.0)
    assert stf["sr_mean"] == stf["success_mean"] and stf["ma_mean"] == pytest.approx(100.0)
    assert none["sr_mean"] == pytest.approx(50.0) == none["success_mean"]
    assert none["n_episodes"] == 20  # 4 episodes of this setup x 5 seeds, not 12 x 5
    assert none["ds_diff_mean"] == pytest.approx(10.0) and none["ds_diff_n_pairs"] == 20
    assert none["ds_diff_verdict"] == "a > b"  # the same +10 on 5 seeds
    acd = pd.read_csv(written["obstacles_acd"]).set_index("model")
    assert acd.loc["STF-SAC (ours)", "ds_mean"] == pytest.approx(70.0)
    assert acd.loc["SAC, no predictor (not in the paper)", "ds_diff_mean"] == pytest.approx(-2.0)
    abcd = pd.read_csv(written["obstacles_abcd"]).set_index("model")
    assert abcd.loc["STF-SAC (ours)", "ds_mean"] == pytest.approx(52.0)
    assert abcd.loc["STF-SAC (ours)", "sr_mean"] == pytest.approx(25.0)
    contrast = pd.read_csv(written["obstacles_ac_contrasts"]).iloc[0]
    assert contrast["ds_diff_mean"] == pytest.approx(10.0) and contrast["ds_diff_n_pairs"] == 20
    assert contrast["success_diff_mean"] == pytest.approx(50.0)


def test_a_scenario_subset_weighs_episodes_and_averages_its_abilities():
    from drivelab.commands.reporting.jobs import restricted_overall

    def table(ds: float, sr: float, n: int) -> dict:
        return {"driving_score": ds, "success_rate": sr, "crash_rate": 1 - sr, "episodes": n}

    per = {
        "cut_in": table(80.0, 1.0, 2),
        "hard_brake": table(50.0, 0.0, 6),
        "intersection": table(60.0, 0.5, 4),
    }
    got = restricted_overall(per, ["cut_in", "hard_brake", "intersection"])
    assert got["episodes"] == 12 and got["driving_score"] == pytest.approx((160 + 300 + 240) / 12)
    assert got["success_rate"] == pytest.approx(4 / 12)
    # emergency_brake (cut_in + hard_brake: 2 of 8) and give_way (2 of 4): mean 0.375
    assert got["multi_ability"] == pytest.approx((2 / 8 + 2 / 4) / 2)
    assert restricted_overall(per, ["cut_in", "missing"]) == {}
    unknown = {**per, "nope": per["cut_in"]}
    assert restricted_overall(unknown, ["cut_in", "nope"])["multi_ability"] is None


def _closed_loop_job(runs: Path, name: str, result: dict, level: float, seed: int) -> None:
    """A finished job with 6 episodes of DS ``level + seed`` (+-1) and ``result``'s fields."""
    eps = list(level + seed + np.array([1.0, -1.0] * 3))
    episodes = [
        {
            "scenario": "cut_in",
            "seed": 100 + i,
            "driving_score": d,
            "success": True,
            "route_completion": 1.0,
            "crashed": False,
        }
        for i, d in enumerate(eps)
    ]
    overall = {"driving_score": float(np.mean(eps)), "success_rate": 1.0, "multi_ability": 1.0}
    job = runs / name
    job.mkdir(parents=True)
    (job / "status.json").write_text(json.dumps({"status": "succeeded"}))
    (job / "result.json").write_text(
        json.dumps(
            {"seed": seed, **result, "overall": {**overall, "episodes": 6}, "episodes": episodes}
        )
    )


def _openloop(fde: float, tr: float) -> dict:
    return {"overall": {"fde": fde}, "trust_region": {"overall": {"score": tr}}}


def test_oxav_table2_contrasts_pair_fde_and_tr_by_seed(tmp_path):
    runs = tmp_path / "outputs/sweeps/oxav_table2-smoke"
    for seed in range(5):
        for exp, fde, tr in (("ltf", 5.9, 7.80), ("diffusion_ltf", 5.8, 7.85)):
            result = {
                "experiment": f"oxav/{exp}",
                "overrides": {"experiment": f"oxav/{exp}", "seed": str(seed)},
                "openloop": _openloop(fde + 0.1 * seed, tr + 0.01 * seed),
            }
            if exp == "diffusion_ltf":  # ensembling: the same checkpoint, other planner args
                result["variants"] = {
                    f"n{n}": {
                        "overall": {"driving_score": 60.0 + n, "success_rate": 1.0},
                        "openloop": _openloop(5.7 + 0.1 * seed - 0.01 * n, 7.9 + 0.01 * seed),
                    }
                    for n in (1, 2, 5, 10)
                }
            _closed_loop_job(runs, f"{exp}/seed_{seed}", result, 60.0, seed)
    written = report(ROOT / "sweeps/oxav_table2.yaml", "smoke", root=tmp_path)
    df = pd.read_csv(written["table2_contrasts"]).set_index("contrast")
    d = df.loc["DiffusionLTF − LTF"]
    assert d["fde_diff_mean"] == pytest.approx(-0.1) and d["fde_diff_n_seeds"] == 5
    assert d["fde_diff_verdict"] == "a < b" and d["fde_diff_ci_high"] < 0
    assert d["tr_diff_mean"] == pytest.approx(0.05) and d["tr_diff_verdict"] == "a > b"
    n10 = df.loc["N=10 − N=1"]
    assert n10["fde_diff_mean"] == pytest.approx(-0.09)  # the variants' own open-loop numbers
    assert {"fde_diff_seed_p", "tr_diff_seed_p"} <= set(df.columns)
    md = written["table2"].with_suffix(".md").read_text()
    line = next(ln for ln in md.splitlines() if ln.startswith("- DiffusionLTF − LTF: "))
    assert "; fde -0.10 [" in line and "(5 seeds) → a < b" in line
    assert "; tr +0.05 [" in line and line.endswith("(5 seeds) → a > b")


def test_tex_table2_has_the_papers_columns_in_ability_order(tmp_path):
    runs = tmp_path / "outputs/sweeps/tex_table4-smoke"
    _job(runs, "a", "tex_table4/ktp_emoe", 0, 60.0, 0.5, 0.4, n_episodes=4)
    _job(runs, "b", "tex_table4/tp_moe", 0, 50.0, 0.25, 0.3, n_episodes=4)
    written = report(ROOT / "sweeps/tex_table4.yaml", "smoke", root=tmp_path)
    t2 = pd.read_csv(written["table2"])
    paper = [c for c in t2.columns if c.startswith("paper_")]
    assert paper == [
        "paper_merging",
        "paper_overtaking",
        "paper_emergency_brake",
        "paper_give_way",
        "paper_traffic_sign",
        "paper_mean",
    ]
    assert list(t2.columns).index("paper_merging") == list(t2.columns).index("n_seeds") + 1
    full = t2.set_index("method").loc["KTP + E-MoE"]
    assert full[paper].tolist() == pytest.approx([32.22, 37.50, 50.00, 50.00, 55.77, 45.09])
    tp = t2.set_index("method").loc["TP + MoE"]
    assert tp["paper_mean"] == pytest.approx(33.59) and tp[paper[:5]].isna().all()
    with pytest.raises(DrivelabError, match="not abilities"):
        from drivelab.commands.reporting.tables import abilities_table

        abilities_table([], {"rows": [{"experiment": "x", "paper": {"merge": 1.0}}]})


def test_think2drive_tables_are_the_papers_table1_and_the_students_tcp_row(tmp_path):
    runs = tmp_path / "outputs/sweeps/think2drive-smoke"
    for exp in ("dreamer", "sac"):
        result = {
            "experiment": f"think2drive/{exp}",
            "overrides": {"experiment": f"think2drive/{exp}", "seed": "0"},
        }
        _closed_loop_job(runs, f"{exp}/seed_0", result, 50.0, 0)
    written = report(ROOT / "sweeps/think2drive.yaml", "smoke", root=tmp_path)
    assert written["table1"].name == "table1.csv" and "table2" not in written
    md = written["table1"].with_suffix(".md").read_text()
    assert md.startswith("# Think2Drive Table 1 on the straight roads")
    runs = tmp_path / "outputs/sweeps/think2drive_students-smoke"
    for student in ("rule", "dreamer"):
        result = {"overrides": {"student": student, "seed": "0"}}
        _closed_loop_job(runs, f"{student}/seed_0", result, 40.0, 0)
    df = pd.read_csv(
        report(ROOT / "sweeps/think2drive_students.yaml", "smoke", root=tmp_path)["students"]
    )
    tcp = df[df["student"].str.contains("Think2Drive\\+TCP")].iloc[0]
    assert (tcp["paper_ds"], tcp["paper_wds"], tcp["paper_rc"]) == pytest.approx(
        (36.40, 29.6, 85.88)
    )
    assert (tcp["paper_ds_std"], tcp["paper_wds_std"]) == pytest.approx((12.23, 0.2))
    assert np.isnan(df[df["student"].str.contains("rule-based")].iloc[0]["paper_ds"])
