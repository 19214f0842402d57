"""Rater references (drivelab.commands.raters) on a tiny real expert dataset, and the trust-region
score in ``python -m drivelab.openloop`` end to end."""

from __future__ import annotations

import copy
import json
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from drivelab.errors import DataError

from conftest import read_json

#: overtake seeds 1 and 2 are val at smoke's val_fraction (0.34), seed 0 is train
OVERRIDES = [
    "scale=smoke",
    "data=expert",
    "collect.scenarios=[overtake]",
    "collect.episodes_per_scenario=3",
    "workers=1",
    "raters.every=20",
]


def config(root: Path, *extra: str, name: str = "raters"):
    from drivelab.config import compose

    return compose([*OVERRIDES, f"paths.root_dir={root}", *extra], config_name=name)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A 3-episode overtake dataset (real expert, collection noise on) with references."""
    from drivelab.commands.collect import collect
    from drivelab.commands.raters import build_references

    root = tmp_path_factory.mktemp("raters")
    collect(config(root))
    build_references(config(root))
    return root


def data_root(root: Path) -> Path:
    return root / "data" / "expert-smoke"


def replay_to(record, step: int, noise: dict):
    """TEST: drive an episode the way drivelab.commands.collect does, up to ``step``; the env."""
    from drivelab.sim.expert import make_expert
    from drivelab.sim.noise import ActionNoise
    from drivelab.sim.suite import make_env

    env = make_env(record.scenario)
    n = ActionNoise(**noise)
    n.reset(record.scenario, record.seed)
    env.reset(seed=record.seed)
    expert = make_expert(env)
    expert.reset(env)
    for _ in range(step):
        env.step(n(np.asarray(expert.act(env), dtype=np.float32))[0])
    return env


def test_references_hold_the_logged_trajectory_and_safe_candidates(dataset):
    from drivelab.commands.raters import CANDIDATE, LOGGED, paths, sha256_of
    from drivelab.data.episodes import waypoint_labels
    from drivelab.data.manifest import Manifest
    from drivelab.data.shards import open_shard
    from drivelab.sim.base import world_to_ego
    from drivelab.sim.expert_search import route_follow_action

    root = data_root(dataset)
    manifest = Manifest.load(root)
    npz, meta = paths(root)
    with np.load(npz, allow_pickle=False) as z:
        refs = {k: z[k] for k in z.files}
    info = json.loads(meta.read_text())
    assert info["manifest_sha256"] == sha256_of(root / "manifest.json")
    assert str(refs["manifest_sha256"]) == info["manifest_sha256"]
    assert info["settings"]["every"] == 20 and info["settings"]["horizon"] == 4
    val = {r.episode_id: r for r in manifest.episodes("val", include_failed=True)}
    assert set(refs["episode_id"].tolist()) <= set(val) and len(val) == 2
    f_count = len(refs["step"])
    assert f_count == info["counts"]["frames"] > 0
    assert refs["refs"].shape[:3] == (f_count, refs["mask"].shape[1], 4)
    # the logged trajectory: slot 0, quality 10, the window's waypoint labels
    assert (refs["kind"][:, 0] == LOGGED).all() and (refs["quality"][:, 0] == 10.0).all()
    cand = refs["kind"] == CANDIDATE
    assert cand.any() and (refs["mask"] == (refs["kind"] >= 0)).all()
    assert ((refs["quality"][cand] >= 5.0) & (refs["quality"][cand] <= 9.0)).all()
    assert not np.isnan(refs["target_speed"][cand]).any()
    checked = 0
    for f in range(f_count):
        eid, t = str(refs["episode_id"][f]), int(refs["step"][f])
        with open_shard(root / val[eid].shard) as h5:
            pose = h5["pose"][...]
            perturbed = h5["perturbed"][...]
        assert t % 20 == 0 and t + 20 < len(pose) and not perturbed[t : t + 20].any()
        np.testing.assert_allclose(refs["refs"][f, 0], waypoint_labels(pose, t, 4)[1], atol=1e-5)
        # duplicates are out: any two references differ by > 0.5 m at some waypoint
        kept = refs["refs"][f][refs["mask"][f]]
        for i in range(len(kept)):
            for j in range(i):
                assert np.linalg.norm(kept[i] - kept[j], axis=-1).max() > 0.5
        if checked >= 2:
            continue
        # every kept candidate, rolled out again from the replayed state: no crash for 3 s,
        # and its waypoints are the stored ones
        env = replay_to(val[eid], t, manifest.collection["noise"])
        u = env.unwrapped
        np.testing.assert_allclose(u.vehicle.position, pose[t, :2], atol=1e-3)
        for r in np.flatnonzero(cand[f]):
            sim = copy.deepcopy(u, {id(u.road.network): u.road.network})
            xy = []
            for k in range(1, 31):
                sim.step(
                    route_follow_action(
                        sim, float(refs["target_speed"][f, r]), int(refs["lane_shift"][f, r])
                    )
                )
                assert not sim.vehicle.crashed and not sim.status().crashed, (eid, t, r, k)
                if k <= 20 and k % 5 == 0:
                    xy.append(np.array(sim.vehicle.position))
            np.testing.assert_allclose(
                world_to_ego(np.stack(xy), pose[t, :2], float(pose[t, 2])),
                refs["refs"][f, r],
                atol=1e-3,
            )
        env.close()
        checked += 1
    assert checked == 2


def test_a_second_run_is_cached_and_new_settings_rebuild(dataset, caplog):
    import logging

    from drivelab.commands.raters import build_references, paths

    npz, _ = paths(data_root(dataset))
    before = npz.stat().st_mtime_ns
    with caplog.at_level(logging.INFO, logger="drivelab.raters"):
        info = build_references(config(dataset))
    assert "cached" in caplog.text and npz.stat().st_mtime_ns == before
    assert info["counts"]["frames"] > 0
    copy_root = dataset / "copy"
    shutil.copytree(data_root(dataset), data_root(copy_root))
    again = build_references(config(copy_root, "raters.every=60"))
    assert again["settings"]["every"] == 60
    with np.load(paths(data_root(copy_root))[0], allow_pickle=False) as z:
        assert (z["step"] % 60 == 0).all()


def test_a_changed_manifest_or_simulation_raises_a_data_error(dataset, tmp_path):
    from drivelab.commands.raters import annotate_episode, load_references, paths, settings_of
    from drivelab.data.manifest import Manifest

    root = tmp_path / "data" / "expert-smoke"
    shutil.copytree(data_root(dataset), root)
    manifest_path = root / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["created"] = "2000-01-01T00:00:00+00:00"  # a changed dataset
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=r"python -m drivelab.raters data.root=") as err:
        load_references(paths(root)[0], manifest_path)
    assert "sha256" in str(err.value)
    # openloop refuses the stale references too
    from drivelab.commands.openloop import build_module, trust_region, val_windows

    cfg = config(tmp_path, "agent=constant_velocity", name="openloop")
    module = build_module("constant_velocity", cfg, None)
    spec = asdict(module.spec)
    import torch

    with pytest.raises(DataError, match="the dataset changed"):
        trust_region(cfg, module, val_windows(cfg, spec), spec, 16, torch.device("cpu"))
    # a simulation that does not reproduce the stored episode (other collection noise)
    m = Manifest.load(root)
    settings = settings_of(cfg, m)
    settings["noise"] = {**settings["noise"], "start_prob": 0.5}
    record = m.episodes("val")[0].as_dict()
    with pytest.raises(DataError, match="not reproducible"):
        annotate_episode(record, str(root), settings)


def test_openloop_without_references_reports_null_and_can_build_them(dataset, tmp_path, caplog):
    import logging

    import torch

    from drivelab.commands.openloop import build_module, trust_region, val_windows
    from drivelab.commands.raters import paths

    root = tmp_path / "data" / "expert-smoke"
    shutil.copytree(data_root(dataset), root)
    shutil.rmtree(root / "raters")
    cfg = config(tmp_path, "agent=constant_velocity", name="openloop")
    module = build_module("constant_velocity", cfg, None)
    spec = asdict(module.spec)
    windows = val_windows(cfg, spec)
    with caplog.at_level(logging.INFO, logger="drivelab.openloop"):
        assert trust_region(cfg, module, windows, spec, 16, torch.device("cpu")) is None
    assert "python -m drivelab.raters" in caplog.text
    cfg = config(
        tmp_path,
        "agent=constant_velocity",
        "openloop.trust_region.compute_references=true",
        name="openloop",
    )
    out = trust_region(cfg, module, windows, spec, 16, torch.device("cpu"))
    assert paths(root)[0].is_file() and out is not None and out["frames"] > 0
    # stale references (the manifest changed) are rebuilt rather than refused
    manifest_path = root / "manifest.json"
    manifest_path.write_text(manifest_path.read_text() + "\n")
    again = trust_region(cfg, module, windows, spec, 16, torch.device("cpu"))
    assert again["manifest_sha256"] != out["manifest_sha256"]
    assert again["overall"] == out["overall"]


def test_openloop_cli_reports_the_trust_region_score(dataset, tmp_path, run_here):
    root = data_root(dataset)
    proc = run_here(
        [
            "-m",
            "drivelab.openloop",
            "agent=constant_velocity",
            "scale=smoke",
            f"data.root={root}",
            "openloop.fps.min_seconds=0.05",
            "openloop.fps.min_iters=2",
            "openloop.fps.warmup=1",
            f"hydra.run.dir={tmp_path}/run",
        ],
        cwd=tmp_path,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = read_json(tmp_path / "run" / "openloop.json")
    tr = report["trust_region"]
    info = read_json(root / "raters" / "raters.json")
    assert tr["frames"] + tr["unmatched"] == info["counts"]["frames"] and tr["frames"] > 0
    assert tr["manifest_sha256"] == info["manifest_sha256"]
    overall = tr["overall"]
    assert overall["count"] == tr["frames"] and 4.0 <= overall["score"] <= 10.0
    assert 0.0 <= overall["inside"] <= 1.0 and overall["std"] >= 0.0
    assert set(tr["per_scenario"]) == {"overtake"}
    assert tr["thresholds"]["lateral"] == [0.5, 1.0] and tr["eval_times_s"] == [1.0, 2.0]
    assert "TR score" in proc.stderr and "trust-region score" in proc.stderr
    assert report["overall"]["fde"] >= 0  # the rest of the report is still there
