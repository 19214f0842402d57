"""The trainer factory: Lightning's ``Trainer`` from the ``trainer`` node with drivelab's
callbacks and loggers (the ``callbacks`` and ``logger`` nodes: wandb offline, CSV), the run
dir as its root, and the DDP strategy a model's components ask for; one for every training
command (imitation and reinforcement)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig

from drivelab.errors import CompositionError, DrivelabError

log = logging.getLogger("drivelab.train")

#: Lightning's DDP strategy names that have a ``*_find_unused_parameters_true`` variant
_DDP_STRATEGIES = ("ddp", "ddp_spawn", "ddp_fork", "ddp_notebook")


def instantiate_node(node: DictConfig, what: str, **kwargs: Any) -> Any:
    """hydra.utils.instantiate with errors that name the config node (``what``); a drivelab
    error raised by the target comes through as itself."""
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as exc:
        cause = exc.__cause__
        if isinstance(cause, DrivelabError):
            raise cause from None
        raise CompositionError(f"Could not build `{what}` from the config: {exc}") from exc


def callbacks_and_loggers(cfg: DictConfig) -> tuple[list[Any], list[Any]]:
    """The ``callbacks`` and ``logger`` nodes, instantiated (errors name the node)."""
    callbacks = [
        instantiate_node(c, f"callbacks.{k}") for k, c in (cfg.get("callbacks") or {}).items()
    ]
    loggers = [instantiate_node(c, f"logger.{k}") for k, c in (cfg.get("logger") or {}).items()]
    return callbacks, loggers


def ddp_strategy(strategy: Any, module: Any) -> str | None:
    """The DDP strategy with ``find_unused_parameters=True`` when a component of the model
    declares ``ddp_find_unused_parameters = True`` (sparse MoE planners: an expert no sample
    of a batch routed to gets no gradient, which plain DDP refuses), so the plugin's
    declaration, not the user, sets it; None: keep ``trainer.strategy`` as configured."""
    if not isinstance(strategy, str) or strategy not in _DDP_STRATEGIES:
        return None
    model = getattr(module, "model", None)
    needs = [
        kind
        for kind in ("encoder", "temporal", "planner")
        if getattr(getattr(model, kind, None), "ddp_find_unused_parameters", False)
    ]
    if not needs:
        return None
    log.info(
        "trainer.strategy=%s with find_unused_parameters: the %s declares parameters a "
        "step may leave unused",
        strategy,
        " and ".join(needs),
    )
    return f"{strategy}_find_unused_parameters_true"


def build_trainer(
    cfg: DictConfig, run_dir: Path, module: Any, **overrides: Any
) -> tuple[Any, list[Any]]:
    """The run's Lightning ``Trainer`` (``cfg.trainer``, rooted at ``run_dir``, with the
    config's callbacks and loggers and the strategy :func:`ddp_strategy` picks for
    ``module``; ``overrides`` such as ``max_epochs`` win) and its loggers, for
    :func:`finish_loggers` once training is done."""
    callbacks, loggers = callbacks_and_loggers(cfg)
    strategy = ddp_strategy(cfg.trainer.get("strategy"), module)
    trainer = instantiate_node(
        cfg.trainer,
        "trainer",
        callbacks=callbacks,
        logger=loggers or False,
        default_root_dir=str(run_dir),
        **({"strategy": strategy} if strategy else {}),
        **overrides,
    )
    return trainer, loggers


def finish_loggers(loggers: list[Any]) -> None:
    """Close the wandb run a WandbLogger opened (its offline files complete)."""
    for lg in loggers:
        if type(lg).__name__ == "WandbLogger":
            import wandb  # only where wandb logs: importing it costs seconds

            wandb.finish()
