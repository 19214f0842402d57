"""``python -m drivelab.collect expert=checkpoint ckpt=...``: a trained policy as the expert.

A tiny SAC policy is trained in-process at smoke scale (as ``python -m drivelab.rl`` does),
then two overtake episodes are collected with it. The shards must be the rule expert's
format and load through the data module, the stored actions must be the policy's own (the
episode driven again), the manifest must name the expert, and a resumed collection must ask
for the same one; a bad ``ckpt`` fails before any episode runs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from drivelab.errors import DataError, DrivelabError
from drivelab.testing import cli_runner

#: the collection both experts use here: overtake seeds 0 (train) and 1 (val at smoke's 0.34)
COLLECT = ("scale=smoke", "data=expert", "collect.scenarios=[overtake]", "workers=1")


def _cfg(root: Path, name: str, *overrides: str):
    from drivelab.config import compose

    return compose([*COLLECT, f"paths.root_dir={root}", f"data.root={root / name}", *overrides])


def _checkpoint(ckpt: Path) -> tuple[str, ...]:
    return ("+expert=checkpoint", f"+ckpt={ckpt}")


@pytest.fixture(scope="module")
def policy(tmp_path_factory) -> Path:
    """checkpoints/last.ckpt of a smoke SAC run on overtake (60 env steps, a few dozen updates)."""
    from hydra.core.hydra_config import HydraConfig

    from drivelab.commands.rl import fit
    from drivelab.config import compose

    tmp = tmp_path_factory.mktemp("sac")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp)
        mp.delenv("DRIVELAB_ROOT", raising=False)
        cfg = compose(
            [
                f"paths.root_dir={tmp}",
                f"paths.output_dir={tmp / 'run'}",
                "scale=smoke",
                "logger=csv",
                "env.scenarios=[overtake]",
                "workers=1",
                "rl.asynchronous=false",
                "rl.env_steps=60",
                "rl.learning_starts=16",
                "evaluate=false",
            ],
            config_name="rl",
            return_hydra_config=True,
        )
        HydraConfig().set_config(cfg)
        try:
            fit(cfg, tmp / "run")
        finally:
            HydraConfig.instance().cfg = None
    ckpt = tmp / "run" / "checkpoints" / "last.ckpt"
    assert ckpt.is_file()
    return ckpt


@pytest.fixture(scope="module")
def data(policy, tmp_path_factory) -> dict[str, Path]:
    """Two datasets under one root: ``sac`` (the policy, 2 episodes), ``rule`` (1 episode)."""
    from drivelab.commands.collect import collect

    root = tmp_path_factory.mktemp("collect")
    collect(_cfg(root, "sac", "collect.episodes_per_scenario=2", *_checkpoint(policy)))
    collect(_cfg(root, "rule", "collect.episodes_per_scenario=1"))
    return {"root": root, "sac": root / "sac", "rule": root / "rule", "ckpt": policy}


def _manifest(root: Path) -> dict:
    import json

    return json.loads((root / "manifest.json").read_text())


def test_manifest_records_the_checkpoint_expert(data):
    from drivelab.data.shards import sha256_file

    sac, rule = _manifest(data["sac"]), _manifest(data["rule"])
    assert sac["collection"]["expert"] == {
        "kind": "checkpoint",
        "ckpt": str(data["ckpt"].resolve()),
        "sha256": sha256_file(data["ckpt"]),
        "planner": "sac",
        "scenarios": ["overtake"],
    }
    assert "expert" not in rule["collection"]  # the rule expert: the manifest as it was
    without = {k: v for k, v in sac["collection"].items() if k != "expert"}
    assert without == rule["collection"]
    assert [e["episode_id"] for e in sac["episodes"]] == ["overtake-00000", "overtake-00001"]


def test_shards_have_the_rule_experts_fields_and_load_for_training(data):
    from hydra.utils import instantiate

    from drivelab.data.shards import read_episode, verify_shard

    sac, rule = _manifest(data["sac"]), _manifest(data["rule"])
    ours, _ = read_episode(data["sac"] / sac["episodes"][0]["shard"])
    theirs, _ = read_episode(data["rule"] / rule["episodes"][0]["shard"])
    assert sorted(ours) == sorted(theirs)
    for key in theirs:
        assert ours[key].dtype == theirs[key].dtype and ours[key].shape[1:] == theirs[key].shape[1:]
    for e in sac["episodes"]:
        verify_shard(data["sac"] / e["shard"], e["sha256"], read_data=True)
    # the default data module reads it (failed episodes too: a policy this small crashes)
    cfg = _cfg(data["root"], "sac", "data.num_workers=0", "data.source.include_failed=true")
    dm = instantiate(cfg.data)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["chunk"]["image"].shape[-2:] == (32, 32) and len(batch["waypoints"]) > 0
    assert torch.isfinite(batch["waypoints"]).all()
    assert len(dm.val_dataloader()) > 0


def test_stored_actions_are_the_policys_own(data):
    """Episode 0 driven again by the evaluator's agent for the checkpoint, with the same
    collection noise: every stored action and noise flag is what the policy did."""
    from drivelab.data.shards import read_episode
    from drivelab.eval.rollout import build_agent
    from drivelab.sim.noise import ActionNoise
    from drivelab.sim.suite import make_env

    m = _manifest(data["sac"])
    arrays, _ = read_episode(data["sac"] / m["episodes"][0]["shard"], ("action", "perturbed"))
    agent = build_agent("checkpoint", {"controller": {}, "ckpt": str(data["ckpt"])})
    noise = ActionNoise(**m["collection"]["noise"])
    noise.reset("overtake", 0)
    env = make_env("overtake")
    try:
        env.reset(seed=0)
        agent.reset(env)
        actions, flags = [], []
        for _ in range(len(arrays["action"])):
            action = np.asarray(agent.act(env, {}), np.float32)
            executed, perturbed = noise(action)
            actions.append(action)
            flags.append(perturbed)
            env.step(executed)
    finally:
        env.close()
    np.testing.assert_array_equal(np.stack(actions), arrays["action"])
    np.testing.assert_array_equal(np.asarray(flags), arrays["perturbed"])
    assert np.abs(arrays["action"]).max() > 0  # the policy's, not the zero action


def test_a_resumed_collection_must_ask_for_the_same_expert(data, tmp_path):
    from drivelab.commands.collect import collect

    root = data["root"]
    again = collect(
        _cfg(root, "sac", "collect.episodes_per_scenario=2", *_checkpoint(data["ckpt"]))
    )
    assert again["collected_now"] == 0
    with pytest.raises(DataError, match="collected by checkpoint .* rule-based expert"):
        collect(_cfg(root, "sac", "collect.episodes_per_scenario=2"))  # as the pipeline would
    with pytest.raises(DataError, match="collected by the rule-based expert .* checkpoint"):
        collect(_cfg(root, "rule", "collect.episodes_per_scenario=1", *_checkpoint(data["ckpt"])))
    # other weights at the same kind: another expert
    ckpt = torch.load(data["ckpt"], weights_only=True)
    name = next(k for k, v in ckpt["state_dict"].items() if v.is_floating_point())
    ckpt["state_dict"][name] = ckpt["state_dict"][name] + 1.0
    torch.save(ckpt, tmp_path / "other.ckpt")
    with pytest.raises(DataError, match="mixing two experts"):
        collect(
            _cfg(
                root,
                "sac",
                "collect.episodes_per_scenario=2",
                *_checkpoint(tmp_path / "other.ckpt"),
            )
        )


def test_a_recurrent_agent_is_reset_each_episode_and_sees_its_camera(data, monkeypatch):
    """An agent that keeps a state per episode and needs an observation (the evaluator's
    contract): reset before each episode's first act, fed the top-down frame."""
    from drivelab.commands.collect import collect
    from drivelab.data.shards import read_episode
    from drivelab.eval import rollout

    agents = []

    class Recurrent:
        needs_observation, spec = True, None

        def __init__(self):
            self.h = None
            agents.append(self)

        def reset(self, env):
            self.h = 0

        def act(self, env, record):
            assert record["image"].shape == (3, 32, 32) and record["image"].any()
            self.h += 1  # fails (None + 1) unless reset ran first
            return np.array([0.01 * self.h, 1.0], np.float32)  # off the road within steps

    monkeypatch.setattr(rollout, "build_agent", lambda kind, settings: Recurrent())
    root = data["root"]
    collect(
        _cfg(
            root,
            "fake",
            "collect.scenarios=[cut_in]",
            "collect.episodes_per_scenario=2",
            "collect.noise.episode_fraction=0",
            *_checkpoint(data["ckpt"]),
        )
    )
    m = _manifest(root / "fake")
    assert len(agents) == 2 and len(m["episodes"]) == 2
    for e in m["episodes"]:
        arrays, _ = read_episode(root / "fake" / e["shard"], ("action",))
        steps = np.arange(1, len(arrays["action"]) + 1, dtype=np.float32)
        np.testing.assert_allclose(arrays["action"][:, 0], 0.01 * steps, rtol=1e-6)


@pytest.mark.parametrize(
    "args, message",
    [
        (("expert=checkpoint", "ckpt=MISSING"), "does not exist: pass the path of a .ckpt"),
        (("expert=checkpoint", "ckpt=BAD"), "cannot be read safely"),
        (("expert=checkpoint",), "expert=checkpoint needs ckpt=PATH"),
        (("ckpt=BAD",), "add expert=checkpoint"),
    ],
)
def test_cli_refuses_a_bad_checkpoint_before_collecting(
    tmp_path, monkeypatch, capfd, args, message
):
    from drivelab.commands.collect import main

    (tmp_path / "bad.ckpt").write_bytes(b"not a checkpoint")
    args = tuple(
        a.replace("MISSING", str(tmp_path / "none.ckpt")).replace("BAD", str(tmp_path / "bad.ckpt"))
        for a in args
    )
    with cli_runner(monkeypatch, capfd) as run:
        code, out = run(
            main,
            *COLLECT,
            f"paths.root_dir={tmp_path}",
            f"data.root={tmp_path / 'data'}",
            f"hydra.run.dir={tmp_path / 'run'}",
            *args,
        )
    assert code == 2, out[-2000:]
    assert message in out and "Traceback" not in out
    assert not (tmp_path / "data").exists()  # nothing collected, no manifest


def test_an_imitation_checkpoint_is_refused(tmp_path):
    """expert=checkpoint drives a policy; an imitation model's checkpoint is named as such."""
    from omegaconf import OmegaConf

    from drivelab.commands.collect import expert_meta
    from drivelab.training.imitation import ImitationModule

    cfg = _cfg(tmp_path, "data")
    hp = {
        "model": OmegaConf.to_container(cfg.model, resolve=True),
        "spec": OmegaConf.to_container(cfg.data.spec, resolve=True),
        "optimizer": {},
    }
    module = ImitationModule(**hp)
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": hp}, tmp_path / "il.ckpt")
    with pytest.raises(DataError, match="is an imitation model"):
        expert_meta(_cfg(tmp_path, "data", *_checkpoint(tmp_path / "il.ckpt")))
    with pytest.raises(DrivelabError, match="expert.kind=dagger is unknown"):
        expert_meta(_cfg(tmp_path, "data", "+expert=checkpoint", "expert.kind=dagger"))


@pytest.mark.slow  # > 10 s: trains the default imitation model
def test_the_default_model_trains_on_the_policys_data(data, tmp_path):
    """python -m drivelab.train on the checkpoint-collected dataset, as on the rule expert's."""
    from conftest import read_json, run_cli

    run_dir = tmp_path / "train"
    proc = run_cli(
        [
            "-m",
            "drivelab.train",
            "scale=smoke",
            "data=expert",
            "logger=csv",
            "trainer.max_epochs=1",
            f"paths.root_dir={data['root']}",
            f"data.root={data['sac']}",
            "data.source.include_failed=true",
            f"hydra.run.dir={run_dir}",
        ],
        cwd=data["root"],
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = read_json(run_dir / "metrics.json")
    assert "expert data" in metrics["data"] and metrics["val/ade"] > 0
    assert (run_dir / "checkpoints" / "last.ckpt").is_file()
