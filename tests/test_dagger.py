"""DAgger (drivelab.commands.dagger): the expert's shadow labels, relabelled datasets in
training, the β schedule, the refusals, and the rounds end to end at scale=smoke."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from drivelab.commands.dagger import beta_schedule
from drivelab.data.episodes import EpisodeSource
from drivelab.data.labels import waypoint_labels
from drivelab.data.manifest import Manifest
from drivelab.data.shards import write_episode
from drivelab.errors import CompositionError
from drivelab.eval.dagger import run_dagger_episode, segment_draws
from drivelab.sim.expert import make_expert
from drivelab.sim.relabel import RelabelError, check_relabel
from drivelab.sim.suite import make_env

from conftest import read_json, run_cli

HORIZON = 4
#: data.spec of the expert data (drivelab.schema's widths), two history frames
SPEC = {
    "image_channels": 3,
    "image_size": 64,
    "ego_dim": 5,
    "goal_dim": 5,
    "horizon": HORIZON,
    "history": 2,
    "stride": 5,
}
RECORDER = {"image_size": 64, "neighbours": 8}


def _settings(ckpt: Path, beta: float) -> dict:
    return {
        "ckpt": str(ckpt),
        "controller": {},
        "plan_every": 5,
        "beta": beta,
        "round": 1,
        "horizon": HORIZON,
        "recorder": RECORDER,
    }


@pytest.fixture(scope="module")
def student(smoke_run) -> Path:
    return smoke_run / "checkpoints" / "last.ckpt"


def test_labels_at_states_the_expert_drove_equal_the_offline_labels(student):
    """β = 1: the expert drives every segment, so the shadow futures are the recorded ones and
    the stored labels are the offline rule on the episode's own poses, mask included."""
    arrays, meta = run_dagger_episode("cut_in", 3, _settings(student, 1.0))
    assert arrays["expert_driven"].all() and meta["expert_steps"] == meta["length"]
    steps = np.flatnonzero(arrays["labelled"])
    assert list(steps) == list(range(0, meta["length"], 5))
    assert meta["labelled_frames"] == len(steps)
    for t in steps:
        _, waypoints, mask = waypoint_labels(arrays["pose"], int(t), HORIZON)
        np.testing.assert_array_equal(arrays["label_mask"][t], mask)
        np.testing.assert_allclose(arrays["label_waypoints"][t][mask], waypoints[mask], atol=1e-4)
    assert not arrays["label_mask"][steps[-1]].all()  # the end of the episode is masked
    assert not arrays["labelled"][1:5].any() and not arrays["label_mask"][1:5].any()
    assert meta["label_cpu_s"] > 0 and meta["sim_cpu_s"] > 0


def test_student_states_get_labels_their_own_future_does_not_give(student):
    """β = 0: the (barely trained) student drives; the labels are the expert's plan from the
    student's states, not where the student then went."""
    arrays, meta = run_dagger_episode("cut_in", 3, _settings(student, 0.0))
    assert not arrays["expert_driven"].any() and meta["beta"] == 0.0
    differ = 0
    for t in np.flatnonzero(arrays["labelled"] & arrays["label_mask"].all(axis=1)):
        _, own, mask = waypoint_labels(arrays["pose"], int(t), HORIZON)
        if mask.all() and np.abs(own - arrays["label_waypoints"][t]).max() > 0.5:
            differ += 1
    assert differ > 0
    # the stored action is the expert's, not the executed one
    assert np.isfinite(arrays["action"]).all() and (np.abs(arrays["action"]) <= 1.0).all()


def test_segment_draws_follow_beta_and_repeat():
    draws = segment_draws(7, 2, 4000, 0.3)
    assert 0.27 < draws.mean() < 0.33
    assert np.array_equal(draws, segment_draws(7, 2, 4000, 0.3))
    assert not np.array_equal(draws, segment_draws(7, 3, 4000, 0.3))
    assert segment_draws(7, 2, 50, 1.0).all() and not segment_draws(7, 2, 50, 0.0).any()


def test_beta_schedule_decays_and_refuses_out_of_range_values():
    assert beta_schedule({"decay": 0.5}, 3) == [1.0, 0.5, 0.25, 0.125]
    assert beta_schedule({"decay": 0.5, "values": [0.3, 0.0]}, 2) == [1.0, 0.3, 0.0]
    for bad in ({"decay": 1.5}, {"decay": -0.1}, {"values": [0.2, 1.2]}, {"decay": "x"}):
        with pytest.raises(CompositionError, match=r"\[0, 1\]|decay"):
            beta_schedule(bad, 2)
    with pytest.raises(CompositionError, match="one β per round"):
        beta_schedule({"values": [0.5]}, 2)


class _GlobalRNGExpert:
    """Draws from numpy's global RNG, which no simulator copy carries."""

    def __init__(self, inner):
        self.inner = inner

    def act(self, env):
        return self.inner.act(env) + np.random.uniform(-0.5, 0.5, 2)


class _LockExpert(_GlobalRNGExpert):
    """Holds a lock: it cannot be deep-copied."""

    def __init__(self, inner):
        import threading

        super().__init__(inner)
        self.lock = threading.Lock()

    def act(self, env):
        return self.inner.act(env)


_REAL: list = []


class _RealEnvExpert(_GlobalRNGExpert):
    """Steps the real env it found at reset (a module-level reference), not the one handed."""

    def act(self, env):
        _REAL[0].unwrapped.step(np.zeros(2, np.float32))
        return self.inner.act(env)


@pytest.mark.parametrize(
    ("cls", "match"),
    [
        (_GlobalRNGExpert, "differ"),
        (_LockExpert, "cannot be copied"),
        (_RealEnvExpert, "moved the real env"),
    ],
)
def test_an_expert_that_cannot_label_from_a_copied_state_is_refused(cls, match):
    env = make_env("cut_in", render=False)
    try:
        env.reset(seed=0)
        inner = make_expert(env)
        inner.reset(env)
        check_relabel(env, inner, HORIZON)  # drivelab's own expert passes
        _REAL[:] = [env]
        with pytest.raises(RelabelError, match=match):
            check_relabel(env, cls(inner), HORIZON)
    finally:
        env.close()


def _relabelled_dataset(root: Path, student: Path) -> Path:
    """One DAgger round's dataset: two student episodes (β = 0.5) on disk with a manifest."""
    manifest = Manifest(
        root=root,
        image_size=(64, 64),
        bev_size=(64, 64),
        horizon=HORIZON,
        val_fraction=0.0,
        collection={"relabel": {"method": "dagger", "round": 1, "beta": 0.5}},
    )
    for scenario, seed in (("cut_in", 3), ("overtake", 1)):
        arrays, meta = run_dagger_episode(scenario, seed, _settings(student, 0.5))
        info = write_episode(root, meta["episode_id"], arrays, meta)
        manifest.add({**meta, "path": info.path, "sha256": info.sha256, "size": info.size})
    manifest.save()
    return root


def test_relabelled_episodes_train_on_their_stored_labels(student, tmp_path):
    root = _relabelled_dataset(tmp_path / "round-1", student)
    spec = SPEC
    source = EpisodeSource(root, spec)
    windows = source.dataset("train")
    m = Manifest.load(root)
    assert len(source.shard_paths("train")) == len(m.records)  # failed episodes train too
    import h5py

    expected = 0
    for path in source.shard_paths("train"):
        with h5py.File(path) as h5:
            keep = h5["labelled"][...] & h5["label_mask"][...].all(axis=1)
            expected += int(keep.sum())
    assert len(windows) == expected > 0
    for i in range(0, len(windows), 7):
        episode, t = windows.locate(i)
        assert t % 5 == 0
        item = windows[i]
        with h5py.File(windows.paths[episode]) as h5:
            np.testing.assert_array_equal(item["waypoints"].numpy(), h5["label_waypoints"][t])
            assert bool(item["waypoint_mask"].all())
    chunks = source.chunks("train", length=8)
    assert chunks.num_windows == len(windows)
    chunk = chunks[0]
    episode = chunk["episode"]
    with h5py.File(windows.paths[episode]) as h5:
        first = chunk["step"][chunk["window_pos"]]
        np.testing.assert_array_equal(chunk["waypoints"], h5["label_waypoints"][first])


def test_extra_roots_aggregate_and_are_checked(student, tmp_path):
    """The offline dataset plus a round: one source, windows of both; a root twice refused."""
    root = _relabelled_dataset(tmp_path / "round-1", student)
    spec = SPEC
    alone = len(EpisodeSource(root, spec).dataset("train"))
    copy = tmp_path / "round-2"
    shutil.copytree(root, copy)
    both = EpisodeSource(root, spec, extra_roots=[copy])
    assert len(both.dataset("train")) == 2 * alone
    assert "1 more datasets" in both.describe()
    with pytest.raises(Exception, match="repeats a dataset"):
        EpisodeSource(root, spec, extra_roots=[root])


def _dagger(root: Path, *extra: str, timeout: float = 900, run=run_cli):
    return run(
        [
            "-m",
            "drivelab.dagger",
            "scale=smoke",
            "collect.scenarios=[cut_in]",
            "eval.scenarios=[cut_in]",
            "dagger.scenarios=[cut_in]",
            "dagger.rounds=1",
            "workers=1",
            "eval.gifs_per_scenario=0",
            f"paths.root_dir={root}",
            f"hydra.run.dir={root}/hydra",
            *extra,
        ],
        cwd=root,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def dagger_run(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("dagger")
    proc = _dagger(root)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return root


def test_dagger_rounds_end_to_end(dagger_run):
    run = dagger_run / "outputs" / "dagger" / "smoke-default-seed0"
    summary = read_json(run / "dagger.json")
    rows = summary["rounds"]
    assert [r["round"] for r in rows] == [0, 1] and rows[1]["beta"] == 0.5
    assert rows[1]["round_labelled_frames"] > 0
    assert (
        rows[1]["labelled_frames_total"]
        == rows[0]["labelled_frames_total"] + (rows[1]["round_labelled_frames"])
    )
    assert rows[1]["rollout/label_over_sim_step"] > 1  # a shadow rollout is 20 steps
    for r in rows:
        assert 0 <= r["driving_score"] <= 100
    m = read_json(run / "round-1" / "data" / "manifest.json")
    relabel = m["collection"]["relabel"]
    assert relabel["round"] == 1 and relabel["beta"] == 0.5 and len(relabel["student_sha256"]) == 64
    assert [e["episode_id"] for e in m["episodes"]] == ["cut_in-200000"]
    metrics = read_json(run / "round-1" / "train" / "metrics.json")
    assert "1 more datasets" in metrics["data"]
    assert (run / "dagger.md").is_file() and (run / "dagger.png").stat().st_size > 1000
    assert (run / "round-1" / "eval.json").is_file()


@pytest.mark.slow
def test_dagger_resumes_redoes_only_what_is_missing_and_refuses_another_config(dagger_run):
    run = dagger_run / "outputs" / "dagger" / "smoke-default-seed0"
    shard = next((run / "round-1" / "data" / "shards").rglob("*.h5"))
    shard.write_bytes(shard.read_bytes()[:1000])  # a killed write / corrupt file
    proc = _dagger(dagger_run)
    assert proc.returncode == 0, proc.stderr[-4000:]
    log = proc.stdout + proc.stderr
    # the corrupt episode is driven again (the same seed and β draws), nothing else is
    assert "1 on disk, 1 to drive" in log or "0 on disk, 1 to drive" in log
    assert log.count("trained already") == 2 and log.count("evaluated already") == 2
    assert not Manifest.load(run / "round-1" / "data").verify(deep=True)
    proc = _dagger(dagger_run, "dagger.beta.decay=0.25")
    assert proc.returncode == 2
    assert "smoke-default-seed0" in proc.stderr and "dagger.name=" in proc.stderr


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("dagger.rounds=0", "dagger.rounds=0"),
        ("dagger.beta.decay=1.5", r"\[0, 1\]"),
        ("dagger.beta.values=[0.5,-1]", "one β per round"),
        ("dagger.retrain=sometimes", "finetune"),
        ("dagger.first_seed=100000", "overlap eval"),
    ],
)
def test_bad_dagger_settings_exit_2_before_anything_runs(tmp_path, override, match, run_here):
    proc = _dagger(tmp_path, override, timeout=120, run=run_here)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert not (tmp_path / "data").exists() and not (tmp_path / "outputs" / "dagger").exists()
    import re

    assert re.search(match, proc.stderr), proc.stderr[-2000:]


@pytest.mark.slow  # ~4 min on 2 cores: four smoke DAgger runs of 3 rounds, then the report
def test_dagger_study_runs_and_reports_rounds_paired_with_offline(tmp_path):
    from drivelab.testing import REPO

    env = {"DRIVELAB_ROOT": str(tmp_path)}
    only = ["collect.scenarios=[cut_in]"]
    for more in ([], ["+collect.randomize=declared", "data.root=data/expert-smoke-randomized"]):
        proc = run_cli(
            ["-m", "drivelab.collect", "scale=smoke", *only, *more], cwd=tmp_path, env=env
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
    proc = run_cli(
        [
            "-m",
            "drivelab.dagger",
            "--config-dir",
            str(REPO / "sweeps"),
            "--config-name",
            "dagger_study",
            "scale=smoke",
            "logger=csv",
            "hydra.sweeper.params.seed=0",
            *only,
            "eval.scenarios=[cut_in]",
            "dagger.scenarios=[cut_in]",
        ],
        cwd=tmp_path,
        env=env,
        timeout=1500,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    runs = tmp_path / "outputs" / "sweeps" / "dagger_study-smoke"
    result = read_json(runs / "tex_drive" / "traffic_None" / "seed_0" / "result.json")
    assert set(result["variants"]) == {"round_1", "round_2"}
    assert [r["round"] for r in result["dagger"]] == [0, 1, 2]
    # every round trains from scratch on the same budget (windows_budget / batch size steps:
    # equal training windows once batches are full, as at small; smoke's tiny offline data
    # fills fewer chunk windows per batch)
    assert {r["train_steps"] for r in result["dagger"]} == {8}
    proc = run_cli(
        ["-m", "drivelab.report", str(REPO / "sweeps" / "dagger_study.yaml"), "--scale", "smoke"],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    import pandas as pd

    for table in ("tex_drive", "plain"):
        df = pd.read_csv(tmp_path / "results" / "dagger_study" / f"{table}.csv")
        assert list(df["data"]) == [
            "offline (round 0)",
            "offline + randomised traffic",
            "DAgger round 1",
            "DAgger round 2",
            "DAgger round 2 + randomised traffic",
        ]
        assert df["ds_mean"].notna().all()
        # rounds add expert-labelled frames at equal training windows
        frames = df["expert_labelled_frames_mean"]
        assert frames[3] > frames[2] > frames[0] and df["train_windows_mean"].notna().all()
        abilities = pd.read_csv(tmp_path / "results" / "dagger_study" / f"{table}_abilities.csv")
        assert len(abilities) == 5 and abilities["emergency_brake"].notna().all()
