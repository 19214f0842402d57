"""Open X-AV studies end to end at scale=smoke: collection, raters, vocabulary, sweep jobs
(train, drive every scenario, score open loop) -> result.json -> report tables.

Real expert data collected here, the real drivelab-oxav plugins, the real joblib multirun
and the real report step; only the sizes are small.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from drivelab.testing import REPO, cli_ok, read_json, run_report

_cli = cli_ok  # drivelab commands with paths.root_dir=root (drivelab.testing)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """Expert data (2 episodes of every scenario), its rater references and vocabulary."""
    root = tmp_path_factory.mktemp("oxav")
    _cli(
        root,
        "-m",
        "drivelab.collect",
        "scale=smoke",
        "collect.episodes_per_scenario=2",
        "workers=2",
        f"hydra.run.dir={root}/collect-run",
    )
    _cli(
        root,
        "-m",
        "drivelab.raters",
        "scale=smoke",
        "raters.every=10",
        "workers=2",
        f"hydra.run.dir={root}/raters-run",
    )
    _cli(
        root,
        "-m",
        "drivelab_oxav.vocab",
        "scale=smoke",
        "experiment=oxav/diffusion_ltf",
        f"hydra.run.dir={root}/vocab-run",
    )
    return root


@pytest.mark.slow  # ~2 min on 2 cores: make test-slow
def test_table2_both_planners_train_drive_every_scenario_and_report(root):
    _cli(
        root,
        "-m",
        "drivelab.pipeline",
        "--config-dir",
        str(REPO / "sweeps"),
        "--config-name",
        "oxav_table2",
        "scale=smoke",
        "seed=0",
        "eval.episodes_per_scenario=1",
        "logger=csv",
        # the study's variants but N=10 (a typed field's entries can be deleted, not the field)
        "~eval.variants.n1",
        "~eval.variants.n2",
        "~eval.variants.n5",
    )
    runs = root / "outputs" / "sweeps" / "oxav_table2-smoke"
    results = {p.parent.parent.name: read_json(p) for p in runs.rglob("result.json")}
    assert sorted(results) == ["diffusion_ltf", "ltf"]
    for r in results.values():
        assert r["overall"]["episodes"] == 9  # one per scenario
        assert r["openloop"]["overall"]["fde"] >= 0
        tr = r["openloop"]["trust_region"]["overall"]
        assert tr["count"] > 0 and 4.0 <= tr["score"] <= 10.0
    diff = results["diffusion_ltf"]
    assert sorted(diff["variants"]) == ["n10"]
    assert diff["variants"]["n10"]["planner_overrides"] == {"proposals": 10, "ltf_blend": 0.5}
    assert diff["variants"]["n10"]["overall"]["episodes"] == 9
    assert results["ltf"]["variants"] == {}  # LTF has no inference arguments
    report = run_report(REPO / "sweeps/oxav_table2.yaml", runs, root)
    assert report.returncode == 0, report.stderr[-3000:]
    table = pd.read_csv(root / "results" / "oxav_table2" / "table.csv")
    assert table["method"].tolist()[:3] == ["LTF", "DiffusionLTF", "ensembling N=1"]
    assert table["n_seeds"].tolist() == [1, 1, 0, 0, 0, 1]
    assert (
        not table.loc[table["n_seeds"] == 1, ["ds_mean", "fde_mean", "tr_mean"]].isna().any().any()
    )
    assert {"paper_fde", "paper_rfs"} <= set(table.columns)


@pytest.mark.slow
def test_a_mixture_study_pretrains_once_and_post_trains_from_it(root):
    one = [
        f"data.source.sources.{s}.collect.scenarios=[overtake]"
        for s in ("target", "synth", "percep")
    ]
    one += ["data.source.sources.plan.collect.scenarios=[intersection]"]
    one += [
        f"data.source.sources.{s}.collect.episodes_per_scenario=4"  # train and val
        for s in ("target", "synth", "plan", "percep")
    ]
    _cli(
        root,
        "-m",
        "drivelab.collect",
        "data=mixture",
        "scale=smoke",
        *one,
        f"hydra.run.dir={root}/mix-collect",
        timeout=600,
    )
    target = "data.root=${paths.data_dir}/oxav-target-${scale_name}"
    _cli(
        root,
        "-m",
        "drivelab.raters",
        "scale=smoke",
        "raters.every=10",
        target,
        f"hydra.run.dir={root}/mix-raters",
    )
    _cli(
        root,
        "-m",
        "drivelab.pipeline",
        "--config-dir",
        str(REPO / "sweeps"),
        "--config-name",
        "oxav_table3",
        "scale=smoke",
        "oxav.pretrain=none,all",
        "seed=0,1",
        "logger=csv",
        *one,
    )
    runs = root / "outputs" / "sweeps" / "oxav_table3-smoke"
    results = [read_json(p) for p in sorted(runs.rglob("result.json"))]
    assert len(results) == 4
    pretrains = sorted((root / "outputs" / "stages").glob("pretrain-*/metrics.json"))
    assert len(pretrains) == 2  # one per source set, shared by both post-training seeds
    for r in results:
        post = r["stages"]["posttrain"]
        assert Path(r["stages"]["pretrain"]["dir"]).parent.name == "stages"
        assert post["steps"] > 0 and r["openloop"]["trust_region"]["overall"]["count"] > 0
    report = run_report(REPO / "sweeps/oxav_table3.yaml", runs, root)
    assert report.returncode == 0, report.stderr[-3000:]
    table = pd.read_csv(root / "results" / "oxav_table3" / "table.csv")
    assert table["n_seeds"].tolist() == [2, 0, 0, 0, 0, 0, 0, 2]
    assert "ds_mean" not in table.columns and not table["tr_mean"].iloc[[0, -1]].isna().any()


@pytest.mark.slow  # ~2 min on 2 cores
def test_past_states_study_trains_both_rows_and_reports_their_contrast(root):
    """sweeps/oxav_past_states.yaml at smoke, one seed: the row with past states reads them
    (its checkpoint's planner has the two extra status tokens), both drive and report."""
    import torch

    _cli(
        root,
        "-m",
        "drivelab.pipeline",
        "--config-dir",
        str(REPO / "sweeps"),
        "--config-name",
        "oxav_past_states",
        "scale=smoke",
        "seed=0",
        "eval.episodes_per_scenario=1",
        "logger=csv",
    )
    runs = root / "outputs" / "sweeps" / "oxav_past_states-smoke"
    results = {p.parent.parent.name: read_json(p) for p in runs.rglob("result.json")}
    assert sorted(results) == ["past_0", "past_4"]
    for r in results.values():
        assert r["overall"]["episodes"] == 9
        assert r["openloop"]["overall"]["fde"] >= 0
    ckpt = torch.load(runs / "past_4" / "seed_0" / "checkpoints" / "last.ckpt", weights_only=True)
    assert any("status.past_xy" in k for k in ckpt["state_dict"])
    assert ckpt["hyper_parameters"]["model"]["planner"]["past_states"] == 4
    report = run_report(REPO / "sweeps/oxav_past_states.yaml", runs, root)
    assert report.returncode == 0, report.stderr[-3000:]
    table = pd.read_csv(root / "results" / "oxav_past_states" / "table.csv")
    assert table["method"].tolist() == ["DiffusionLTF", "DiffusionLTF + past states"]
    assert table["n_seeds"].tolist() == [1, 1] and "paper_rfs" in table.columns
