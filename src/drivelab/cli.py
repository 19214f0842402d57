"""Hydra entry points for drivelab's commands: one place for the plugin search path and
for turning a :class:`DrivelabError` into one paragraph and exit status 2."""

from __future__ import annotations

import re
import sys
from collections.abc import Callable, Sequence
from typing import Any

import hydra
from omegaconf import DictConfig

from drivelab.config import CONF_DIR, with_plugin_searchpath
from drivelab.errors import DrivelabError

_ENV_OVERRIDE_ARG = re.compile(r"eval\.(env|planner)_overrides[.=]")


def plain_env_overrides(args: list[str]) -> list[str]:
    """``eval.env_overrides.<scenario>.<key>=<value>`` (and ``eval.planner_overrides.<key>``)
    as Hydra's ``++`` (add or override):
    Hydra closes every config node, even the empty ``eval.env_overrides: {}``, to new keys
    without ``+``. Other arguments, and ones with ``+``/``++``/``~`` already, are kept."""
    return [f"++{a}" if _ENV_OVERRIDE_ARG.match(a) else a for a in args]


def report_and_exit(exc: DrivelabError) -> None:
    """Print the error as one paragraph (no Hydra traceback) and exit with status 2."""
    print(f"\ndrivelab: {type(exc).__name__}: {exc}\n", file=sys.stderr)
    raise SystemExit(2) from None


def hydra_entry(task: Callable[[DictConfig], Any], config_name: str = "train",
                overrides: Sequence[str] = ()) -> Callable[[], None]:
    """``main()`` running ``task(cfg)`` under Hydra on drivelab's config tree.

    ``overrides`` go before the user's (so the user's win). In a multirun the error is
    re-raised instead, so the launcher records the failed job and the others go on.
    """

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name=config_name)
    def _hydra_main(cfg: DictConfig) -> Any:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        try:
            return task(cfg)
        except DrivelabError as exc:
            if HydraConfig.get().mode == RunMode.MULTIRUN:
                raise
            report_and_exit(exc)

    def main() -> None:
        try:
            args = plain_env_overrides(sys.argv[1:])
            sys.argv[1:] = with_plugin_searchpath([*overrides, *args])
        except DrivelabError as exc:
            report_and_exit(exc)
        _hydra_main()

    return main
