"""Plugin registry over Python entry points: list from metadata, import only on use.

Groups (README.md "Plugins"): the model's ``drivelab.encoders``, ``drivelab.temporal``,
``drivelab.planners``, ``drivelab.losses``, ``drivelab.predictors`` (trajectory predictors
whose forecasts an RL state reads); the world's ``drivelab.scenarios`` (a
:class:`drivelab.sim.spec.ScenarioSpec`: env class, ability, expert, default suite or not),
``drivelab.experts`` (expert factories), ``drivelab.rewards`` (reward factories: what
``drivelab.rl`` optimises), ``drivelab.states`` (pieces of the RL state: ``rl.state``'s keys,
:class:`drivelab.rl.observation.StatePiece`) and ``drivelab.metrics`` (a
:class:`drivelab.eval.metric.Metric`: episode summary in, named numbers out); and
``drivelab.conf`` (a plugin's own Hydra config folder). Any pip-installed distribution that
declares an entry point in one of these groups is a plugin; drivelab itself imports none of
them until asked.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata as md
import re
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from drivelab.errors import DuplicatePluginError, PluginImportError, UnknownPluginError

ENCODERS = "drivelab.encoders"
TEMPORAL = "drivelab.temporal"
PLANNERS = "drivelab.planners"
LOSSES = "drivelab.losses"
PREDICTORS = "drivelab.predictors"
SCENARIOS = "drivelab.scenarios"
EXPERTS = "drivelab.experts"
REWARDS = "drivelab.rewards"
STATES = "drivelab.states"
METRICS = "drivelab.metrics"
CONF = "drivelab.conf"
GROUPS = (
    ENCODERS,
    TEMPORAL,
    PLANNERS,
    LOSSES,
    PREDICTORS,
    SCENARIOS,
    EXPERTS,
    REWARDS,
    STATES,
    METRICS,
    CONF,
)

#: model-node key -> entry-point group (``model.encoder.name`` is looked up in ENCODERS).
KIND_TO_GROUP = {
    "encoder": ENCODERS,
    "temporal": TEMPORAL,
    "planner": PLANNERS,
    "loss": LOSSES,
    "predictor": PREDICTORS,
}


@dataclass(frozen=True)
class PluginEntry:
    """One entry point as the metadata describes it (nothing imported)."""

    group: str
    name: str
    distribution: str
    version: str
    value: str

    def load(self) -> Any:
        """Import the plugin; wrap any failure in an error naming its distribution."""
        ep = md.EntryPoint(name=self.name, value=self.value, group=self.group)
        try:
            return ep.load()
        except Exception as exc:  # noqa: BLE001 - any import failure is reported the same way
            raise PluginImportError(
                f"Plugin '{self.name}' in group '{self.group}' (distribution "
                f"{self.distribution} {self.version}, entry point '{self.value}') failed to "
                f"import: {type(exc).__name__}: {exc}. Fix or reinstall {self.distribution} "
                f"(pip install -e <its folder>); the other plugins are unaffected."
            ) from exc


def _normalize(dist_name: str) -> str:
    return re.sub(r"[-_.]+", "-", dist_name).lower()


@lru_cache(maxsize=1)
def _scan() -> dict[str, dict[str, tuple[PluginEntry, ...]]]:
    """Read every installed distribution's entry points once (metadata only)."""
    found: dict[str, dict[str, dict[str, PluginEntry]]] = {g: {} for g in GROUPS}
    for dist in md.distributions():
        dist_name = dist.metadata["Name"] or "<unknown>"
        for ep in dist.entry_points:
            if ep.group not in found:
                continue
            entry = PluginEntry(ep.group, ep.name, dist_name, dist.version or "?", ep.value)
            # The same distribution can be visible twice on sys.path (stale egg-info next to
            # an install); count it once per normalized distribution name.
            found[ep.group].setdefault(ep.name, {}).setdefault(_normalize(dist_name), entry)
    return {
        g: {n: tuple(by_dist.values()) for n, by_dist in sorted(names.items())}
        for g, names in found.items()
    }


def refresh() -> None:
    """Forget the cached metadata scan (after a pip install in the same process, in tests)."""
    importlib.invalidate_caches()
    _scan.cache_clear()


def entries(group: str | None = None) -> list[PluginEntry]:
    """Every entry point of one group (or all groups), duplicates included, nothing imported."""
    scan = _scan()
    groups = GROUPS if group is None else (_check_group(group),)
    return [e for g in groups for offers in scan[g].values() for e in offers]


def available(group: str) -> list[str]:
    """Names offered in ``group``, read from metadata without importing any plugin."""
    return list(_scan()[_check_group(group)])


def describe(group: str, name: str) -> PluginEntry:
    """The single entry point for ``name``; the same errors as :func:`get`, no import."""
    scan = _scan()[_check_group(group)]
    offers = scan.get(name)
    if not offers:
        raise UnknownPluginError(_unknown_message(group, name, scan))
    if len(offers) > 1:
        dists = " and ".join(f"{e.distribution} {e.version} ({e.value})" for e in offers)
        raise DuplicatePluginError(
            f"Plugin name '{name}' in group '{group}' is offered by {len(offers)} "
            f"distributions: {dists}. drivelab will not guess which one you mean: uninstall "
            f"one of them (pip uninstall <name>) or rename its entry point."
        )
    return offers[0]


def get(group: str, name: str) -> Any:
    """Import and return the object behind ``name`` in ``group`` (a class or factory)."""
    return describe(group, name).load()


def _check_group(group: str) -> str:
    if group not in GROUPS:
        raise UnknownPluginError(
            f"Unknown plugin group '{group}'. drivelab's groups are: {', '.join(GROUPS)}."
        )
    return group


def _unknown_message(group: str, name: str, scan: dict[str, tuple[PluginEntry, ...]]) -> str:
    if not scan:
        listing = "none are installed (did `make setup` run? it installs plugins/*)"
    else:
        listing = ", ".join(
            f"{n} ({'/'.join(e.distribution for e in offers)})" for n, offers in scan.items()
        )
    close = difflib.get_close_matches(name, list(scan), n=3, cutoff=0.5)
    hint = f" Did you mean: {', '.join(close)}?" if close else ""
    return (
        f"No plugin named '{name}' in group '{group}'.{hint} Available: {listing}. "
        f"Install the distribution that provides it (pip install ...) or pick one of these; "
        f"`python -m drivelab.plugins` lists every group."
    )
