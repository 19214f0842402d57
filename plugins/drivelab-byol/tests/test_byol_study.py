"""BYOL-Drive end to end at scale=smoke: front-camera collection -> world-model training ->
closed-loop driving from the checkpoint's recurrent state -> result.json (-> probe, Fig. 6,
report in the slow test).

Real expert data collected here (3 scenarios), the real drivelab-byol plugins, the real
pipeline; only the sizes are small.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import torch

from drivelab.testing import REPO, cli_ok, read_json, run_cli, run_report

SCENARIOS = "[overtake,hard_brake,cut_in]"


_cli = cli_ok  # drivelab commands with paths.root_dir=root (drivelab.testing)


def _tool(root: Path, *args: str):
    """A plugin tool with its own argparse CLI (no Hydra overrides)."""
    proc = run_cli(list(args), cwd=root, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """A front-camera dataset: 2 episodes of 3 scenarios, as experiment=byol_drive collects."""
    root = tmp_path_factory.mktemp("byol")
    _cli(
        root,
        "-m",
        "drivelab.collect",
        "scale=smoke",
        "experiment=byol_drive",
        f"collect.scenarios={SCENARIOS}",
        "workers=2",
        f"hydra.run.dir={root}/collect-run",
    )
    return root


@pytest.mark.slow  # collect 6 episodes, train, drive 2: about a minute on 2 cores
def test_the_full_model_trains_on_the_front_camera_and_drives_with_its_state(root):
    run = root / "run_full"
    _cli(
        root,
        "-m",
        "drivelab.pipeline",
        "scale=smoke",
        "experiment=byol_table4/full",
        "logger=csv",
        "torch_threads=1",
        "workers=1",
        "eval.episodes_per_scenario=1",
        "eval.scenarios=[overtake,hard_brake]",
        "eval.gifs_per_scenario=0",
        "eval.references=false",
        f"hydra.run.dir={run}",
    )
    result = read_json(run / "result.json")
    assert result["overall"]["episodes"] == 2
    assert 0.0 <= result["overall"]["infraction_score"] <= 1.0
    val = result["val"]
    assert all(k in val for k in ("val/pred_w2", "val/bev_ce", "val/policy_mse"))
    ckpt = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    spec = ckpt["hyper_parameters"]["spec"]
    assert spec["sensor"] == "front" and list(spec["ego_inputs"]) == []
    state = ckpt["state_dict"]
    online = {
        k[len("model.encoder.") :]: v for k, v in state.items() if k.startswith("model.encoder.")
    }
    target = {
        k[len("model.temporal.target.") :]: v
        for k, v in state.items()
        if k.startswith("model.temporal.target.")
    }
    assert online.keys() == target.keys()
    # the EMA target trailed the online encoder: close to it, not equal (τ < 1, steps > 0)
    moved = [not torch.equal(online[k], target[k]) for k in online if online[k].is_floating_point()]
    assert any(moved)


def test_a_bev_row_on_data_without_bev_fails_before_any_data_is_opened(tmp_path):
    """The whole config is checked before data (drivelab.config.checks): the BEV head's and the
    world model's requirements are named with what to set, in one list."""
    from drivelab.config import compose
    from drivelab.config.checks import ConfigError, check_config

    cfg = compose(
        [
            "scale=smoke",
            "experiment=byol_table4/bev",
            "data.source.bev=false",
            "data.batching=windows",
            f"paths.root_dir={tmp_path}",  # no dataset there
        ]
    )
    with pytest.raises(ConfigError) as err:
        check_config(cfg, "train", run_dir=tmp_path / "run")
    text = str(err.value)
    assert "loss 'byol_bev' needs data.source.bev=true" in text
    assert "temporal module 'byol' and the loss 'byol_bev' need data.batching=chunks" in text


@pytest.mark.slow  # 4 rows train and drive every scenario, probes, Fig. 6, report: minutes
def test_table4_rows_train_drive_every_scenario_and_report(root):
    _cli(
        root,
        "-m",
        "drivelab.pipeline",
        "--config-dir",
        str(REPO / "sweeps"),
        "--config-name",
        "byol_table4",
        "scale=smoke",
        "seed=0",
        "eval.episodes_per_scenario=1",
        "logger=csv",
    )
    runs = root / "outputs" / "sweeps" / "byol_table4-smoke"
    results = {p.parent.parent.name: read_json(p) for p in runs.rglob("result.json")}
    assert sorted(results) == ["base", "bev", "byol", "full"]
    for r in results.values():
        assert r["overall"]["episodes"] == 9  # one per scenario
    assert "val/pred_w2" not in results["base"]["val"] and "val/bev_ce" in results["bev"]["val"]
    _tool(root, "-m", "drivelab_byol.probe", "--runs", str(runs))
    for job in runs.glob("byol_table4/*/seed_0"):
        probe = read_json(job / "probe.json")
        assert set(probe["targets"]) == {"leader_distance", "leader_rel_speed"}
    fig = root / "fig6.png"
    _tool(
        root,
        "-m",
        "drivelab_byol.figures",
        "--ckpt",
        str(runs / "byol_table4" / "full" / "seed_0" / "checkpoints" / "last.ckpt"),
        "--out",
        str(fig),
    )
    assert fig.stat().st_size > 10_000
    proc = run_report(REPO / "sweeps" / "byol_table4.yaml", runs, root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = pd.read_csv(root / "results" / "byol_table4" / "table.csv")
    assert list(table["bev"]) == ["✗", "✓", "✗", "✓"]
    for col in ("ds_mean", "rc_mean", "is_mean", "probe_distance_r2_mean", "paper_ds", "paper_is"):
        assert table[col].notna().all(), col
