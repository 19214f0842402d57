"""Multi-stage training in one config (docs/architecture.md: a two-stage recipe is one
pipeline config whose second stage starts from the first stage's checkpoint).

``stages`` maps a stage name to what changes in it; stages run in the listed order::

    stages:
      pretrain:
        shared: true                  # cached across jobs by its own config hash
        overrides: {data.source.use: [target, synth], seed: 0}
      posttrain:
        init_from: pretrain           # starts from that stage's final weights
        overrides: {data.source.target_share: 1.0}

Each stage is the job's config with ``overrides`` applied (dotted keys; interpolations of
the base config follow them) and trains in its own run dir: ``<run dir>/<stage>``, or, for
a ``shared`` stage, ``<paths.log_dir>/stages/<stage>-<hash>`` where the hash covers the
stage's resolved config without ``stage_inputs`` (top-level nodes that only feed
interpolations, such as a study's swept source lists) -- so the post-training seeds and
variants of a study reuse one pre-training, as Open X-AV Sec. 3.2 does ("a single seed for
pre-training and three seeds for post-training"). A file lock makes concurrent jobs wait
for one shared stage instead of training it twice. A stage whose ``metrics.json`` matches
its hash is skipped; a killed stage resumes from its ``last.ckpt``
(:func:`drivelab.commands.train.run`). ``init_from`` hands the previous stage's ``last.ckpt`` (the
end of its schedule) to :func:`drivelab.commands.train.fit` as ``init_from``: weights only, a fresh
optimiser and schedule.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from drivelab.commands import train as tr
from drivelab.errors import CompositionError
from drivelab.runs import NON_RESULT_KEYS, config_hash, read_json

log = logging.getLogger("drivelab.stages")
STAGE_KEYS = ("overrides", "shared", "init_from")


def stage_names(cfg: DictConfig) -> list[str]:
    """The configured stages in order; a CompositionError for malformed ones."""
    stages = cfg.get("stages") or {}
    names = list(stages)
    for i, name in enumerate(names):
        node = stages[name] or {}
        unknown = sorted(set(node) - set(STAGE_KEYS))
        if unknown:
            raise CompositionError(
                f"stages.{name} has unknown keys {unknown}; a stage takes {list(STAGE_KEYS)}."
            )
        src = node.get("init_from")
        if src is not None and src not in names[:i]:
            raise CompositionError(
                f"stages.{name}.init_from={src!r} must name an earlier "
                f"stage (stages so far: {names[:i]})."
            )
    return names


def stage_config(cfg: DictConfig, name: str, run_dir: Path) -> DictConfig:
    """The job's config with stage ``name``'s overrides; ``stages`` removed."""
    node = cfg.stages[name] or {}
    overrides = OmegaConf.to_container(node.get("overrides") or {}, resolve=True)
    base = OmegaConf.to_container(cfg, resolve=False)
    assert isinstance(base, dict) and isinstance(overrides, dict)
    base.pop("stages", None)
    out = OmegaConf.create(base)
    for key, value in overrides.items():
        if OmegaConf.select(out, key, default="__missing__") == "__missing__":
            raise CompositionError(
                f"stages.{name}.overrides names {key}, which is not a key of "
                f"the config: check its spelling."
            )
        OmegaConf.update(out, key, value, merge=False)
    out.paths.output_dir = str(stage_dir(cfg, name, out, run_dir))
    # resolved, without the stage inputs: the stage's config hash is then the same in every
    # job that shares it (drivelab.commands.train checks it before resuming)
    resolved = OmegaConf.to_container(out, resolve=True)
    assert isinstance(resolved, dict)
    for key in cfg.get("stage_inputs") or []:
        resolved.pop(str(key), None)
    resolved.pop("stage_inputs", None)
    return OmegaConf.create(resolved)


def stage_hash(stage_cfg: DictConfig, ignore: list[str]) -> str:
    """sha256 (12 hex) of the resolved stage config without the non-result keys, its output
    dir and ``ignore`` (the ``stage_inputs``)."""
    container = OmegaConf.to_container(stage_cfg, resolve=True)
    assert isinstance(container, dict)
    kept = {
        k: v
        for k, v in container.items()
        if k not in NON_RESULT_KEYS and k not in ignore and k != "init_from"
    }
    return hashlib.sha256(json.dumps(kept, sort_keys=True, default=str).encode()).hexdigest()[:12]


def stage_dir(cfg: DictConfig, name: str, stage_cfg: DictConfig, run_dir: Path) -> Path:
    node = cfg.stages[name] or {}
    if not node.get("shared", False):
        return run_dir / name
    ignore = [str(k) for k in (cfg.get("stage_inputs") or [])]
    return Path(cfg.paths.log_dir) / "stages" / f"{name}-{stage_hash(stage_cfg, ignore)}"


@contextmanager
def _locked(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)  # another job training this stage: wait for it
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def run_stages(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Train every stage in order; returns ``{stage: {"dir", "metrics"}}`` (the last stage's
    checkpoints are what the pipeline evaluates)."""
    done: dict[str, Any] = {}
    for name in stage_names(cfg):
        scfg = stage_config(cfg, name, run_dir)
        sdir = Path(scfg.paths.output_dir)
        src = (cfg.stages[name] or {}).get("init_from")
        if src is not None:
            init = Path(done[src]["dir"]) / "checkpoints" / "last.ckpt"
            OmegaConf.update(scfg, "init_from", str(init), force_add=True)
        with _locked(sdir.with_name(sdir.name + ".lock")):
            metrics = read_json(sdir / "metrics.json")
            if metrics and metrics.get("config_hash") == config_hash(scfg):
                log.info("stage %s: done in %s, skipping", name, sdir)
            else:
                log.info("stage %s: training in %s%s", name, sdir, f" from {src}" if src else "")
                tr.run(scfg, run_dir=sdir)
                metrics = read_json(sdir / "metrics.json")
        done[name] = {"dir": str(sdir), "metrics": metrics or {}}
    return done
