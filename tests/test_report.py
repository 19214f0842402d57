"""The study report step: reads result.json files only, mean/std over seeds, skips failures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from drivelab.errors import DrivelabError
from drivelab.eval.routing import normalised_entropy, run_lengths, specialization
from drivelab.report import report

ROOT = Path(__file__).resolve().parents[1]


def _job(runs: Path, name: str, experiment: str, seed: int, ds: float, sr: float, ma: float,
         overrides: dict | None = None, spec: dict | None = None) -> None:
    job = runs / name
    job.mkdir(parents=True)
    (job / "status.json").write_text(json.dumps({"status": "succeeded"}))
    per_ability = {a: {"success_rate": sr} for a in
                   ("merging", "overtaking", "emergency_brake", "give_way", "traffic_sign")}
    (job / "result.json").write_text(json.dumps({
        "experiment": experiment, "seed": seed,
        "overrides": {"experiment": experiment, "seed": str(seed), **(overrides or {})},
        "overall": {"driving_score": ds, "success_rate": sr, "multi_ability": ma},
        "per_ability": per_ability, "specialization": spec}))


def test_table4_rows_in_paper_order_mean_std_and_failed_jobs_noted(tmp_path, capsys):
    runs = tmp_path / "outputs/sweeps/tex_table4-smoke"
    _job(runs, "a", "tex_table4/ktp_emoe", 0, 60.0, 0.5, 0.4,
         spec={"routing_entropy": 0.4, "temporal_persistence": 5.0, "utilization_entropy": 0.6})
    _job(runs, "b", "tex_table4/ktp_emoe", 1, 70.0, 0.7, 0.6,
         spec={"routing_entropy": 0.6, "temporal_persistence": 3.0, "utilization_entropy": 0.8})
    _job(runs, "c", "tex_table4/none_single", 0, 20.0, 0.1, 0.1)
    failed = runs / "d"
    failed.mkdir()
    (failed / "status.json").write_text(json.dumps({"status": "failed", "error": "boom"}))
    ref = runs / "references" / "constant_velocity"
    ref.mkdir(parents=True)
    (ref / "eval.json").write_text(json.dumps({"overall": {
        "driving_score": 37.0, "success_rate": 0.11, "multi_ability": 0.1, "crash_rate": 0.59,
        "episodes": 27}}))
    written = report(ROOT / "sweeps/tex_table4.yaml", "smoke", root=tmp_path)
    df = pd.read_csv(written["table4"])
    assert list(df.columns[:9]) == ["ktp", "emoe", "ds_mean", "ds_std", "sr_mean", "sr_std",
                                    "ma_mean", "ma_std", "n_seeds"]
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


def test_specialization_metrics_follow_their_definitions():
    n = 4
    uniform = np.full((6, n), 1 / n)
    assert normalised_entropy(uniform) == pytest.approx(np.ones(6))
    assert normalised_entropy(np.eye(n)) == pytest.approx(np.zeros(n), abs=1e-9)
    assert run_lengths(np.array([0, 0, 3, 0, 0, 0])).tolist() == [2, 1, 3]
    # planning steps only: held steps (planned False) are left out of every metric
    routing = np.array([[0.9, 0.1, 0, 0], [0.9, 0.1, 0, 0], [0.1, 0.9, 0, 0], [0.1, 0.9, 0, 0]])
    ep = {"planner__routing": np.repeat(routing, 5, axis=0),
          "planned": np.tile([True, False, False, False, False], 4),
          "planner__active": np.repeat(np.array([[0, 1], [0, 1], [1, 2], [1, 3]]), 5, axis=0)}
    out = specialization([ep])
    assert out["planning_steps"] == 4
    assert out["temporal_persistence"] == pytest.approx(2.0)
    usage = np.array([2, 4, 1, 1], float)
    assert out["utilization_entropy"] == pytest.approx(normalised_entropy(usage))
    assert out["routing_entropy"] == pytest.approx(float(normalised_entropy(routing).mean()))
    assert specialization([{"temporal__selected": np.zeros((3, 2))}]) is None


def test_result_hash_follows_evaluation_settings_but_not_bookkeeping():
    """A finished sweep job is skipped only if training AND evaluation settings are the same."""
    from drivelab.config import compose
    from drivelab.pipeline import result_hash

    def h(*overrides: str) -> str:
        return result_hash(compose(["scale=smoke", "paths.root_dir=/nonexistent",
                                    "paths.output_dir=/nonexistent/run", *overrides]))

    base = h()
    assert h("workers=1", "torch_threads=1") == base
    assert h("eval.episodes_per_scenario=7") != base
    assert h("controller.lat_kp=2.0") != base
    assert h("seed=3") != base
