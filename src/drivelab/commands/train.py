"""``python -m drivelab.train [hydra overrides]``: compose, check, train, write metrics.json.

The run dir (``hydra.run.dir``) gets ``status.json`` at once, ``checkpoints/last.ckpt`` and
``best.ckpt`` while training, and ``metrics.json`` (final validation metrics, seed,
config_hash, git_rev, wall_time_s) only when the run succeeded. A config error exits
non-zero before training with one paragraph, not a stack of Hydra internals. Started
again in the same run dir, a killed run resumes from ``last.ckpt``.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from rich.console import Console
from rich.table import Table

from drivelab.config.checks import check_config
from drivelab.config.cli import hydra_entry
from drivelab.errors import CompositionError, DivergenceError, DrivelabError
from drivelab.runs import config_hash, git_revision, is_rank_zero, run_status, write_json_atomic
from drivelab.training.trainer import build_trainer, finish_loggers, instantiate_node

log = logging.getLogger("drivelab.train")


class _DropTips(logging.Filter):
    """Lightning's advertising 'Tip' lines carry no information about the run."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "Tip:" not in record.getMessage()


def quiet_lightning() -> None:
    """One copy of each Lightning log line: through Hydra's handlers (console + train.log).
    Public (docs/plugin-api.md): a plugin's own Lightning command calls it too."""
    # local (import cost): Lightning takes seconds; `--help`, and the rl and stages commands
    # (they import this module) until they train, do not pay for it
    import lightning  # noqa: F401 - its __init__ adds a console handler of its own

    logging.getLogger("lightning").handlers.clear()
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        logging.getLogger(name).addFilter(_DropTips())


def _summary(lit: Any, dm: Any, cfg: DictConfig, run_dir: Path) -> None:
    table = Table(title=f"drivelab run ({cfg.get('scale_name', '?')} scale)", show_header=True)
    table.add_column("part")
    table.add_column("plugin / setting")
    table.add_column("parameters", justify="right")
    for kind in ("encoder", "temporal", "planner"):
        module = getattr(lit.model, kind)
        n = sum(p.numel() for p in module.parameters())
        table.add_row(kind, module.plugin_name, f"{n:,}")
    table.add_row(
        "losses",
        ", ".join(f"{n} x{w:g}" for n, w in zip(lit.losses.names, lit.losses.weights, strict=True)),
        "",
    )
    table.add_row("data", dm.describe(), "")
    table.add_row("run dir", str(run_dir), "")
    Console(stderr=True).print(table)


def _init_weights(lit: Any, path: str) -> None:
    """Start from another run's weights (``init_from``: a stage's ``last.ckpt``): every
    parameter and buffer whose name and shape match is copied, the rest keep their
    initialisation and are listed; optimiser and schedule start fresh."""
    # local (import cost): Lightning, as in quiet_lightning
    from drivelab.training.checkpoint import load_checkpoint

    state = load_checkpoint(path)["state_dict"]
    own = lit.state_dict()
    taken = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    if not taken:
        raise CompositionError(
            f"init_from={path} shares no parameter with this model: it is a "
            f"checkpoint of another architecture."
        )
    lit.load_state_dict(taken, strict=False)
    fresh = sorted(set(own) - set(taken))
    log.info(
        "initialised %d of %d tensors from %s%s",
        len(taken),
        len(own),
        path,
        f" (new: {', '.join(fresh[:6])}{' ...' if len(fresh) > 6 else ''})" if fresh else "",
    )


def _check_finite_metrics(metrics: dict[str, float]) -> None:
    """A final validation metric that is NaN or infinite fails the run (no metrics.json a
    sweep report would rank)."""
    bad = {k: v for k, v in metrics.items() if not math.isfinite(v)}
    if bad:
        raise DivergenceError(
            f"The final validation metrics are not finite: "
            f"{', '.join(f'{k} = {v}' for k, v in sorted(bad.items()))}. The model diverged "
            f"without a non-finite training loss: lower model.optimizer.lr, or check the "
            f"validation data for NaN/inf values."
        )


def _resume_checkpoint(run_dir: Path) -> Path:
    """What a restarted run resumes from: ``checkpoints/last.ckpt`` (every epoch end), or,
    where newer, the checkpoint Lightning's SLURM environment saved when SLURM signalled the
    job before requeueing it (``hpc_ckpt_<n>.ckpt`` in the run dir), so a requeued job goes
    on from the step it was stopped at (docs/scaling.md)."""
    last = run_dir / "checkpoints" / "last.ckpt"
    hpc = sorted(
        (p for p in run_dir.glob("hpc_ckpt_*.ckpt") if p.stem[9:].isdigit()),
        key=lambda p: int(p.stem[9:]),
    )  # Lightning numbers them 1, 2, ...
    if hpc and (not last.is_file() or hpc[-1].stat().st_mtime > last.stat().st_mtime):
        return hpc[-1]
    return last


def _drop_hpc_checkpoints(trainer: Any, run_dir: Path) -> None:
    """Delete the SLURM requeue checkpoints once training has finished: ``last.ckpt`` holds
    the final state, and under SLURM Lightning's ``validate()`` would restore the newest of
    them instead of validating the trained weights."""
    if trainer.is_global_zero:
        for path in run_dir.glob("hpc_ckpt_*.ckpt"):
            path.unlink(missing_ok=True)
    trainer.strategy.barrier("drivelab_drop_hpc_checkpoints")


def start_run(cfg: DictConfig) -> None:
    """What every training command does first: quiet Lightning, torch threads, the seed."""
    # local (import cost): Lightning and torch, as in quiet_lightning
    import lightning as L
    import torch

    quiet_lightning()
    if cfg.get("torch_threads"):
        torch.set_num_threads(int(cfg.torch_threads))
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)


def resume_path(cfg: DictConfig, last: Path) -> str | None:
    """``last`` when the run resumes (``resume``, the file exists), checked readable first."""
    if not (cfg.get("resume", True) and last.is_file()):
        return None
    # local (import cost): Lightning, as in quiet_lightning
    from drivelab.training.checkpoint import verify_checkpoint

    verify_checkpoint(last)
    log.info("Resuming from %s", last)
    return str(last)


def fit(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Build everything, check it, train, validate; return the metrics.json content."""
    # local (import cost): Lightning, as in quiet_lightning
    from drivelab.training.imitation import ImitationModule

    started = time.perf_counter()
    start_run(cfg)

    dm = instantiate_node(cfg.data, "data")
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    assert isinstance(model_cfg, dict)
    lit = ImitationModule.from_config(model_cfg, dm.spec, optimizer=model_cfg.get("optimizer", {}))
    if "synthetic" in dm.describe():
        log.warning(
            "Training on synthetic TEST data generated in code (data=synthetic), not on expert "
            "driving: numbers from this run say the pipeline works, not how well a model drives. "
            "The expert dataset is data=expert (the default; `make collect`)."
        )
    trainer, loggers = build_trainer(cfg, run_dir, lit)
    if is_rank_zero():
        _summary(lit, dm, cfg, run_dir)

    ckpt_path = resume_path(cfg, _resume_checkpoint(run_dir))
    if ckpt_path is None and cfg.get("init_from"):
        _init_weights(lit, str(cfg.init_from))
    trainer.fit(lit, datamodule=dm, ckpt_path=ckpt_path)
    _drop_hpc_checkpoints(trainer, run_dir)
    results = trainer.validate(lit, datamodule=dm, verbose=False)
    metrics = {k: float(v) for k, v in (results[0] if results else {}).items()}
    _check_finite_metrics(metrics)
    finish_loggers(loggers)
    train_set = dm._datasets.get("train")
    per_epoch = int(getattr(train_set, "num_windows", None) or len(train_set or ()))
    wall = time.perf_counter() - started
    return {
        **metrics,
        "seed": int(cfg.seed),
        "epochs": int(trainer.current_epoch),
        "batching": dm.batching,
        "train_windows_per_epoch": per_epoch,
        "train_windows_seen": int(lit.windows_seen),
        "steps": int(trainer.global_step),
        "wall_time_s": round(wall, 3),
        # the whole run's windows per second (setup and validation included)
        "train_windows_per_s": round(lit.windows_seen / max(wall, 1e-9), 2),
        "resumed": ckpt_path is not None,
        "data": dm.describe(),
    }


def objective(cfg: DictConfig, metrics: dict[str, Any]) -> float | None:
    """The run's return value, what a sweeper optimises (hydra/sweeper=optuna minimises or
    maximises it): the final validation metric ``objective`` names (default val/loss)."""
    name = cfg.get("objective")
    if name is None:
        return metrics.get("val/loss")
    if name not in metrics:
        raise CompositionError(
            f"objective={name} is not a metric of this run. Pick one of "
            f"{', '.join(sorted(k for k in metrics if k.startswith('val/')))}."
        )
    return float(metrics[name])


def run(cfg: DictConfig, run_dir: Path | None = None) -> float | None:
    """The Hydra task: bookkeeping around :func:`fit`; returns :func:`objective` for sweepers.
    ``run_dir``: where this run's files go (default: Hydra's run dir; a training stage of
    :mod:`drivelab.commands.stages` passes its own). Under DDP only rank 0 writes the run dir's
    files (the other ranks train and validate alongside it)."""
    run_dir = Path(run_dir) if run_dir is not None else Path(HydraConfig.get().runtime.output_dir)
    with run_status(run_dir, writes=is_rank_zero()) as status:
        try:
            check_config(cfg, "train", run_dir)  # the whole config, before any data or logger
            status.running(config_hash(cfg), resume=bool(cfg.get("resume")))
            result = fit(cfg, run_dir)
        except DrivelabError as exc:
            log.error("%s: %s", type(exc).__name__, exc)
            raise  # drivelab.config.cli: one paragraph and exit 2, or a failed job in a multirun
        status.writes = is_rank_zero()  # Lightning's global rank now that the strategy ran
        if status.writes:
            result.update(config_hash=status.config_hash, git_rev=git_revision())
            write_json_atomic(run_dir / "metrics.json", result)
            log.info("metrics.json written to %s", run_dir)
    return objective(cfg, result)


main = hydra_entry(run)


if __name__ == "__main__":
    main()
