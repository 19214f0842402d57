"""TEX-Drive studies end to end at scale=smoke: sweep jobs -> result.json -> report tables.

Real expert data (two scenarios, collected here), the real TEX-Drive plugins, the real
joblib multirun and the real report step; only the sizes are small.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from drivelab.testing import REPO, read_json, run_cli, run_report

SCENARIOS = "[cut_in,intersection]"


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("tex")
    proc = run_cli(
        [
            "-m",
            "drivelab.collect",
            "scale=smoke",
            f"collect.scenarios={SCENARIOS}",
            "collect.episodes_per_scenario=3",
            "workers=2",
            f"paths.root_dir={root}",
            f"hydra.run.dir={root}/collect-run",
        ],
        cwd=root,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root


def sweep(root: Path, rows: str, *extra: str, run=run_cli):
    """The tex_table4 multirun of ``rows`` at seed 0 in ``root``, by ``run`` (a fresh
    interpreter on the study's launcher unless given ``run_here``)."""
    return run(
        [
            "-m",
            "drivelab.pipeline",
            "--config-dir",
            str(REPO / "sweeps"),
            "--config-name",
            "tex_table4",
            "scale=smoke",
            f"paths.root_dir={root}",
            f"experiment={rows}",
            "seed=0",
            f"eval.scenarios={SCENARIOS}",
            f"collect.scenarios={SCENARIOS}",
            "eval.episodes_per_scenario=1",
            "logger=csv",
            *extra,
        ],
        cwd=root,
        timeout=900,
    )


@pytest.fixture(scope="module")
def swept(root: Path) -> Path:
    """``root`` after the multirun of TP + MoE and KTP + E-MoE: a fixture, not the first
    test's side effect, so that the second test holds wherever pytest-xdist runs it."""
    proc = sweep(root, "tex_table4/tp_moe,tex_table4/ktp_emoe")
    assert proc.returncode == 0, proc.stderr[-4000:]
    return root


def test_table4_jobs_write_results_and_the_report_reads_them(swept):
    root = swept
    runs = root / "outputs" / "sweeps" / "tex_table4-smoke"
    results = sorted(runs.rglob("result.json"))
    assert len(results) == 2
    full_path = next(p for p in results if "ktp_emoe" in str(p))
    full = read_json(full_path)
    assert (full["temporal"], full["planner"]) == ("ktp", "emoe")
    assert full["overall"]["episodes"] == 2 and 0 <= full["overall"]["driving_score"] <= 100
    spec = full["specialization"]  # Table 3 from the closed-loop routing extras
    assert spec["experts"] == 8 and 0 <= spec["routing_entropy"] <= 1
    assert spec["temporal_persistence"] >= 1 and spec["planning_steps"] > 0
    assert len(list((full_path.parent / "eval" / "extras").glob("*.npz"))) == 2
    report = run_report(REPO / "sweeps/tex_table4.yaml", runs, root)
    assert report.returncode == 0, report.stderr[-3000:]
    table = pd.read_csv(root / "results" / "tex_table4" / "table.csv")
    assert table["n_seeds"].tolist() == [0, 0, 0, 0, 0, 1, 1]  # rows in the paper's order
    assert not table.iloc[-1][["ds_mean", "sr_mean", "ma_mean"]].isna().any()
    t3 = pd.read_csv(root / "results" / "tex_table3" / "table.csv")
    assert t3["n_seeds"].tolist() == [1, 1, 0, 0, 0, 0]  # + the E-MoE variants (make routing)
    variants = pd.read_csv(root / "results" / "tex_table3" / "variants.csv")
    assert variants["n_seeds"].tolist() == [1, 0, 0, 0, 0]
    assert (root / "results" / "tex_table2" / "table.md").is_file()
    figs = list((root / "results" / "tex_fig4").glob("*.png"))
    assert len(figs) == 4  # 2 rows x the cut_in and intersection episodes of the list


def test_finished_jobs_are_skipped_and_a_failed_job_is_reported(swept, run_here):
    # in this process, on Hydra's basic launcher: the skip and the failure are the job's own
    # (drivelab.commands.pipeline), the launcher only carries them; the fixture runs it
    root = swept
    before = {p: p.stat().st_mtime for p in (root / "outputs").rglob("result.json")}
    basic = "hydra/launcher=basic"
    proc = sweep(root, "tex_table4/ktp_emoe", basic, run=run_here)  # done above: skipped
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "already holds result.json" in proc.stdout + proc.stderr
    assert {p: p.stat().st_mtime for p in before} == before
    bad = sweep(root, "tex_table4/none_moe", "model.planner.top_k=9", basic, run=run_here)
    assert bad.returncode != 0
    runs = root / "outputs" / "sweeps" / "tex_table4-smoke"
    report = run_report(REPO / "sweeps/tex_table4.yaml", runs, root)
    assert report.returncode == 0
    assert "none_moe" in report.stderr and "skipped" in report.stderr
    md = (root / "results" / "tex_table4" / "table.md").read_text()
    assert "Skipped jobs" in md and "none_moe" in md
