"""Hydra entry points for drivelab's commands: one place for the plugin search path, for
Hydra's own flags, and for turning errors into one paragraph and exit status 2.

* **Flags**: every Hydra flag (``-m``, ``--cfg job``, ``--info``, ``--resolve``, ``-p``,
  ``--config-dir``, ``--config-name``, ...) works wherever plain Hydra takes it. The plugin
  config folders join the overrides themselves (:func:`hydra_argv`), not the end of the line
  where a flag may stand.
* **Config errors while composing** (a wrong type against a schema of
  :mod:`drivelab.config.schema`, a misspelt key, an unknown config option) are reported in
  drivelab's words: a did-you-mean over the node's keys, and for a plugin node
  (``model.temporal.decy=0.5``) the plugin's own argument check, as ``+model.temporal.decy``
  gets. The failing override is then left out and the config composed again, so that every
  bad override and every problem :mod:`drivelab.config.checks` finds is listed at once, before
  anything runs or is written. Hydra offers no hook into composition errors, so this wraps
  ``Hydra.compose_config`` (hydra-core 1.3, pinned in pyproject.toml) while the command runs.
* **A run dir Hydra cannot create or write** (read-only, a file in the way, disk full)
  becomes an :class:`~drivelab.config.checks.OutputDirError` paragraph instead of a traceback.
* **``--help`` lists what a user can pick**: every config group and option on the search
  path the command composes with, the plugins' config folders included (Hydra lists the
  groups of its initial search path only, which ``hydra.searchpath`` does not change), and
  no group the configs include themselves (:data:`drivelab.config.tree.INTERNAL_GROUPS`).
* **Each error is printed once**: in a single run the console copy of a log line that
  repeats the error being raised is dropped (the log file keeps it); in a multirun each
  failed job logs its error once and the end says that a job failed, without repeating it.
"""

from __future__ import annotations

import contextlib
import difflib
import io
import logging
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import hydra
import hydra._internal.hydra as hydra_internal
import yaml
from hydra._internal.hydra import Hydra
from hydra._internal.utils import get_args_parser
from hydra.core.hydra_config import HydraConfig
from hydra.core.object_type import ObjectType
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import ConfigCompositionException, HydraException, MissingConfigException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from drivelab import registry
from drivelab.config import CONF_DIR, with_plugin_searchpath
from drivelab.config.checks import (
    SELF_CHECKING,
    check_config,
    command_of,
    config_problems,
    raise_all,
)
from drivelab.config.schema import describe_type
from drivelab.config.tree import INTERNAL_GROUPS
from drivelab.errors import (
    ConfigError,
    ConfigFileError,
    DrivelabError,
    OutputDirError,
    RunDirInUseError,
)
from drivelab.files import yaml_error_message
from drivelab.runs import hold_dir, launcher_rank

_ENV_OVERRIDE_ARG = re.compile(r"eval\.(env|planner)_overrides[.=]")
#: plugin nodes: a key they lack is one of the plugin's constructor arguments
_PLUGIN_NODE = re.compile(
    r"^(model\.(encoder|temporal|planner)|eval\.reference_planner|"
    r"model\.losses\[\d+\])$"
)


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


# --------------------------------------------------------------------------- the command line


def hydra_argv(args: Sequence[str], fixed: Sequence[str] = ()) -> list[str]:
    """``args`` (a command line plain Hydra accepts) with ``fixed`` overrides before the
    user's and the plugin config folders in ``hydra.searchpath``, all inside the overrides
    Hydra reads, wherever its flags stand. A line Hydra's parser refuses is returned as it
    is, so that Hydra reports it in its own words."""
    parser = get_args_parser()
    args = list(args)

    def parse(line: list[str]) -> Any:
        quiet = io.StringIO()
        try:
            with contextlib.redirect_stderr(quiet), contextlib.redirect_stdout(quiet):
                return parser.parse_args(line)
        except SystemExit:  # a usage error, or --version: Hydra says it itself
            return None

    ns = parse(args)
    if ns is None:
        return args
    user = list(ns.overrides)
    merged = with_plugin_searchpath(plain_env_overrides([*fixed, *user]))
    n = len(user)
    if n:  # the one run of overrides Hydra's parser takes, wherever it stands
        candidates = [
            [*args[:i], *merged, *args[i + n :]]
            for i in range(len(args) - n + 1)
            if args[i : i + n] == user
        ]
    else:  # none: in front of the flags (after one, it could be read as the flag's value)
        candidates = [[*merged, *args]]
    for candidate in candidates:
        again = parse(candidate)
        if (
            again is not None
            and again.overrides == merged
            and {**vars(again), "overrides": None} == {**vars(ns), "overrides": None}
        ):
            return candidate
    return with_plugin_searchpath(plain_env_overrides([*fixed, *args]))  # pragma: no cover


# --------------------------------------------------------------------------- composition errors


def _one_line(text: str) -> str:
    lines = [ln.strip() for ln in str(text).splitlines() if ln.strip()]
    keep = [
        ln
        for ln in lines
        if not ln.startswith(("object_type=", "reference_type=", "Set the environment variable"))
    ]
    return " ".join(keep)


def _override_value(line: str) -> Any:
    return OverridesParser.create().parse_override(line).value()


def _parent_path(full_key: str) -> str:
    """``model.losses[0].wieght`` -> ``model.losses[0]``; ``traner`` -> ``""`` (the root)."""
    cut = max(full_key.rfind("."), full_key.rfind("["))
    return full_key[:cut] if cut > 0 else ""


def _plugin_message(parent_path: str, parent: Any, key: str, line: str) -> DrivelabError | None:
    """A plugin node's own argument check for ``key`` (as ``+key=value`` would get)."""
    # local (import cost): torch, about a second; every command's entry imports this module,
    # and only an override a plugin rejects gets here
    from drivelab.compose import check_arguments

    m = _PLUGIN_NODE.match(parent_path)
    if not m or "name" not in parent:
        return None
    kind = "loss" if parent_path.startswith("model.losses") else (m.group(2) or "planner")
    node = OmegaConf.to_container(parent, resolve=True)
    assert isinstance(node, dict)
    name = node.pop("name")
    if kind == "loss":
        node.pop("weight", None)
    node[key] = _override_value(line)
    try:
        factory = registry.get(registry.KIND_TO_GROUP[kind], name)
        check_arguments(kind, name, factory, node)
    except DrivelabError as exc:
        return exc
    return None


def _missing_key(exc: BaseException, line: str) -> DrivelabError:
    """``Could not override 'a.b'``: the plugin's argument check, or a did-you-mean."""
    cause = exc.__cause__
    key = str(getattr(cause, "key", "") or "")
    full = str(getattr(cause, "full_key", "") or key)
    parent = getattr(cause, "parent_node", None)
    where = _parent_path(full)
    if isinstance(parent, DictConfig):
        try:
            found = _plugin_message(where, parent, key, line)
        except Exception:  # noqa: BLE001 - fall back to the did-you-mean below
            found = None
        if found is not None:
            return found
        keys = [str(k) for k in parent.keys() if not (where == "" and k == "hydra")]
    else:
        keys = []
    close = (
        difflib.get_close_matches(key, keys, n=1, cutoff=0.6)
        or [k for k in keys if k.startswith(key) or key.startswith(k)][:1]
    )
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    listing = f" It has: {', '.join(keys)}." if keys else ""
    return ConfigError(
        f"{line}: {where or 'the config'} has no key '{key}'{hint}.{listing} Check the "
        f"spelling; a key the config files do not define is added with a leading + "
        f"(+{line.lstrip('+')})."
    )


def _wrong_value(cause: BaseException | None, line: str) -> DrivelabError:
    """``Error merging override trainer.max_epochs=abc``: what the schema's field takes."""
    full = str(getattr(cause, "full_key", "") or "")
    want = describe_type(getattr(cause, "object_type", None), str(getattr(cause, "key", "")))
    if want and full:
        return ConfigError(
            f"{line}: {full} takes {want}, not {getattr(cause, 'value', '?')!r} "
            f"(its type is in drivelab.config.schema)"
        )
    detail = _one_line(str(cause or "")).split(" full_key:")[0]
    return ConfigError(f"{line}: {detail or 'not a valid value'}")


def _typed_deletion(line: str) -> DrivelabError:
    """``~eval.variants``: a field of a typed schema cannot be deleted (OmegaConf refuses
    deletion from a structured config); its entries can, and its values can be set."""
    key = line.lstrip("~").split("=")[0]
    return ConfigError(
        f"{line}: {key} is a field of drivelab's typed config schema and cannot be deleted. "
        f"Delete or set its entries instead (~{key}.<name>, {key}.<name>=...), or set the "
        f"field itself ({key}=...)."
    )


def _missing_option(
    exc: BaseException, overrides: Sequence[str]
) -> tuple[DrivelabError, str | None]:
    """``Could not find 'experiment/tex_drvie'``: the group's options, a did-you-mean."""
    text = str(exc)
    m = re.search(r"Could not find '([^']+)'", text)
    missing = m.group(1) if m else ""
    group, _, option = missing.rpartition("/")
    options = list(getattr(exc, "options", None) or [])
    if not options:
        block = text.split("Available options in", 1)[-1].split("Config search path", 1)[0]
        options = [ln.strip() for ln in block.splitlines()[1:] if ln.startswith("\t")]
    line = next(
        (
            o
            for o in overrides
            if o.lstrip("+~").split("=", 1)[0] in (group, group.replace("/", "."))
            and o.split("=", 1)[-1] == option
        ),
        None,
    )
    close = difflib.get_close_matches(option, options, n=1, cutoff=0.5)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    listing = f" Available: {', '.join(options)}." if options else ""
    head = f"{line}: " if line else ""
    return ConfigError(
        f"{head}config group '{group}' has no option '{option}'{hint}.{listing}"
    ), line


def composition_problem(
    exc: BaseException, overrides: Sequence[str]
) -> tuple[DrivelabError, str | None] | None:
    """What a composition failure means for the user, and the override that caused it
    (None when no single override did); None for an exception that is no config error."""
    if isinstance(exc, DrivelabError):
        return exc, None
    if isinstance(exc, yaml.YAMLError):  # a config file of the search path that does not parse
        return ConfigFileError(yaml_error_message(exc)), None
    if not isinstance(exc, (HydraException, OmegaConfBaseException)):
        return None
    inner = exc.__cause__
    while inner is not None:
        if isinstance(inner, DrivelabError):  # a resolver of drivelab's, while composing
            return inner, None
        inner = inner.__cause__
    text = str(exc)
    if isinstance(exc, MissingConfigException):
        return _missing_option(exc, overrides)
    m = re.search(r"To append to your config use \+(\S+)", text)
    if m and text.startswith("Could not override"):
        line = m.group(1)
        line = next((o for o in overrides if o == line or o.lstrip("+") == line), line)
        return _missing_key(exc, line), line if line in overrides else None
    m = re.match(r"Error merging override (\S+)", text)
    if m:
        line = m.group(1)
        if line.startswith("~") and "does not support deletion" in str(exc.__cause__):
            return _typed_deletion(line), line if line in overrides else None
        return _wrong_value(exc.__cause__, line), line if line in overrides else None
    detail = _one_line(text + (f"\n{exc.__cause__}" if exc.__cause__ else ""))
    return ConfigError(detail or type(exc).__name__), None


@contextlib.contextmanager
def _config_errors(command: str) -> Iterator[None]:
    """While Hydra composes a command's config: a failure becomes one paragraph that lists
    every bad override and every problem :func:`drivelab.config.checks.config_problems` finds in
    the config composed without them; exit status 2."""
    original = Hydra.compose_config

    def compose_config(
        self: Any,
        config_name: Any,
        overrides: list[str],
        run_mode: Any,
        with_log_configuration: bool = False,
        from_shell: bool = True,
        validate_sweep_overrides: bool = True,
    ) -> DictConfig:
        def attempt(lines: list[str], log: bool) -> DictConfig:
            return original(
                self,
                config_name,
                lines,
                run_mode,
                with_log_configuration=log,
                from_shell=from_shell,
                validate_sweep_overrides=validate_sweep_overrides,
            )

        try:
            return attempt(overrides, with_log_configuration)
        except Exception as exc:
            # the command line's composition only: not Hydra.get_mode's probe (no sweep
            # validation), not the compose API (from_shell=False) a task may call
            ours = validate_sweep_overrides and from_shell
            found = composition_problem(exc, overrides) if ours else None
            if found is None:
                raise
        problems = [found[0]]
        remaining, line, cfg = list(overrides), found[1], None
        while line is not None and len(problems) < 25:
            remaining.remove(line)
            try:
                cfg = attempt(remaining, False)
                break
            except Exception as exc:  # noqa: BLE001 - each is reported, or re-raised below
                again = composition_problem(exc, remaining)
                if again is None:
                    break
                problems.append(again[0])
                line = again[1]
        if cfg is not None:
            problems += _more_problems(cfg, command)
        try:
            raise_all(problems)
        except DrivelabError as err:
            report_and_exit(err)
        raise AssertionError("unreachable")  # pragma: no cover

    Hydra.compose_config = compose_config  # type: ignore[method-assign]
    try:
        yield
    finally:
        Hydra.compose_config = original  # type: ignore[method-assign]


def _more_problems(cfg: DictConfig, command: str) -> list[DrivelabError]:
    """The up-front checks on a config composed without the bad overrides."""
    try:
        HydraConfig.instance().set_config(cfg)
        return config_problems(cfg, command)
    except Exception:  # noqa: BLE001 - the overrides' errors are reported in any case
        return []
    finally:
        HydraConfig.instance().cfg = None


@contextlib.contextmanager
def _run_dir_errors() -> Iterator[None]:
    """Hydra's own writes before the task (the run dir, ``.hydra/``, the log file) that fail
    with an OSError: an :class:`~drivelab.config.checks.OutputDirError` paragraph, exit status 2."""
    original = hydra_internal.run_job

    def run_job(*args: Any, **kwargs: Any) -> Any:
        try:
            with _own_run_dir(kwargs.get("config"), kwargs.get("job_dir_key")):
                return original(*args, **kwargs)
        except RunDirInUseError as exc:  # another live run's dir: nothing of ours written
            report_and_exit(exc)
        except (OSError, ValueError) as exc:
            cause = exc if isinstance(exc, OSError) else exc.__cause__
            if not isinstance(cause, OSError):
                raise
            config = kwargs.get("config")
            # before Hydra set hydra.runtime.output_dir (the lock's mkdir): the dir it names
            run_dir = OmegaConf.select(config, "hydra.runtime.output_dir", default=None) or (
                _run_dir_of(config, kwargs.get("job_dir_key"))
            )
            if run_dir is not None:
                run_dir = Path(run_dir).absolute()
            where = getattr(cause, "filename", None) or run_dir
            reason = cause.strerror or str(cause)
            report_and_exit(
                OutputDirError(
                    f"the run dir {run_dir} cannot be written ({where}: {reason}); nothing "
                    f"was run. Pick a writable hydra.run.dir=... (or free the disk)."
                )
            )

    hydra_internal.run_job = run_job
    try:
        yield
    finally:
        hydra_internal.run_job = original


def _run_dir_of(config: DictConfig | None, key: str | None) -> Path | None:
    """The run dir Hydra's ``run_job`` is about to create for ``config`` (``hydra.run.dir``)."""
    if config is None or not key:
        return None
    HydraConfig.instance().set_config(config)  # what run_job does first: ${hydra:...}, ${now:}
    value = OmegaConf.select(config, key)
    return Path(str(value)) if value else None


@contextlib.contextmanager
def _own_run_dir(config: DictConfig | None, key: str | None) -> Iterator[None]:
    """A single run: its run dir's lock (:func:`drivelab.runs.hold_dir`) from before Hydra
    writes ``.hydra/`` and the log file there to the end of the task, so a second command
    on a live run's dir stops before touching any of its files. Only the launching process
    (rank zero) owns it: Lightning's DDP ranks share their rank zero's dir."""
    run_dir = _run_dir_of(config, key)
    if run_dir is None or launcher_rank() != 0:
        yield
        return
    with hold_dir(run_dir, "hydra.run.dir", fix="hydra.run.dir=..."):
        yield


@contextlib.contextmanager
def _own_job_dir() -> Iterator[None]:
    """The task's own dir (a multirun's job folder; a single run's dir, held already by
    :func:`_own_run_dir`): held for the task, taken before drivelab writes anything there."""
    out = HydraConfig.get().runtime.output_dir
    if not out or launcher_rank() != 0:
        yield
        return
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    what = "the job folder" if multirun else "hydra.run.dir"
    with hold_dir(Path(out), what, fix="hydra.sweep.dir=..." if multirun else "hydra.run.dir=..."):
        yield


def _searchpath_overrides(overrides: Sequence[str]) -> list[str]:
    """The ``hydra.searchpath=[...]`` override among ``overrides`` (drivelab's CLI adds it)."""
    return [o for o in overrides if o.partition("=")[0].lstrip("+") == "hydra.searchpath"]


@contextlib.contextmanager
def _help_groups() -> Iterator[None]:
    """``--help`` and ``--hydra-help``: the config groups and options of the search path the
    command composes with, plugin config folders included, without :data:`INTERNAL_GROUPS`.
    Hydra lists them through its config loader with no overrides, so a ``hydra.searchpath``
    override (where drivelab puts the plugin folders) reaches the composed config but not the
    listing; the loader gets the line's searchpath override for the listing here."""
    originals = {"app_help": Hydra.app_help, "hydra_help": Hydra.hydra_help}
    list_groups = Hydra.list_all_config_groups

    def with_searchpath(method: Callable[..., None]) -> Callable[..., None]:
        def help_(self: Any, config_name: Any, args_parser: Any, args: Any) -> None:
            loader = self.config_loader
            searchpath = _searchpath_overrides(args.overrides)
            # Hydra's get_group_options builds (deep-copies) a config repository per call,
            # one per group listed (~200): the listing builds one per search path instead
            repos: dict[tuple[str | None, tuple[str, ...]], Any] = {}

            def get_group_options(
                group_name: str,
                results_filter: Any = ObjectType.CONFIG,
                config_name: str | None = None,
                overrides: list[str] | None = None,
            ) -> list[str]:
                key = (config_name, tuple(searchpath if overrides is None else overrides))
                if key not in repos:
                    parse = loader._parse_overrides_and_create_caching_repo
                    repos[key] = parse(config_name, list(key[1]))[1]
                return repos[key].get_group_options(group_name, results_filter)

            loader.get_group_options = get_group_options
            try:
                method(self, config_name, args_parser, args)
            finally:
                del loader.get_group_options

        return help_

    def list_all_config_groups(self: Any, parent: str = "") -> list[str]:
        groups = list_groups(self, parent)
        return [g for g in groups if g.split("/", 1)[0] not in INTERNAL_GROUPS]

    for name, method in originals.items():
        setattr(Hydra, name, with_searchpath(method))
    Hydra.list_all_config_groups = list_all_config_groups  # type: ignore[method-assign]
    try:
        yield
    finally:
        for name, method in originals.items():
            setattr(Hydra, name, method)
        Hydra.list_all_config_groups = list_groups  # type: ignore[method-assign]


class _SameErrorOnce(logging.Filter):
    """On the console: in a single run, drops a log record that repeats the DrivelabError
    being handled (drivelab.config.cli prints that error itself when it reaches the command line);
    in a multirun, keeps it and notes that the job's error was shown."""

    def __init__(self, drop: bool):
        super().__init__()
        self.drop, self.shown = drop, False

    def filter(self, record: logging.LogRecord) -> bool:
        exc = sys.exc_info()[1]
        if (
            record.levelno < logging.ERROR
            or not isinstance(exc, DrivelabError)
            or str(exc) not in record.getMessage()
        ):
            return True
        self.shown = True
        return not self.drop


@contextlib.contextmanager
def _errors_once(multirun: bool) -> Iterator[_SameErrorOnce]:
    handlers = [
        h
        for h in logging.getLogger().handlers
        if isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler)
    ]
    once = _SameErrorOnce(drop=not multirun)
    for h in handlers:
        h.addFilter(once)
    try:
        yield once
    finally:
        for h in handlers:
            h.removeFilter(once)


@contextlib.contextmanager
def _multirun_errors() -> Iterator[None]:
    """A multirun whose job failed with a DrivelabError: Hydra re-raises the first one after
    the batch (a traceback); each failed job has logged its error with its overrides, so
    the end is one line that does not repeat it, exit status 2. A job's config that does
    not compose (a swept value of the wrong type) is one paragraph too."""
    original = Hydra.multirun

    def multirun(self: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return original(self, *args, **kwargs)
        except ConfigCompositionException as exc:  # the launcher composing a job's config
            found = composition_problem(exc, [])
            if found is None:  # pragma: no cover - every ConfigCompositionException has one
                raise
            report_and_exit(found[0])
        except RunDirInUseError:
            print(
                "\ndrivelab: a job of the multirun was refused: its job folder is in use by "
                "another live process (RunDirInUseError, logged above with the holder); its "
                "files were left as they are. The other jobs ran: run the same command again "
                "once that one has finished (finished jobs are skipped).\n",
                file=sys.stderr,
            )
            raise SystemExit(2) from None
        except DrivelabError as exc:
            print(
                f"\ndrivelab: a job of the multirun failed ({type(exc).__name__}, logged "
                f"above with the job's overrides; its run dir's status.json has it too). "
                f"The other jobs ran: fix it and run the same command again.\n",
                file=sys.stderr,
            )
            raise SystemExit(2) from None

    Hydra.multirun = multirun  # type: ignore[method-assign]
    try:
        yield
    finally:
        Hydra.multirun = original  # type: ignore[method-assign]


# --------------------------------------------------------------------------- entry points


def hydra_entry(
    task: Callable[[DictConfig], Any], config_name: str = "train", overrides: Sequence[str] = ()
) -> Callable[[], None]:
    """``main()`` running ``task(cfg)`` under Hydra on drivelab's config tree.

    ``overrides`` go before the user's (so the user's win). In a multirun the error is
    re-raised instead, so the launcher records the failed job and the others go on. The
    task's command (:func:`drivelab.config.checks.command_of`) decides which up-front checks run;
    a command whose task does not call :func:`drivelab.config.checks.check_config` itself is
    checked here before its task.
    """
    command = command_of(task)

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name=config_name)
    def _hydra_main(cfg: DictConfig) -> Any:
        multirun = HydraConfig.get().mode == RunMode.MULTIRUN
        with _errors_once(multirun) as once:
            try:
                with _own_job_dir():
                    if command not in SELF_CHECKING:
                        check_config(cfg, command)
                    return task(cfg)
            except DrivelabError as exc:
                if not multirun:
                    report_and_exit(exc)
                if not once.shown:  # the job's error, once, beside the job's own lines
                    logging.getLogger("drivelab").error("%s: %s", type(exc).__name__, exc)
                raise

    def main() -> None:
        try:
            sys.argv[1:] = hydra_argv(sys.argv[1:], overrides)
        except DrivelabError as exc:
            report_and_exit(exc)
        with _config_errors(command), _run_dir_errors(), _multirun_errors(), _help_groups():
            _hydra_main()

    return main
