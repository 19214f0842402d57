"""The config hash (drivelab.runs.config_hash) that decides whether a study job re-runs:
pinned, so that a change to it or to conf/ that would re-run every finished study fails here
first and is made on purpose (drivelab.runs.CONFIG_HASH_VERSION says how)."""

from __future__ import annotations

from omegaconf import OmegaConf

from drivelab.config import compose
from drivelab.runs import ADDED_AT_DEFAULT, CONFIG_HASH_VERSION, NON_RESULT_KEYS, config_hash

#: config_hash of the literal config below, at CONFIG_HASH_VERSION 1
LITERAL_HASH = "2d5b795c2051"
#: config_hash of the job config of `python -m drivelab.train scale=smoke data=synthetic`
COMPOSED_HASH = "4a3b02914caa"


def _literal() -> dict:
    return {
        "seed": 0,
        "windows_budget": 640,
        "model": {"width": 32, "lr": 1e-3, "w2": "${model.width}"},
        "data": {"batching": "chunks"},
        "workers": 3,
        "paths": {"root_dir": "/x"},
        "hydra": {"a": 1},
    }


def test_the_hash_of_a_known_config_is_pinned():
    """A different value here means every finished study job would run again: bump
    CONFIG_HASH_VERSION on purpose (its comment) and pin the new values, or undo the change."""
    assert CONFIG_HASH_VERSION == 1
    assert config_hash(OmegaConf.create(_literal())) == LITERAL_HASH


def test_the_hash_follows_values_and_not_the_keys_that_do_not_change_results():
    base = config_hash(OmegaConf.create(_literal()))
    for key in ("workers", "paths", "hydra"):
        assert key in NON_RESULT_KEYS
        changed = _literal()
        changed[key] = {"something": "else"}
        assert config_hash(OmegaConf.create(changed)) == base, key
    resolved = _literal()
    resolved["model"]["w2"] = 32  # an interpolation is hashed as its value
    assert config_hash(OmegaConf.create(resolved)) == base
    for change in ({"seed": 1}, {"model": {"width": 32, "lr": 1e-3, "w2": 33}}):
        assert config_hash(OmegaConf.create({**_literal(), **change})) != base, change
    renamed = _literal()
    renamed["data"] = {"batch_mode": renamed["data"].pop("batching")}
    assert config_hash(OmegaConf.create(renamed)) != base  # a rename re-runs: see the version


def test_the_hash_of_a_composed_config_is_pinned(tmp_path):
    """conf/'s key names and values at scale=smoke, data=synthetic: a rename or a moved key in
    conf/ fails here (bump CONFIG_HASH_VERSION with it); a changed value there updates the pin."""
    from hydra.core.hydra_config import HydraConfig

    cfg = compose(["scale=smoke", "data=synthetic"], return_hydra_config=True)
    with_runtime = cfg.copy()
    OmegaConf.update(with_runtime, "hydra.runtime.output_dir", str(tmp_path))
    HydraConfig.instance().set_config(with_runtime)
    try:
        job = cfg.copy()
        OmegaConf.set_struct(job, False)
        del job["hydra"]
        assert config_hash(job) == COMPOSED_HASH
    finally:
        HydraConfig.instance().cfg = None


def test_keys_added_at_their_default_leave_the_hash_alone():
    """model.compile=false and trainer.precision=32-true (added after studies ran) hash as
    the configs without them; any other value changes the hash."""

    def config(added=None):
        literal = {**_literal(), "trainer": {"max_steps": 10}}
        for (node, key), value in (added or {}).items():
            literal[node][key] = value
        return OmegaConf.create(literal)

    base = config_hash(config())
    for node, key, default in ADDED_AT_DEFAULT:
        assert config_hash(config({(node, key): default})) == base, key
        other = "bf16-mixed" if key == "precision" else True
        assert config_hash(config({(node, key): other})) != base, key
