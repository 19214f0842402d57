"""What a ``drivelab.metrics`` entry point resolves to: named numbers from an evaluation.

A :class:`Metric` computes its numbers either per episode, from the episode summary the
evaluator writes (:data:`drivelab.eval.metrics.SUMMARY_KEYS` and the scenario's extras),
and ``eval.json``'s tables (``overall``, ``per_scenario``, ``per_ability``) hold the mean of
each number over their episodes (Think2Drive's weighted DS, Eq. 7); or once over the whole
evaluation, from every episode's planner extras (``eval/extras/<episode>.npz``), and
``result.json`` holds them under the metric's entry-point name (TEX-Drive Table 3's routing
statistics). Reports read the numbers by name. :func:`installed` loads every installed one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivelab import registry
from drivelab.errors import PluginError
from drivelab.files import read_npz
from drivelab.sim.base import SIM_HZ

#: seconds over the limit that count as one speeding infraction (drivelab.eval.metrics)
SPEEDING_EVENT_S = 5.0
#: seconds below 0.1 m/s that make an episode "blocked" (docs/architecture.md)
BLOCKED_S = 10.0


@dataclass(frozen=True)
class Scoring:
    """The scoring settings an evaluation uses (:func:`drivelab.eval.metrics.aggregate`'s
    arguments), passed to every per-episode metric so that it scores as the built-ins do."""

    #: overrides of :data:`drivelab.eval.metrics.DEFAULT_PENALTIES`
    penalties: Mapping[str, float] | None = None
    sim_hz: float = SIM_HZ
    speeding_event_s: float = SPEEDING_EVENT_S
    blocked_s: float = BLOCKED_S


EpisodeFn = Callable[[Mapping[str, Any], Scoring], Mapping[str, float]]
ExtrasFn = Callable[[Iterable[Mapping[str, np.ndarray]]], Mapping[str, Any] | None]


@dataclass(frozen=True)
class Metric:
    """A ``drivelab.metrics`` plugin: exactly one of ``episode`` and ``extras``."""

    #: the numbers it reports (what a report's table reads by name)
    names: tuple[str, ...]
    #: one episode summary and the scoring settings -> ``{name: number}`` for every name
    episode: EpisodeFn | None = None
    #: every episode's planner extras -> ``{name: number, ...}`` (it may add bookkeeping
    #: numbers), or None when no episode logged what it reads
    extras: ExtrasFn | None = None
    #: one line for ``python -m drivelab.plugins``
    doc: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if (self.episode is None) == (self.extras is None):
            raise PluginError(
                f"Metric{tuple(self.names)} needs exactly one of episode= (per-episode "
                f"summary -> numbers) and extras= (the evaluation's planner extras -> numbers)."
            )
        if not self.names or not all(isinstance(n, str) and n for n in self.names):
            raise PluginError(f"Metric names must be non-empty strings, got {self.names!r}.")

    @property
    def summary(self) -> str:
        kind = "per episode" if self.episode is not None else "over the evaluation's extras"
        return f"{self.doc + ': ' if self.doc else ''}{', '.join(self.names)} ({kind})"


def installed() -> dict[str, Metric]:
    """Every installed ``drivelab.metrics`` entry point, by name, loaded and checked."""
    out = {}
    for name in registry.available(registry.METRICS):
        entry = registry.describe(registry.METRICS, name)
        metric = entry.load()
        if not isinstance(metric, Metric):
            raise PluginError(
                f"Metric '{name}' (distribution {entry.distribution}, '{entry.value}') is a "
                f"{type(metric).__name__}, not a drivelab.eval.metric.Metric."
            )
        out[name] = metric
    return out


def episode_numbers(
    summary: Mapping[str, Any], scoring: Scoring, metrics: Mapping[str, Metric]
) -> dict[str, float]:
    """The per-episode metrics' numbers for one summary, each checked to be every name."""
    out: dict[str, float] = {}
    for name, metric in metrics.items():
        if metric.episode is None:
            continue
        numbers = dict(metric.episode(summary, scoring))
        if set(numbers) != set(metric.names):
            raise PluginError(
                f"Metric '{name}' returned {sorted(numbers)}, not its names {sorted(metric.names)}."
            )
        out.update({k: float(v) for k, v in numbers.items()})
    return out


def extras_numbers(
    extras_dir: str | Path, metrics: Mapping[str, Metric] | None = None
) -> dict[str, Mapping[str, Any] | None]:
    """``{metric name: numbers or None}`` of the over-the-evaluation metrics (default: every
    installed one) over the ``<episode>.npz`` files of an evaluation's extras folder."""
    files = sorted(Path(extras_dir).glob("*.npz"))

    def episodes() -> Iterator[dict[str, np.ndarray]]:
        for f in files:  # written by this evaluation; one a kill left half-written says so
            yield read_npz(f, "The planner extras", "run the evaluation again (it rewrites them).")

    metrics = installed() if metrics is None else metrics
    return {n: m.extras(episodes()) for n, m in metrics.items() if m.extras is not None}
