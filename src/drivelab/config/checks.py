"""Up-front checks: what a command's config gets wrong, found before any work starts.

Each drivelab command calls :func:`check_config` first (before a dataset is opened, a wandb
run or a worker is started, or anything is written besides Hydra's own run-dir files). It
collects every problem it finds and raises them together, as one paragraph:

* **ranges**, from the schemas of :mod:`drivelab.config.schema` (each field's range is its
  ``metadata["range"]``: :func:`drivelab.config.schema.range_rules`): ``workers >= 1``,
  ``episodes`` null or ``>= 1``, ``collect.episodes_per_scenario >= 1``,
  ``trainer.max_epochs``, ... Types are Hydra's job (the structured schemas reject
  ``trainer.max_epochs=abc`` while composing); the keys of the check-only schemas (the
  top-level keys, ``model.optimizer``) are type-checked here by their ranges;
* **the model**: plugin names, their arguments (each plugin's signature), widths and losses,
  built from ``data.spec`` alone (no dataset needed), every component tried so that all
  their errors are reported;
* **instantiated nodes** (``trainer``, ``data``, ``callbacks.*``, ``logger.*``): their
  arguments against the ``_target_``'s signature, with a did-you-mean;
* **scenario names** (``eval.scenarios``, ``collect.scenarios``, the mixture's sources)
  against the suite (:data:`drivelab.sim.suite.SCENARIOS`);
* **output directories** (the run dir; the dataset directory for collection): they must be
  writable (a small probe file is written and removed) and hold at least
  ``DRIVELAB_MIN_FREE_MB`` MiB free (default 100). Disk space is checked against this
  threshold rather than by catching ENOSPC later, so a full disk stops the job before it
  writes anything of its own; every result file is written atomically besides.
"""

from __future__ import annotations

import difflib
import errno
import hashlib
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_object
from omegaconf import DictConfig, ListConfig, OmegaConf

from drivelab.config.schema import Rule, range_rules
from drivelab.errors import ConfigError, DrivelabError, OutputDirError

#: the default free-space threshold of an output directory (MiB; env DRIVELAB_MIN_FREE_MB)
MIN_FREE_MB = 100


# --------------------------------------------------------------------------- ranges


#: the range rules, derived from the schemas' fields (their one definition)
RULES: list[Rule] = range_rules()

#: the sections of the config each command uses. ``targets``: instantiated nodes by
#: signature; ``scenarios``: scenario names; ``outputs``: output directories.
COMMANDS: dict[str, tuple[str, ...]] = {
    "train": ("root", "trainer", "data", "model", "targets", "outputs"),
    "pipeline": (
        "root",
        "trainer",
        "data",
        "model",
        "targets",
        "collect",
        "eval",
        "controller",
        "scenarios",
        "outputs",
    ),
    "evaluate": ("root", "eval", "evaluate", "controller", "scenarios", "outputs"),
    "robustness": (
        "root",
        "eval",
        "evaluate",
        "robustness",
        "controller",
        "scenarios",
        "outputs",
    ),
    "collect": ("root", "collect", "scenarios", "outputs"),
    "collect_mixture": ("root", "collect", "scenarios", "outputs"),
    "openloop": ("root", "data", "openloop", "outputs"),
    "raters": ("root", "collect", "raters", "outputs"),
    # drivelab.rl: the policy, scenarios and replay are checked by drivelab.commands.rl.rl_problems
    "rl": ("root", "outputs"),
    "generic": ("root",),
}
#: the module of a command's Hydra task -> its command
COMMAND_OF_MODULE = {
    "drivelab.commands.train": "train",
    "drivelab.commands.pipeline": "pipeline",
    "drivelab.commands.evaluate": "evaluate",
    "drivelab.commands.robustness": "robustness",
    "drivelab.commands.collect": "collect",
    "drivelab.commands.openloop": "openloop",
    "drivelab.commands.raters": "raters",
    "drivelab.commands.rl": "rl",
}
#: commands whose task function calls :func:`check_config` itself (drivelab.config.cli checks the
#: others before their task runs)
SELF_CHECKING = frozenset(
    {"train", "pipeline", "evaluate", "robustness", "collect", "openloop", "raters", "rl"}
)

_MISSING = object()


def command_of(task: Callable[..., Any]) -> str:
    """The command a Hydra task function belongs to (``generic`` for other modules)."""
    module = getattr(task, "__module__", "")
    if module == "__main__":  # python -m drivelab.train: the module's own name is its spec's
        spec = getattr(sys.modules.get("__main__"), "__spec__", None)
        module = getattr(spec, "name", "") or ""
    return COMMAND_OF_MODULE.get(module, "generic")


def _get(cfg: DictConfig, path: str) -> Any:
    """The resolved value at ``path``, ``_MISSING`` if absent; a resolution error raises."""
    node: Any = cfg
    for part in path.split("."):
        if not isinstance(node, DictConfig) or part not in node:
            return _MISSING
        node = node[part]
    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    return node


def range_problems(cfg: DictConfig, sections: Iterable[str]) -> list[DrivelabError]:
    """Every range rule of ``sections`` that the config breaks, and the noise steps' order."""
    wanted = set(sections)
    out: list[DrivelabError] = []
    for rule in RULES:
        if rule.section not in wanted:
            continue
        try:
            value = _get(cfg, rule.path)
        except Exception as exc:  # noqa: BLE001 - an interpolation that does not resolve
            out.append(ConfigError(f"{rule.path} does not resolve: {_one_line(exc)}"))
            continue
        if value is not _MISSING and not rule.range.ok(value):
            out.append(ConfigError(f"{rule.path}={value!r}: it must be {rule.range.want()}"))
    noise = _get(cfg, "collect.noise") if "collect" in wanted else _MISSING
    if (
        isinstance(noise, Mapping)
        and all(type(noise.get(k)) is int for k in ("min_steps", "max_steps"))
        and noise["max_steps"] < noise["min_steps"]
    ):
        out.append(
            ConfigError(
                f"collect.noise.max_steps={noise['max_steps']} is below "
                f"collect.noise.min_steps={noise['min_steps']}"
            )
        )
    return out


# --------------------------------------------------------------------------- the model


def _spec(cfg: DictConfig):
    # local (import cost): torch, about a second; every command imports this module, collect's
    # workers and `--help` included, and only the model checks build a model
    from drivelab.contracts import DataSpec

    s = dict(OmegaConf.to_container(cfg.data.spec, resolve=True))  # type: ignore[arg-type]
    size = s.get("image_size")
    s["image_size"] = (size, size) if isinstance(size, int) else tuple(size or ())
    try:
        return DataSpec(**s)
    except TypeError as exc:
        raise ConfigError(f"data.spec does not describe the data: {exc}") from exc


def model_problems(cfg: DictConfig) -> list[DrivelabError]:
    """The model built from ``cfg.model`` and ``data.spec`` (widths, dry run, losses); when
    it fails, every component and loss on its own, so that all their errors are listed."""
    # local (import cost): torch, as in _spec
    from drivelab.compose import build_component
    from drivelab.model import build_losses, build_model

    try:
        spec = _spec(cfg)
        model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    except DrivelabError as exc:
        return [exc]
    except Exception as exc:  # noqa: BLE001 - an interpolation that does not resolve
        return [ConfigError(f"model does not resolve: {_one_line(exc)}")]
    assert isinstance(model_cfg, dict)
    try:
        model, losses = build_model(model_cfg, spec)
        return requirement_problems(cfg, model, losses)
    except DrivelabError as exc:
        first = exc
    problems: list[DrivelabError] = []
    for kind in ("encoder", "temporal", "planner"):
        if kind in model_cfg:
            try:
                build_component(kind, model_cfg[kind])
            except DrivelabError as exc:
                problems.append(exc)
    losses = model_cfg.get("losses", [])
    nodes = list(losses.values()) if isinstance(losses, Mapping) else losses
    if isinstance(nodes, list) and len(nodes) > 1:
        for node in nodes:
            try:
                build_losses([node])
            except DrivelabError as exc:
                problems.append(exc)
    return problems or [first]


#: what a component may declare in ``requires`` -> (config test, what to set)
REQUIREMENTS: dict[str, tuple[Callable[[DictConfig], bool], str]] = {
    "chunk": (
        lambda cfg: str(OmegaConf.select(cfg, "data.batching", default="windows")) == "chunks",
        "data.batching=chunks (batches of consecutive frames)",
    ),
    "bev": (
        lambda cfg: bool(OmegaConf.select(cfg, "data.source.bev", default=False)),
        "data.source.bev=true (the dataset's BEV labels)",
    ),
}


def requirement_problems(cfg: DictConfig, model: Any, losses: Any) -> list[DrivelabError]:
    """Each component's and loss's ``requires`` (drivelab.contracts) against the data config,
    so that e.g. a BEV head on a source without BEV fails before any data is opened."""
    parts = [
        (f"{kind} '{getattr(m, 'plugin_name', type(m).__name__)}'", m)
        for kind, m in (
            ("encoder", model.encoder),
            ("temporal module", model.temporal),
            ("planner", model.planner),
        )
    ]
    parts += [(f"loss '{n}'", m) for n, m in zip(losses.names, losses.losses, strict=True)]
    problems: list[DrivelabError] = []
    missing: dict[str, list[str]] = {}
    for label, part in parts:
        for need in getattr(part, "requires", ()):
            if need not in REQUIREMENTS:
                problems.append(
                    ConfigError(
                        f"The {label} requires '{need}', which drivelab does not know; "
                        f"known requirements: {', '.join(REQUIREMENTS)}."
                    )
                )
            elif not REQUIREMENTS[need][0](cfg):
                missing.setdefault(need, []).append(label)
    for need, labels in missing.items():
        problems.append(
            ConfigError(
                f"The {' and the '.join(labels)} need{'s' if len(labels) == 1 else ''} "
                f"{REQUIREMENTS[need][1]}: set it in the YAML."
            )
        )
    return problems


def reference_planner_problems(cfg: DictConfig) -> list[DrivelabError]:
    """``eval.reference_planner`` (the constant-velocity row) builds."""
    # local (import cost): torch, as in _spec
    from drivelab.compose import build_component

    if "eval" not in cfg or cfg.eval.get("reference_planner") is None:
        return []
    try:
        build_component("planner", OmegaConf.to_container(cfg.eval.reference_planner, resolve=True))
    except DrivelabError as exc:
        return [exc]
    except Exception as exc:  # noqa: BLE001 - an interpolation that does not resolve
        return [ConfigError(f"eval.reference_planner does not resolve: {_one_line(exc)}")]
    return []


# --------------------------------------------------------------------------- _target_ nodes

#: keys of a ``_target_`` node that Hydra reads itself
_HYDRA_KEYS = {"_target_", "_recursive_", "_convert_", "_partial_", "_args_"}


def _target_nodes(node: Any, path: str) -> Iterable[tuple[str, dict[str, Any]]]:
    if isinstance(node, Mapping):
        if "_target_" in node:
            yield path, dict(node)
        for key, child in node.items():
            if isinstance(child, Mapping):
                yield from _target_nodes(child, f"{path}.{key}")


def target_problems(cfg: DictConfig) -> list[DrivelabError]:
    """Arguments of every node Hydra instantiates (``trainer``, ``data``, ``callbacks.*``,
    ``logger.*``) against the ``_target_``'s signature (keys only: nothing is resolved)."""
    # local (import cost): torch, as in _spec
    from drivelab.compose import check_arguments

    out: list[DrivelabError] = []
    for top in ("trainer", "data", "callbacks", "logger"):
        if top not in cfg or cfg[top] is None:
            continue
        node = OmegaConf.to_container(cfg[top], resolve=False)
        for path, target in _target_nodes(node, top):
            name = str(target["_target_"])
            try:
                factory = get_object(name)
            except Exception as exc:  # noqa: BLE001 - any import failure is reported
                out.append(
                    ConfigError(f"{path}._target_={name} cannot be imported: {_one_line(exc)}")
                )
                continue
            kwargs = {k: v for k, v in target.items() if k not in _HYDRA_KEYS}
            try:
                check_arguments(path, name, factory, kwargs, where=path)
            except DrivelabError as exc:
                out.append(exc)
    return out


# --------------------------------------------------------------------------- scenarios


def unknown_scenarios(names: Any, where: str) -> list[DrivelabError]:
    """``names`` (a list, or null: the whole suite) that are not scenarios of the suite."""
    # local (import cost): the suite brings gymnasium and numpy, a quarter second, and every
    # command imports this module (`--help` too); only the scenario checks need it
    from drivelab.sim.suite import SCENARIOS

    if names is None:
        return []
    if isinstance(names, str) or not isinstance(names, Sequence):
        return [
            ConfigError(
                f"{where}={names!r}: it must be null (the whole suite) or a list of scenario names"
            )
        ]
    bad = [str(n) for n in names if n not in SCENARIOS]
    if not bad:
        return []
    hints = []
    for n in bad:
        close = difflib.get_close_matches(n, list(SCENARIOS), n=1, cutoff=0.6)
        hints.append(f"'{n}'" + (f" (did you mean '{close[0]}'?)" if close else ""))
    return [
        ConfigError(
            f"{where} names unknown scenario(s) {', '.join(hints)}; the suite "
            f"(drivelab.sim.suite) has {', '.join(SCENARIOS)}"
        )
    ]


def scenario_problems(cfg: DictConfig, sections: Iterable[str]) -> list[DrivelabError]:
    wanted = set(sections)
    out: list[DrivelabError] = []
    for section in ("eval", "collect"):
        if section in wanted and section in cfg:
            out += unknown_scenarios(
                _get(cfg, f"{section}.scenarios") or None, f"{section}.scenarios"
            )
    sources = OmegaConf.select(cfg, "data.source.sources", default=None)
    if "collect" in wanted and isinstance(sources, DictConfig):
        for name in sources:  # each source's scenario list only (its root needs the paths)
            where = f"data.source.sources.{name}.collect.scenarios"
            scen = _get(cfg, where)
            out += unknown_scenarios(None if scen is _MISSING else scen, where)
    return out


# --------------------------------------------------------------------------- output dirs


def min_free_bytes() -> int:
    """The free space an output directory needs: ``DRIVELAB_MIN_FREE_MB`` MiB (default
    :data:`MIN_FREE_MB`)."""
    raw = os.environ.get("DRIVELAB_MIN_FREE_MB", str(MIN_FREE_MB))
    try:
        return int(float(raw) * 2**20)
    except ValueError:
        raise ConfigError(f"DRIVELAB_MIN_FREE_MB={raw!r} must be a number of MiB.") from None


def output_dir_problems(dirs: Iterable[tuple[str, Path]]) -> list[DrivelabError]:
    """Each ``(what, dir)`` must be writable (a probe file is written and removed, in the
    dir or, where it does not exist yet, its nearest existing parent) with enough space."""
    out: list[DrivelabError] = []
    need = min_free_bytes()
    for what, d in dirs:
        d = Path(d).absolute()
        base = d
        while not base.exists() and base != base.parent:
            base = base.parent
        fix = (
            f"Pick another directory ({what}=...) or free the disk."
            if what != "hydra.run.dir"
            else "Pick a writable hydra.run.dir=... (or free the disk)."
        )
        if not base.is_dir():
            out.append(
                OutputDirError(f"{what}={d} cannot be created: {base} is not a directory. {fix}")
            )
            continue
        try:
            fd, probe = tempfile.mkstemp(dir=base, prefix=".drivelab-write-check-")
            try:
                os.write(fd, b"\0" * 4096)
                os.fsync(fd)
            finally:
                os.close(fd)
                os.unlink(probe)
        except OSError as exc:
            reason = "the disk is full" if exc.errno == errno.ENOSPC else f"{exc.strerror or exc}"
            out.append(OutputDirError(f"{what}={d} is not writable ({base}: {reason}). {fix}"))
            continue
        free = shutil.disk_usage(base).free
        if free < need:
            out.append(
                OutputDirError(
                    f"{what}={d} has {free / 2**20:.0f} MiB free on its disk, drivelab needs at "
                    f"least {need / 2**20:.0f} MiB (DRIVELAB_MIN_FREE_MB) before it starts. {fix}"
                )
            )
    return out


def _output_dirs(cfg: DictConfig, command: str, run_dir: Path | None) -> list[tuple[str, Path]]:
    dirs: list[tuple[str, Path]] = []
    if command in ("train", "pipeline", "evaluate", "robustness", "openloop", "rl") and (
        run_dir is not None
    ):
        dirs.append(("hydra.run.dir", Path(run_dir)))
    root = _get(cfg, "data.root") if "data" in cfg else None
    collecting = command in ("collect", "raters") or (
        command == "pipeline" and bool(_get(cfg, "collect.in_pipeline"))
    )
    if collecting and isinstance(root, str) and root:
        dirs.append(("data.root", Path(root) / ("raters" if command == "raters" else "")))
    sources = _get(cfg, "data.source.sources") if "data" in cfg else None
    if command in ("collect_mixture", "pipeline") and isinstance(sources, Mapping):
        if command == "collect_mixture" or bool(_get(cfg, "collect.in_pipeline")):
            for name, src in sources.items():
                if isinstance(src, Mapping) and src.get("root"):
                    dirs.append((f"data.source.sources.{name}.root", Path(src["root"])))
    return dirs


def _hydra_run_dir() -> Path | None:
    if not HydraConfig.initialized():
        return None
    out = HydraConfig.get().runtime.output_dir
    return Path(out) if out else None


# --------------------------------------------------------------------------- entry points

_PASSED: set[str] = set()  # (section, config) fingerprints found fine in this process


def _fingerprint(cfg: DictConfig, section: str) -> str:
    blob = json.dumps(OmegaConf.to_container(cfg, resolve=False), sort_keys=True, default=str)
    return hashlib.sha256(f"{section}\0{blob}".encode()).hexdigest()


def config_problems(cfg: DictConfig, command: str) -> list[DrivelabError]:
    """Every problem of ``cfg`` for ``command`` except the output directories."""
    if command not in COMMANDS:
        raise ValueError(f"unknown command {command!r}; one of {', '.join(COMMANDS)}")
    sections = COMMANDS[command]
    problems: list[DrivelabError] = []
    checks: list[tuple[str, Callable[[], list[DrivelabError]]]] = [
        ("ranges", lambda: range_problems(cfg, sections))
    ]
    if "model" in sections and "model" in cfg:
        checks.append(("model", lambda: model_problems(cfg)))
    if "targets" in sections:
        checks.append(("targets", lambda: target_problems(cfg)))
    if "scenarios" in sections:
        checks.append(
            (
                "scenarios",
                lambda: scenario_problems(
                    cfg, [s for s in sections if s in ("eval", "collect")] or ["collect"]
                ),
            )
        )
    agent = cfg.get("agent", "checkpoint")
    if command in ("evaluate", "robustness", "pipeline") and agent != "checkpoint":
        checks.append(("reference", lambda: reference_planner_problems(cfg)))
    for name, check in checks:
        key = _fingerprint(cfg, f"{command}:{name}")
        if key in _PASSED:
            continue
        found = check()
        if not found:
            _PASSED.add(key)
        problems += found
    return problems


def check_config(
    cfg: DictConfig,
    command: str,
    run_dir: Path | str | None = None,
    extra: Sequence[DrivelabError] = (),
) -> None:
    """Raise every problem of ``cfg`` for ``command`` (a key of :data:`COMMANDS`) at once.

    ``run_dir``: the command's output dir (default: Hydra's run dir, when in a Hydra job);
    ``extra``: problems found already (by drivelab.config.cli while composing). One problem is
    raised as it is (an UnknownPluginError stays one); several as one :class:`ConfigError`
    listing them. Checks that passed are remembered for the process (a pipeline's training
    step does not build the model twice to check it); the output dirs are checked each time.
    """
    problems = [*extra, *config_problems(cfg, command)]
    if "outputs" in COMMANDS[command]:
        where = Path(run_dir) if run_dir is not None else _hydra_run_dir()
        problems += output_dir_problems(_output_dirs(cfg, command, where))
    raise_all(problems)


def raise_all(problems: Sequence[DrivelabError]) -> None:
    """Nothing for no problem, the problem itself for one, a :class:`ConfigError` listing
    them (numbered, in one paragraph) for several."""
    seen: dict[str, DrivelabError] = {}
    for p in problems:
        seen.setdefault(_label(p), p)
    unique = list(seen.values())
    if not unique:
        return
    if len(unique) == 1:
        raise unique[0]
    listed = "; ".join(f"({i}) {_label(p)}" for i, p in enumerate(unique, 1))
    raise ConfigError(
        f"{len(unique)} problems in the config, found before any work started: "
        f"{listed}. Fix them and run the command again."
    )


def _label(p: DrivelabError) -> str:
    text = str(p).rstrip(". ")
    return text if type(p) is ConfigError else f"{type(p).__name__}: {text}"


def _one_line(exc: BaseException) -> str:
    """An exception's message on one line (OmegaConf and Hydra messages span several)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    lines = [ln for ln in lines if not ln.startswith(("object_type=", "reference_type="))]
    return " ".join(lines) or type(exc).__name__


__all__ = [
    "COMMANDS",
    "ConfigError",
    "OutputDirError",
    "RULES",
    "check_config",
    "command_of",
    "config_problems",
    "output_dir_problems",
    "raise_all",
    "unknown_scenarios",
]
