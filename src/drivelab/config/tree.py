"""Hydra glue: where the config tree lives, plugin config folders, and OmegaConf resolvers.

Plugins ship config folders through the ``drivelab.conf`` entry-point group: the entry
point names a package (``mypkg.conf``) whose directory holds group folders such as
``model/planner/my_planner.yaml``. They join Hydra's search path as a
``hydra.searchpath=[...]`` override that drivelab's CLIs add (:func:`with_plugin_searchpath`;
the compose API: :func:`compose`). This avoids Hydra's ``hydra_plugins`` namespace scan,
which misses PEP 660 editable installs (hydra#3252), so editable and wheel installs behave
the same.
"""

from __future__ import annotations

import ast
import importlib.util
import operator
import os
from pathlib import Path

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from omegaconf import OmegaConf

from drivelab import registry
from drivelab.config import schema
from drivelab.errors import CompositionError, PluginImportError

#: The repository's config tree (drivelab is installed from its checkout: `make setup`).
CONF_DIR = Path(__file__).resolve().parents[3] / "conf"
SWEEPS_DIR = CONF_DIR.parent / "sweeps"
#: config groups that configs include themselves, no option a user picks (``--help`` hides
#: them): the typed schemas (:data:`drivelab.config.schema.GROUP`) and, with
#: ``--config-dir sweeps``, the studies' shared bases and per-scale budgets; and
#: drivelab.robustness's shift files (conf/robustness/, read by that command, not composed)
INTERNAL_GROUPS = (schema.GROUP, "base", "budget", "robustness")


def plugin_searchpath() -> list[str]:
    """Search-path entries (``file://...``) for every installed ``drivelab.conf`` entry point."""
    paths = []
    for entry in registry.entries(registry.CONF):
        module = entry.value.split(":")[0]
        try:
            spec = importlib.util.find_spec(module)
        except Exception as exc:  # noqa: BLE001 - the parent package's __init__ may raise anything
            spec, error = None, exc
        else:
            error = None
        locations = list(spec.submodule_search_locations or []) if spec else []
        if not locations:
            raise PluginImportError(
                f"Config folder '{entry.value}' of plugin '{entry.name}' (distribution "
                f"{entry.distribution} {entry.version}) is not an importable package"
                f"{f': {error}' if error else ''}. It must be a package (a folder with "
                f"__init__.py) shipped by {entry.distribution}; reinstall it."
            )
        paths.extend(f"file://{Path(loc).resolve()}" for loc in locations)
    return paths


def _quote(path: str) -> str:
    return "'" + path.replace("\\", "\\\\").replace("'", "\\'") + "'"


def with_plugin_searchpath(overrides: list[str]) -> list[str]:
    """``overrides`` plus the plugin config folders in ``hydra.searchpath`` (merged if present)."""
    ours = [_quote(p) for p in plugin_searchpath()]
    if not ours:
        return list(overrides)
    out, merged = [], False
    for arg in overrides:
        key, sep, value = arg.partition("=")
        if sep and key.lstrip("+") == "hydra.searchpath":
            value = value.strip()
            inner = value[1:-1].strip() if value.startswith("[") and value.endswith("]") else value
            arg = f"{key}=[{','.join([inner, *ours] if inner else ours)}]"
            merged = True
        out.append(arg)
    if not merged:
        out.append(f"hydra.searchpath=[{','.join(ours)}]")
    return out


def compose(
    overrides: list[str] | tuple[str, ...] = (),
    config_name: str = "train",
    config_dir: Path | None = None,
    return_hydra_config: bool = False,
):
    """Hydra's compose API over drivelab's config tree, with the plugin config folders."""
    with initialize_config_dir(version_base="1.3", config_dir=str(config_dir or CONF_DIR)):
        return hydra_compose(
            config_name=config_name,
            overrides=with_plugin_searchpath(list(overrides)),
            return_hydra_config=return_hydra_config,
        )


#: an environment variable that caps the cores drivelab's defaults count (a shared machine;
#: ``make test`` sets 1: its pytest-xdist workers are the parallelism)
CPUS_ENV = "DRIVELAB_CPUS"


def cpu_count() -> int:
    """Cores this process may use (affinity-aware), at most ``$DRIVELAB_CPUS`` where set: the
    default number of parallel jobs (``workers``, the joblib launcher's ``n_jobs``)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        cores = os.cpu_count() or 1
    cap = os.environ.get(CPUS_ENV, "").strip()
    if not cap:
        return cores
    if not cap.isdigit() or int(cap) < 1:
        raise CompositionError(f"{CPUS_ENV}={cap!r}: a whole number of cores >= 1, or unset.")
    return min(cores, int(cap))


def steps_for(windows: int | None, batch_size: int, parts: int = 1) -> int:
    """Optimiser steps that show ``windows`` training windows in batches of ``batch_size``,
    divided into ``parts`` (rounded up: ``parts=4`` gives a validation interval that lands on
    the last step when it divides the steps); -1 (Lightning: no limit) when ``windows`` is
    null."""
    if windows is None:
        return -1
    windows, batch_size, parts = int(windows), int(batch_size), int(parts)
    if windows < 1 or batch_size < 1 or parts < 1:
        raise CompositionError(
            f"windows_budget={windows} and data.batch_size={batch_size} "
            f"must be >= 1 (or windows_budget: null)."
        )
    return -(-windows // (batch_size * parts))


def calc(expression: str) -> int | float:
    """``${drivelab_calc:'EXPR'}``: integer/float arithmetic over interpolated numbers and
    booleans (``+ - * / // % **``, comparisons, ``a if c else b``), for a width that follows
    from others (e.g. a state token's width from the neighbour count). Evaluated on the
    parsed expression, never with ``eval``."""
    ops = {
        ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv, ast.FloorDiv: operator.floordiv, ast.Mod: operator.mod,
        ast.Pow: operator.pow, ast.USub: operator.neg, ast.Gt: operator.gt, ast.GtE: operator.ge,
        ast.Lt: operator.lt, ast.LtE: operator.le, ast.Eq: operator.eq, ast.NotEq: operator.ne,
    }  # fmt: skip

    def ev(node: ast.AST):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float, bool)):
            return node.value
        if isinstance(node, ast.BinOp) and type(node.op) in ops:
            return ops[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in ops:
            return ops[type(node.op)](ev(node.operand))
        if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in ops:
            return ops[type(node.ops[0])](ev(node.left), ev(node.comparators[0]))
        if isinstance(node, ast.IfExp):
            return ev(node.body) if ev(node.test) else ev(node.orelse)
        raise ValueError(f"unsupported element {ast.dump(node)[:60]}")

    try:
        value = ev(ast.parse(str(expression), mode="eval"))
    except (SyntaxError, ValueError, ZeroDivisionError) as exc:
        raise CompositionError(
            f"${{drivelab_calc:{expression}}}: {exc}. It takes numbers, true/false and "
            f"+ - * / // % **, comparisons and `a if c else b`."
        ) from exc
    return int(value) if isinstance(value, bool) or float(value).is_integer() else value


def register_resolvers() -> None:
    """Register drivelab's resolvers and the core groups' typed schemas (Hydra's
    ConfigStore: :mod:`drivelab.config.schema`) once per process (idempotent)."""
    schema.register()
    if not OmegaConf.has_resolver("drivelab_cpus"):
        OmegaConf.register_new_resolver("drivelab_cpus", cpu_count)
    if not OmegaConf.has_resolver("drivelab_steps"):
        OmegaConf.register_new_resolver("drivelab_steps", steps_for)
    if not OmegaConf.has_resolver("drivelab_calc"):
        OmegaConf.register_new_resolver("drivelab_calc", calc)


register_resolvers()
